"""What mutual TLS and access control cost one message (prints JSON).

    python bench/mtls.py [--round-trips 2000] [--payload 64]

A router and two clients on loopback, as a host's processes and its router
are: one client publishes a ``--payload``-byte message, the other echoes it
back, ``--round-trips`` times (the cases take turns in ``--rounds``), over plain TCP, over mutual TLS, and over
mutual TLS with access control (the rules of a module's and the
supervisor's identities, ``deploy/hosts/access.py``). Reports the median and
90th percentile round trip of each, and the overhead against TCP.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bus.transport import open_transport  # noqa: E402
from bus.zenoh_config import LOOPBACK, TlsFiles, ZenohSettings, free_port  # noqa: E402
from deploy.hosts import access, certs  # noqa: E402

ROBOT = "bench"
PING = f"polybot/{ROBOT}/bus/joint_cmd/1/2"     # the coordinator (module 1) to module 2
PONG = f"polybot/{ROBOT}/bus/joint_state/2"     # module 2 answers with its state
CASES = ("tcp", "mtls", "mtls_acl")


def acl() -> dict:
    rights = [("module-1", access.role_rights("module-1", ROBOT)),
              ("module-2", access.role_rights("module-2", ROBOT))]
    return access.acl_document(rights)


def measure(case: str, folder: Path, n: int, payload: bytes) -> list[float]:
    port = free_port()
    scheme = "tcp" if case == "tcp" else "tls"
    endpoint = f"{scheme}/{LOOPBACK}:{port}"

    def files(name: str) -> TlsFiles | None:
        if case == "tcp":
            return None
        return TlsFiles(str(folder / "ca.pem"), str(folder / f"{name}.pem"),
                        str(folder / f"{name}.key"))

    extra = {"access_control": acl()} if case == "mtls_acl" else {}
    router = open_transport("zenoh", settings=ZenohSettings(mode="router", listen=(endpoint,),
                                                            tls=files("host-bench"), extra=extra))
    ping = open_transport("zenoh", settings=ZenohSettings(mode="client", connect=(endpoint,),
                                                          tls=files("module-1")))
    pong = open_transport("zenoh", settings=ZenohSettings(mode="client", connect=(endpoint,),
                                                          tls=files("module-2")))
    got = threading.Event()
    try:
        pong.subscribe(PING, lambda k, p: pong.publish(PONG, p))
        ping.subscribe(PONG, lambda k, p: got.set())
        time.sleep(0.5)
        rtts = []
        for i in range(n + 50):
            got.clear()
            t0 = time.perf_counter()
            ping.publish(PING, payload)
            if not got.wait(2.0):
                raise SystemExit(f"{case}: no echo (round trip {i})")
            if i >= 50:   # the first ones warm up
                rtts.append(time.perf_counter() - t0)
        return rtts
    finally:
        ping.close()
        pong.close()
        router.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--round-trips", type=int, default=2000)
    p.add_argument("--payload", type=int, default=64)
    p.add_argument("--rounds", type=int, default=5, help="the cases take turns this many times")
    args = p.parse_args()
    result: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="polybot-mtls-bench-") as tmp:
        folder = Path(tmp)
        certs.make_all(folder, {"bench": None}, [1, 2], days=1)
        samples: dict[str, list[float]] = {c: [] for c in CASES}
        for _ in range(args.rounds):     # interleaved, so that a busy machine weighs on all
            for case in CASES:
                samples[case] += measure(case, folder, args.round_trips // args.rounds,
                                         bytes(args.payload))
        for case, rtts in samples.items():
            rtts.sort()
            result[case] = {"median_us": round(statistics.median(rtts) * 1e6, 1),
                            "p90_us": round(rtts[int(0.9 * len(rtts))] * 1e6, 1)}
    base = result["tcp"]["median_us"]
    print(json.dumps({
        "benchmark": "mtls", "round_trips": args.round_trips, "rounds": args.rounds,
        "payload_bytes": args.payload,
        **result,
        "mtls_overhead_us": round(result["mtls"]["median_us"] - base, 1),
        "mtls_acl_overhead_us": round(result["mtls_acl"]["median_us"] - base, 1),
        "mtls_acl_overhead_pct": round(100 * (result["mtls_acl"]["median_us"] / base - 1), 1),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }, indent=2))


if __name__ == "__main__":
    main()
