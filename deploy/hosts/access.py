"""Zenoh access control generated from the catalogue and the placement: default deny.

Every link is known by its certificate's common name. What each identity may
do, and nothing else:

* ``module-<k>``: publish the robot-bus keys that name it as sender
  (``bus/<topic>/<k>[/...]``, see ``bus/catalogue.py``) and its own
  ``hw/<k>/drive``; hear the robot bus, the wires frame ``hw/senses`` (every
  module's wires: one message a tick) and the sim status; never ground truth.
* ``physics``: publish ``hw/senses``, ``truth/...`` and ``sim/status``;
  hear the drives and ``sim/control``.
* ``supervisor``: publish ``sim/control``; hear the robot bus, the sim
  status and truth (it judges the run).
* ``recorder``: hear everything; publish nothing.
* ``host-<name>`` (a link between two routers): a host's router forwards
  what its own processes may publish; the launcher's host (the hub of the
  star) forwards for everyone. The hub alone may query agents
  (``polybot-agent/<host>/...``) and each agent alone may answer for itself.

Liveliness tokens are each participant's own (``live/<role>/<id>``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from bus.catalogue import (DRIVE, SENSES, SIM_CONTROL, SIM_STATUS, TRUTH, robot_prefix,
                           sender_keyexprs)
from deploy.hosts.certs import ROLE_IDENTITIES, host_identity
from deploy.hosts.placement import Placement

AGENT_ROOT = "polybot-agent"
PUB = ("put", "delete")
SUB = ("declare_subscriber",)
LIVE_WATCH = ("declare_liveliness_subscriber", "liveliness_query")
DECLARATIONS = SUB + ("declare_queryable",) + LIVE_WATCH


def agent_key(host: str, verb: str = "*") -> str:
    """The key an agent answers ``verb`` queries on."""
    return f"{AGENT_ROOT}/{host}/{verb}"


@dataclass
class Rights:
    """What one identity may do: (messages, flow) -> key expressions."""

    grants: dict[tuple[tuple[str, ...], str], list[str]] = field(default_factory=dict)

    def allow(self, messages: tuple[str, ...], flow: str, *keyexprs: str) -> None:
        keys = self.grants.setdefault((messages, flow), [])
        keys.extend(k for k in keyexprs if k not in keys)

    def publish(self, *keyexprs: str) -> None:
        self.allow(PUB, "ingress", *keyexprs)

    def hear(self, *keyexprs: str) -> None:
        self.allow(SUB, "ingress", *keyexprs)
        self.allow(PUB, "egress", *keyexprs)

    def live(self, own: str, robot: str) -> None:
        r = robot_prefix(robot)
        self.allow(("liveliness_token",), "ingress", own)
        self.allow(LIVE_WATCH, "ingress", f"{r}/live/**")
        self.allow(("liveliness_token", "reply"), "egress", f"{r}/live/**")
        # Declarations carry no data; a publisher learns from them who listens.
        self.allow(DECLARATIONS, "egress", f"{r}/**")


def role_rights(identity: str, robot: str) -> Rights:
    """The rights of one process identity (module doc)."""
    r = robot_prefix(robot)
    rights = Rights()
    if identity.startswith("module-"):
        k = int(identity.removeprefix("module-"))
        rights.publish(*sender_keyexprs(robot, k))
        rights.hear(f"{r}/bus/**", SENSES.key(robot), SIM_STATUS.key(robot))
        rights.live(f"{r}/live/module/{k}", robot)
    elif identity == "physics":
        rights.publish(SENSES.key(robot), f"{r}/truth/**", SIM_STATUS.key(robot))
        rights.hear(DRIVE.keyexpr(robot), SIM_CONTROL.key(robot))
        rights.live(f"{r}/live/physics/*", robot)
    elif identity == "supervisor":
        rights.publish(SIM_CONTROL.key(robot))
        rights.hear(f"{r}/bus/**", SIM_STATUS.key(robot), TRUTH.keyexpr(robot))
        rights.live(f"{r}/live/supervisor/*", robot)
    elif identity == "recorder":
        rights.hear(f"{r}/**")
        rights.live(f"{r}/live/recorder/*", robot)
    else:
        raise ValueError(f"no rights for identity {identity!r}")
    return rights


def host_rights(host: str, forwards: list[str], robot: str, *, hub: bool,
                agent: str | None = None) -> Rights:
    """A router link from ``host``, which forwards what the ``forwards`` identities may publish.

    ``hub``: the link is from the launcher's host, which queries agents; on
    the hub's own router every other host is an agent that answers for itself.
    ``agent``: this router is that agent's, which answers queries for itself only.
    """
    r = robot_prefix(robot)
    rights = Rights()
    for identity in forwards:
        for (messages, flow), keys in role_rights(identity, robot).grants.items():
            if flow == "ingress" and messages == PUB:
                rights.publish(*keys)
    # Declarations travel between routers both ways, wherever a far process listens.
    rights.allow(DECLARATIONS + ("liveliness_token",), "ingress", f"{r}/**")
    rights.allow(DECLARATIONS + PUB + ("liveliness_token", "reply"), "egress", f"{r}/**")
    if agent is not None:
        rights.allow(("query",), "ingress", agent_key(agent, "**"))
        rights.allow(("reply", "declare_queryable"), "egress", agent_key(agent, "**"))
    elif not hub:
        rights.allow(("declare_queryable", "reply"), "ingress", agent_key(host, "**"))
        rights.allow(("query",), "egress", agent_key(host, "**"))
    return rights


def acl_document(identities: list[tuple[str, Rights]]) -> dict[str, Any]:
    """Zenoh's ``access_control`` section: one subject and policy per identity, default deny."""
    subjects: list[dict[str, Any]] = []
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for identity, rights in identities:
        subjects.append({"id": identity, "cert_common_names": [identity]})
        ids = []
        for n, ((messages, flow), keys) in enumerate(sorted(rights.grants.items())):
            rule_id = f"{identity}#{n}"
            rules.append({"id": rule_id, "permission": "allow", "flows": [flow],
                          "messages": list(messages), "key_exprs": keys})
            ids.append(rule_id)
        policies.append({"rules": ids, "subjects": [identity]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def hub_access_control(placement: Placement, robot: str, agents: list[str]) -> dict[str, Any]:
    """The launcher's router: this run's processes, and each agent forwarding only its own."""
    roles = [s.identity for _, s in placement.processes] + ["supervisor"]
    identities = [(i, role_rights(i, robot)) for i in roles]
    for host in agents:
        if host != placement.here:
            mine = [s.identity for h, s in placement.processes if h == host]
            identities.append((host_identity(host), host_rights(host, mine, robot, hub=False)))
    return acl_document(identities)


def agent_access_control(agent: str, certificates: list[str]) -> dict[str, Any]:
    """An agent's router, set before any run: every identity it holds a certificate of.

    It does not know the run's robot or placement yet, so a host link may
    forward any process's keys of any robot; each process's own router
    checks that process's identity.
    """
    roles = [c for c in certificates if c in ROLE_IDENTITIES or c.startswith("module-")]
    identities = [(i, role_rights(i, "*")) for i in roles]
    for c in certificates:
        if c.startswith("host-") and c != host_identity(agent):
            identities.append((c, host_rights(c, roles, "*", hub=True, agent=agent)))
    return acl_document(identities)
