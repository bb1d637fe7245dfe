"""The hosts manifest (``polybot run SCENARIO --hosts HOSTS.toml``): which process runs where.

::

    [hosts.base]                      # where `polybot run` runs: no agent, its router is the hub
    [hosts.arm]
    router = "tls/10.0.0.2:7447"      # its agent: `polybot agent --listen tls/10.0.0.2:7447`

    [place]
    supervisor = "base"               # the launcher's own host
    physics = "base"
    recorder = "base"
    modules = { arm = [1, 2, 3], base = [4] }

    [security]                        # mutual TLS and access control (`polybot certs`)
    certs = "certs"

Every key is checked; a mistake is one line naming the file, the key and
the fix (exit 2), before any process starts.
"""

from __future__ import annotations

import ipaddress
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.errors import PolybotError

HOST_NAME = re.compile(r"^[a-z][a-z0-9_-]{0,30}$")
ENDPOINT = re.compile(r"^(tcp|tls)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.-]+):(\d{1,5})$")
PLACEABLE = ("supervisor", "physics", "recorder", "modules")
ANY_ADDRESS = {"0.0.0.0", "::", "[::]"}


class HostsError(PolybotError):
    """A hosts manifest is malformed, or does not fit the scenario or the machines."""

    def __init__(self, path: str, key: str, problem: str, fix: str) -> None:
        super().__init__(f"{path}: {key}: {problem}; fix: {fix}")


@dataclass(frozen=True)
class Endpoint:
    """A Zenoh endpoint ``scheme/address:port``."""

    scheme: str
    address: str
    port: int

    def __str__(self) -> str:
        return f"{self.scheme}/{self.address}:{self.port}"

    @property
    def bare_address(self) -> str:
        return self.address.strip("[]")


def parse_endpoint(text: str, what: str = "endpoint") -> Endpoint:
    """``tcp/10.0.0.2:7447`` or ``tls/...``; raises :class:`PolybotError` naming ``what``."""
    m = ENDPOINT.match(text)
    if not m or not 0 < int(m.group(3)) < 65536:
        raise PolybotError(f"{what} {text!r} is not tcp/ADDRESS:PORT or tls/ADDRESS:PORT")
    ep = Endpoint(m.group(1), m.group(2), int(m.group(3)))
    if ep.bare_address in ANY_ADDRESS or ep.address in ANY_ADDRESS:
        raise PolybotError(f"{what} {text}: listening on every interface is refused; "
                           "give this host's own address")
    return ep


def is_ip(address: str) -> bool:
    try:
        ipaddress.ip_address(address.strip("[]"))
        return True
    except ValueError:
        return False


@dataclass(frozen=True)
class Host:
    name: str
    router: Endpoint | None   # its agent's router; None for the launcher's own host


@dataclass(frozen=True)
class Manifest:
    path: str
    hosts: dict[str, Host]
    supervisor: str
    physics: str
    recorder: str
    modules: dict[int, str]        # module id -> host
    certs: Path | None

    @property
    def secure(self) -> bool:
        return self.certs is not None

    @property
    def launcher_host(self) -> Host:
        return self.hosts[self.supervisor]

    @property
    def agents(self) -> list[Host]:
        """Every host but the launcher's, in manifest order."""
        return [h for h in self.hosts.values() if h.name != self.supervisor]

    def host_of(self, role: str, module_id: int | None = None) -> str:
        if role == "module":
            assert module_id is not None
            return self.modules[module_id]
        return {"supervisor": self.supervisor, "physics": self.physics,
                "recorder": self.recorder}[role]

    def check_modules(self, module_ids: list[int]) -> None:
        """Every module of the scenario placed once, and no other."""
        unknown = sorted(set(self.modules) - set(module_ids))
        if unknown:
            raise HostsError(self.path, "place.modules", f"module {unknown[0]} is not in the "
                             f"scenario (its modules are {_ranges(module_ids)})",
                             "place only the scenario's modules")
        missing = [m for m in module_ids if m not in self.modules]
        if missing:
            raise HostsError(self.path, "place.modules", f"module {missing[0]} is placed nowhere",
                             f"add it to a host's list, e.g. {self.supervisor} = [{missing[0]}]")


def _ranges(ids: list[int]) -> str:
    return ", ".join(str(i) for i in ids) if len(ids) < 6 else f"{min(ids)}-{max(ids)}"


