"""An intruder on a secured run, as a process of its own (it runs inside a test host's
namespace). It prints one JSON line: what it managed to do.

``python -m tests.intruder KIND --connect tls/ADDR:PORT --certs DIR --robot R``

* ``nocert``: no certificate at all (plain TCP, and TLS without a client certificate);
* ``selfsigned``: a certificate it signed itself, claiming to be the coordinator;
* ``module``: module 3's real certificate, sending module 5 joint commands (as the
  coordinator, and as itself) and module 5's drive;
* ``replay``: module 1's certificate (a deposed coordinator's), capturing its own
  term's commands to module 3 and sending them again once a newer term began;
* ``rogue``: a hostile publisher (``tests/rogue.py``) for ``--seconds``: garbage on every
  key; joint and latch commands with old epochs and other modules' ids; fake elections
  with a lower epoch; fake IR sample sets, topology changes and mission reports; tokens of
  modules that do not exist. On an open bus (``--connect tcp/...``, no ``--certs``), or
  with ``--identity NAME``'s certificate, whose puts the router refuses.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

from bus.catalogue import DRIVE, ELECTION, JOINT_COMMAND, SCHEMA_VERSION, TRUTH
from bus.errors import TransportError
from bus.proto import polybot_pb2 as pb
from bus.transport import open_transport
from bus.zenoh_config import TlsFiles, ZenohSettings

MARK = 1.2345   # an angle no coordinator sends: its arrival anywhere shows an intruder got in


def _try_open(settings: ZenohSettings):
    try:
        return open_transport("zenoh", settings=settings)
    except TransportError:
        return None


def _self_signed(folder: Path, name: str) -> TlsFiles:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
            .public_key(key.public_key()).serial_number(1)
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1)).sign(key, hashes.SHA256()))
    (folder / "self.key").write_bytes(key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()))
    (folder / "self.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    (folder / "ca.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return TlsFiles(str(folder / "ca.pem"), str(folder / "self.pem"), str(folder / "self.key"))


def _command(src: int, target: int, epoch: int = 1) -> bytes:
    msg = pb.JointCommand(target_module=target, epoch=epoch, angle_rad=MARK, max_speed_rad_s=1.0)
    msg.header.schema, msg.header.src, msg.header.seq = SCHEMA_VERSION, src, 10**6
    return msg.SerializeToString()


def _identity(args: argparse.Namespace, name: str) -> TlsFiles:
    return TlsFiles(str(args.certs / "ca.pem"), str(args.certs / f"{name}.pem"),
                    str(args.certs / f"{name}.key"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("kind", choices=("nocert", "selfsigned", "module", "replay", "rogue"))
    p.add_argument("--connect", required=True)
    p.add_argument("--certs", type=Path, default=None)
    p.add_argument("--robot", required=True)
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--identity", default="recorder", help="rogue: whose certificate to use")
    p.add_argument("--modules", type=int, default=7, help="rogue: the robot's module count")
    args = p.parse_args(argv)
    if args.kind == "rogue":
        from tests.rogue import run_rogue

        tls = _identity(args, args.identity) if args.certs is not None else None
        t = _try_open(ZenohSettings(mode="client", connect=(args.connect,), tls=tls))
        report = {"kind": "rogue", "connected": t is not None}
        if t is not None:
            try:
                report.update(run_rogue(t, args.robot, args.modules, args.seconds))
            finally:
                t.close()
        print(json.dumps(report), flush=True)
        return 0
    if args.certs is None:
        p.error(f"{args.kind} needs --certs")
    host_port = args.connect.split("/", 1)[1]
    report: dict[str, object] = {"kind": args.kind, "sent": 0, "heard_truth": 0}
    if args.kind == "nocert":
        plain = _try_open(ZenohSettings(mode="client", connect=(f"tcp/{host_port}",)))
        report["connected"] = plain is not None
        if plain is not None:
            plain.close()
        # TLS that trusts the right CA but shows no certificate of its own.
        import zenoh

        from bus.zenoh_config import build_config

        config = build_config(ZenohSettings(mode="client", connect=(f"tls/{host_port}",)))
        config.insert_json5("transport/link/tls", json.dumps(
            {"root_ca_certificate": str(args.certs / "ca.pem")}))
        try:
            session = zenoh.open(config)
            report["connected"] = True
            session.close()
        except zenoh.ZError:
            pass
    elif args.kind == "selfsigned":
        with tempfile.TemporaryDirectory() as tmp:
            t = _try_open(ZenohSettings(mode="client", connect=(args.connect,),
                                        tls=_self_signed(Path(tmp), "module-1")))
            report["connected"] = t is not None
            if t is not None:
                for _ in range(20):
                    t.publish(JOINT_COMMAND.key(args.robot, src=1, module=5), _command(1, 5))
                    report["sent"] = int(report["sent"]) + 1
                t.close()
    elif args.kind == "module":
        t = _try_open(ZenohSettings(mode="client", connect=(args.connect,),
                                    tls=_identity(args, "module-3")))
        report["connected"] = t is not None
        if t is not None:
            heard: list[str] = []
            t.subscribe(TRUTH.keyexpr(args.robot), lambda k, p: heard.append(k))
            drive = pb.Drive(setpoint_rad=MARK, torque_limit_nm=5.0)
            drive.header.schema, drive.header.src = SCHEMA_VERSION, 5
            deadline = time.monotonic() + args.seconds
            while time.monotonic() < deadline:
                t.publish(JOINT_COMMAND.key(args.robot, src=1, module=5), _command(1, 5))
                t.publish(JOINT_COMMAND.key(args.robot, src=3, module=5), _command(3, 5))
                t.publish(JOINT_COMMAND.key(args.robot, src=3, module=5), _command(1, 5))
                t.publish(DRIVE.key(args.robot, module=5), drive.SerializeToString())
                report["sent"] = int(report["sent"]) + 4
                time.sleep(0.05)
            report["heard_truth"] = len(heard)
            t.close()
    else:
        t = _try_open(ZenohSettings(mode="client", connect=(args.connect,),
                                    tls=_identity(args, "module-1")))
        report["connected"] = t is not None
        if t is not None:
            captured: list[bytes] = []
            newer = threading.Event()

            def on_command(key: str, payload: bytes) -> None:
                captured.append(payload)
                if len(captured) == 3:   # tell the test: the coordinator is at work
                    print(json.dumps({"event": "captured"}), flush=True)

            t.subscribe(JOINT_COMMAND.key(args.robot, src=1, module=3), on_command)

            def on_election(key: str, payload: bytes) -> None:
                msg = pb.Election.FromString(payload)
                if msg.epoch > 1:
                    newer.set()

            t.subscribe(ELECTION.keyexpr(args.robot), on_election)
            report["newer_term"] = newer.wait(args.seconds)
            report["captured"] = len(captured)
            for payload in list(captured):
                t.publish(JOINT_COMMAND.key(args.robot, src=1, module=3), payload)
                report["sent"] = int(report["sent"]) + 1
            time.sleep(0.5)
            t.close()
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
