"""Whether a Zenoh thread-pool setting loses samples: a burst published inside a receive callback.

    python bench/zenoh_burst.py [--runtime RON] [--count 20000]

Three processes on loopback, through polybot's own Zenoh transport
(``bus/backends/zenoh.py``, blocking congestion control): this one holds the
router; a *writer* client, on a trigger, publishes ``--count`` samples of 1 KB
and an end mark, all inside its receive callback (as a module publishes its
tick's messages inside the frame's callback); a *reader* client takes them
slowly (10 ms every 100 samples), so the link's queue and the sockets' buffers
fill and the writer must wait for them to drain. Both clients start with
``ZENOH_RUNTIME`` set to ``--runtime`` (default: left unset, Zenoh's own pools).

Zenoh reads ``ZENOH_RUNTIME`` (RON, ``commons/zenoh-runtime``) once per process.
Handing every pool to one worker thread saves the wake-up of a second thread
for each batch a callback puts, but then the waiting writer holds the only
thread that could drain its queue: after 5 s Zenoh closes the link and the
rest of the burst is lost. ``received`` below ``count`` shows that.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bus.transport import Transport, open_transport  # noqa: E402
from bus.zenoh_config import ZenohSettings, free_port, loopback_endpoint  # noqa: E402

RUNTIME_ENV = "ZENOH_RUNTIME"
SAMPLE_BYTES = 1000
WAIT_S = 60.0
IDLE_S = 10.0
END = b"end"


def _client(endpoint: str) -> Transport:
    return open_transport("zenoh", settings=ZenohSettings(mode="client", connect=(endpoint,)))


def writer(endpoint: str, count: int) -> None:
    """The writer client: the whole burst inside the trigger's receive callback."""
    transport = _client(endpoint)
    took, done = [0.0], threading.Event()

    def on_go(key: str, payload: bytes) -> None:
        start = time.perf_counter()
        for _ in range(count):
            transport.publish("burst/data", b"x" * SAMPLE_BYTES)
        transport.publish("burst/data", END)
        took[0] = time.perf_counter() - start
        done.set()

    transport.subscribe("burst/go", on_go)
    print("ready", flush=True)
    finished = done.wait(WAIT_S)
    print(json.dumps({"burst_s": round(took[0], 3) if finished else None}), flush=True)
    transport.close()


def reader(endpoint: str) -> None:
    """The slow reader: counts the burst until its end mark, or until it stops coming."""
    transport = _client(endpoint)
    count, end = [0], threading.Event()

    def on_data(key: str, payload: bytes) -> None:
        if payload == END:
            end.set()
            return
        count[0] += 1
        if count[0] % 100 == 0:
            time.sleep(0.01)    # a slow reader: the queues behind it fill

    transport.subscribe("burst/data", on_data)
    print("ready", flush=True)
    deadline, seen = time.monotonic() + WAIT_S, -1
    while not end.wait(IDLE_S) and time.monotonic() < deadline:
        if count[0] == seen:
            break               # nothing for IDLE_S: the rest is not coming
        seen = count[0]
    print(json.dumps({"received": count[0], "end": end.is_set()}), flush=True)
    transport.close()


def _line(child: subprocess.Popen[str], starts: str) -> str:
    """The child's next line that starts with ``starts`` (Zenoh logs its errors to stdout)."""
    for line in child.stdout:
        if line.startswith(starts):
            return line.strip()
    raise SystemExit("a burst client ended early; see its error above")


def measure(runtime: str | None, count: int) -> dict[str, object]:
    """One burst of ``count`` samples with the clients' ``ZENOH_RUNTIME`` set to ``runtime``."""
    env = {k: v for k, v in os.environ.items() if k != RUNTIME_ENV}
    if runtime is not None:
        env[RUNTIME_ENV] = runtime
    endpoint = loopback_endpoint(free_port())
    router = open_transport("zenoh", settings=ZenohSettings(mode="router", listen=(endpoint,)))
    me = [sys.executable, str(Path(__file__).resolve())]
    children = [subprocess.Popen([*me, "--role", role, "--endpoint", endpoint,
                                  "--count", str(count)],
                                 stdout=subprocess.PIPE, text=True, env=env)
                for role in ("reader", "writer")]
    try:
        for child in children:
            _line(child, "ready")
        trigger = _client(endpoint)
        try:
            trigger.publish("burst/go", b"")
            trigger.flush()
            got = json.loads(_line(children[0], "{"))
            wrote = json.loads(_line(children[1], "{"))
        finally:
            trigger.close()
        for child in children:
            child.wait(timeout=30)
    finally:
        for child in children:
            if child.poll() is None:
                child.kill()
                child.wait()
        router.close()
    return {"runtime": runtime, "count": count, "received": got["received"],
            "end_received": got["end"], "burst_s": wrote["burst_s"],
            "lost": count - got["received"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runtime", default=None,
                    help="ZENOH_RUNTIME for the two clients (RON); default: Zenoh's own pools")
    ap.add_argument("--count", type=int, default=20_000, help="1 KB samples in the burst")
    ap.add_argument("--role", choices=("reader", "writer"), help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "reader":
        reader(args.endpoint)
        return 0
    if args.role == "writer":
        writer(args.endpoint, args.count)
        return 0
    if args.count < 1:
        print(f"--count {args.count}: need at least one sample; pass e.g. --count 20000",
              file=sys.stderr)
        return 2
    print(json.dumps({
        "benchmark": "zenoh_burst",
        "what": "a burst published inside a receive callback to a slow reader: does every "
                "sample arrive?",
        "result": measure(args.runtime, args.count),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