def _table(path: str, raw: dict[str, Any], key: str, allowed: tuple[str, ...]) -> dict[str, Any]:
    value = raw.get(key, {})
    if not isinstance(value, dict):
        raise HostsError(path, key, "must be a table", f"write it as [{key}]")
    for k in value:
        if k not in allowed:
            raise HostsError(path, f"{key}.{k}", "unknown key",
                             f"use one of: {', '.join(allowed)}")
    return value


def parse_manifest(raw: dict[str, Any], path: str = "<hosts>") -> Manifest:
    for k in raw:
        if k not in ("hosts", "place", "security"):
            raise HostsError(path, k, "unknown table", "use [hosts.NAME], [place], [security]")
    hosts_raw = raw.get("hosts")
    if not isinstance(hosts_raw, dict) or not hosts_raw:
        raise HostsError(path, "hosts", "no hosts", "add [hosts.NAME] for each machine")
    hosts: dict[str, Host] = {}
    for name, table in hosts_raw.items():
        if not HOST_NAME.match(name):
            raise HostsError(path, f"hosts.{name}", "not a host name",
                             "use lower-case letters, digits, - and _ (e.g. arm-1)")
        table = _table(path, hosts_raw, name, ("router",))
        router = None
        if "router" in table:
            try:
                router = parse_endpoint(str(table["router"]), "router")
            except PolybotError as err:
                raise HostsError(path, f"hosts.{name}.router", str(err),
                                 "write the endpoint its agent listens on") from None
        hosts[name] = Host(name, router)
    place = _table(path, raw, "place", PLACEABLE)
    security = _table(path, raw, "security", ("certs",))

    def host_key(key: str, default: str | None = None) -> str:
        value = place.get(key, default)
        if value is None:
            raise HostsError(path, f"place.{key}", "missing", f'name the host, e.g. {key} = "{next(iter(hosts))}"')
        if value not in hosts:
            raise HostsError(path, f"place.{key}", f"unknown host {value!r}",
                             f"use one of: {', '.join(hosts)}")
        return str(value)

    supervisor = host_key("supervisor")
    modules: dict[int, str] = {}
    mod_raw = place.get("modules", {})
    if not isinstance(mod_raw, dict):
        raise HostsError(path, "place.modules", "must be a table of host = [ids]",
                         "write e.g. modules = { arm = [1, 2, 3] }")
    for host, ids in mod_raw.items():
        if host not in hosts:
            raise HostsError(path, f"place.modules.{host}", f"unknown host {host!r}",
                             f"use one of: {', '.join(hosts)}")
        if not isinstance(ids, list) or not all(isinstance(i, int) and not isinstance(i, bool)
                                                for i in ids):
            raise HostsError(path, f"place.modules.{host}", "must be a list of module ids",
                             f"write e.g. {host} = [1, 2, 3]")
        for i in ids:
            if i in modules:
                raise HostsError(path, f"place.modules.{host}", f"module {i} is placed twice "
                                 f"(on {modules[i]} and {host})", "place each module once")
            modules[i] = host
    for name, host in hosts.items():
        if name != supervisor and host.router is None:
            raise HostsError(path, f"hosts.{name}.router", "missing: every host but the "
                             "supervisor's runs an agent", f'add router = "tls/ADDRESS:7447" '
                             f"and run `polybot agent --listen tls/ADDRESS:7447` on {name}")
    certs = Path(str(security["certs"])) if "certs" in security else None
    if certs is not None and not certs.is_absolute():
        certs = Path(path).parent / certs
    scheme = "tls" if certs is not None else "tcp"
    for host in hosts.values():
        if host.router is not None and host.router.scheme != scheme:
            fix = ("add [security] certs = DIR (made by `polybot certs`)" if scheme == "tcp"
                   else f"write tls/{host.router.address}:{host.router.port}")
            raise HostsError(path, f"hosts.{host.name}.router",
                             f"{host.router.scheme}/ but the manifest "
                             f"{'has' if certs else 'has no'} [security] certs", fix)
    return Manifest(path, hosts, supervisor, host_key("physics", supervisor),
                    host_key("recorder", supervisor), modules, certs)


def load_manifest(path: str | Path) -> Manifest:
    path = str(path)
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except FileNotFoundError:
        raise HostsError(path, "(file)", "no such file", "check the path") from None
    except OSError as err:
        raise HostsError(path, "(file)", f"cannot be read ({err.strerror})", "check it") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise HostsError(path, "(syntax)", f"not valid TOML ({err})", "fix the syntax") from None
    return parse_manifest(raw, path)
