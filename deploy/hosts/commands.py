"""The command-line verbs of multi-host runs: ``agent``, ``certs``, and one process by hand
(``module``, ``physics``, ``record``). ``deploy/cli.py`` wires them in."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from bus.errors import PolybotError


def add_parsers(sub: argparse._SubParsersAction) -> None:
    ag = sub.add_parser("agent", help="run this host's router and the processes a launcher "
                        "places on it (see docs/hosts.md)")
    ag.add_argument("--listen", required=True, metavar="ENDPOINT",
                    help="this host's own address, e.g. tls/10.0.0.2:7447 (never 0.0.0.0)")
    ag.add_argument("--name", default=None,
                    help="this host's name in the hosts manifest (default: the machine's "
                    "hostname, lower-case)")
    ag.add_argument("--certs", type=Path, default=None,
                    help="folder made by `polybot certs` (mutual TLS, access control)")
    ag.add_argument("--workdir", type=Path, default=None,
                    help="where run folders go (default: runs/agent-NAME)")

    ce = sub.add_parser("certs", help="make a CA and per-host and per-role certificates "
                        "for a hosts manifest and a scenario")
    ce.add_argument("--hosts", required=True, type=Path, help="hosts manifest (TOML)")
    ce.add_argument("--scenario", required=True, help="scenario whose modules get certificates")
    ce.add_argument("--out", type=Path, default=None,
                    help="folder (default: the manifest's [security] certs)")
    ce.add_argument("--days", type=int, default=365, help="validity")

    for verb, what in (("module", "one module"), ("physics", "the physics server"),
                       ("record", "the recorder")):
        p = sub.add_parser(verb, help=f"start {what} by hand, a client of a router "
                           "(an agent's, or a launcher's)")
        p.add_argument("--scenario", required=True)
        if verb == "module":
            p.add_argument("--id", type=int, required=True, help="module id")
        p.add_argument("--connect", required=True, metavar="ENDPOINT",
                       help="the router to join, e.g. tcp/127.0.0.1:7447 or tls/10.0.0.2:7447")
        p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
        p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
        p.add_argument("--certs", type=Path, default=None,
                       help="folder made by `polybot certs`: join with this role's certificate")
        p.add_argument("--out", type=Path, default=None,
                       help="folder for what the process writes (default: a temporary one)")
        if verb == "physics":
            p.add_argument("--expect-recorder", action="store_true")
            p.add_argument("--no-supervisor", action="store_true",
                           help="run without a supervisor's acknowledgements")


def cmd_agent(args: argparse.Namespace) -> int:
    from deploy.hosts.agent import run_agent
    from deploy.hosts.manifest import parse_endpoint

    import socket

    from deploy.cli_output import out_dir

    listen = parse_endpoint(args.listen, "--listen")
    name = args.name or socket.gethostname().split(".")[0].lower()
    workdir = out_dir(args.workdir or Path("runs") / f"agent-{name}", "--workdir")
    return run_agent(name, listen, workdir.resolve(),
                     args.certs.resolve() if args.certs else None)


def cmd_certs(args: argparse.Namespace) -> int:
    from deploy.hosts.certs import make_all
    from deploy.hosts.manifest import is_ip, load_manifest
    from physics.scenario import load_scenario

    manifest = load_manifest(args.hosts)
    scenario = load_scenario(args.scenario)
    out = args.out or manifest.certs
    if out is None:
        raise PolybotError(f"{args.hosts}: no [security] certs folder; add it or pass --out DIR")
    if args.days < 1:
        raise PolybotError(f"--days {args.days}: certificates must be valid at least a day")
    from deploy.cli_output import out_dir

    out = out_dir(out)
    hosts = {}
    for host in manifest.hosts.values():
        if host.router is not None and not is_ip(host.router.address):
            hosts[host.name] = host.router.address
        else:
            hosts[host.name] = host.router.bare_address if host.router else None
    paths = make_all(out, hosts, scenario.module_ids, args.days)
    print(f"made {len(paths)} certificates in {out} (CA: {out}/ca.pem; keep ca.key offline); "
          "copy to each host its own host-NAME.* and the role certificates of what runs there")
    return 0


def _zenoh_args(args: argparse.Namespace, identity: str) -> list[str]:
    from deploy.hosts.certs import CA_NAME
    from deploy.hosts.manifest import parse_endpoint

    ep = parse_endpoint(args.connect, "--connect")
    out = ["--zenoh-mode", "client", "--zenoh-connect", str(ep)]
    if args.certs is not None:
        out += ["--zenoh-tls-ca", str(args.certs / f"{CA_NAME}.pem"),
                "--zenoh-tls-cert", str(args.certs / f"{identity}.pem"),
                "--zenoh-tls-key", str(args.certs / f"{identity}.key")]
    elif ep.scheme == "tls":
        raise PolybotError(f"--connect {ep}: tls/ needs --certs DIR (made by `polybot certs`)")
    return out


def cmd_by_hand(args: argparse.Namespace) -> int:
    """``polybot module|physics|record``: one process of a run, in this interpreter."""
    from deploy.hosts.placement import process_specs
    from physics.scenario import load_scenario

    scenario = load_scenario(args.scenario).with_seed(args.seed)
    role = {"module": "module", "physics": "physics", "record": "recorder"}[args.command]
    specs = process_specs(scenario, args.mode, record=role == "recorder" or
                          bool(getattr(args, "expect_recorder", False)),
                          scenario_path=args.scenario)
    module_id = getattr(args, "id", None)
    spec = next((s for s in specs if s.role == role and s.module_id == module_id), None)
    if spec is None:
        raise PolybotError(f"--id {module_id}: the scenario has no module {module_id} "
                           f"(its modules: {', '.join(map(str, scenario.module_ids))})")
    from deploy.cli_output import out_dir

    out = out_dir(args.out) if args.out else Path(tempfile.mkdtemp(prefix=f"polybot-{spec.name}-"))
    for name, text in spec.files.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(text)
    argv = spec.argv(out)[1:] + _zenoh_args(args, spec.identity)
    if role == "physics" and args.no_supervisor:
        argv.remove("--expect-supervisor")
    print(f"polybot {args.command}: {spec.label} of {scenario.name} joins {args.connect}; "
          f"files in {out}", file=sys.stderr, flush=True)
    if role == "module":
        from modules.process import main as entry
    elif role == "physics":
        from physics.process import main as entry
    else:
        from bus.recorder import main as entry
    return entry(argv)
