"""The lockstep's floor over Zenoh: the demo's messages alone, with no firmware and no physics.

    python bench/transport_floor.py [--sizes 7,24,100] [--ticks 500] [--router launcher|physics]
                                 [--no-memory]

N + 3 processes on loopback, as in a run over Zenoh (``deploy/launcher.py``):
this process holds the router (the launcher's role); a *physics* process
publishes one frame a tick and waits for every module's drive before the
next (the lockstep barrier); N *module* processes each answer a frame with
a drive, and every fifth tick also publish a joint state, which every module
keeps (the failover memory of ``coordinator/memory.py``); a *recorder*
process subscribes to everything. Each message is opaque bytes of about
the size of the real one, put and received through polybot's own Zenoh
transport (``bus/backends/zenoh.py``): no protobuf, no checks, no firmware,
no light field, no MuJoCo.

A run's messages are a superset of these (IR sample sets, commands, truth,
debug and status come on top), so ``rtf`` is an upper bound on the real-time
factor of any lockstep run of N modules over Zenoh on this machine, whatever
the firmware and the physics cost. Issue 15's goals over Zenoh (10x at 7
segments and the demo, 3x at 24, 1x at 100) are measured against it.

``--router physics`` measures a topology polybot does not use: the physics
process is the router itself, so a frame and a drive cross one link, not two.
``--no-memory``: the modules keep no peer's joint state (polybot's failover
needs them to), so each state goes to the recorder alone.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import queue
import resource
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from speed_goals import CHAIN_GOALS_RTF  # noqa: E402

from bus.flash import FirmwareConfig  # noqa: E402
from bus.transport import open_transport  # noqa: E402
from bus.zenoh_config import ZenohSettings, free_port, loopback_endpoint  # noqa: E402

ROOT_KEY = "floor"
STATE_EVERY_TICKS: int = FirmwareConfig.__dataclass_fields__["state_every_ticks"].default
# the mean sizes in the demo's log (g2_grow_arm over Zenoh): a SenseFrame of 7 modules
# 386 B, a Drive 112 B, a JointState 27 B
FRAME_BYTES_PER_MODULE = 55
DRIVE_BYTES = 112
STATE_BYTES = 27


def _client(endpoint: str):  # noqa: ANN202 - a bus.transport.Transport
    return open_transport("zenoh", settings=ZenohSettings(mode="client", connect=(endpoint,)))


def module(endpoint: str, module_id: int, ready: "mp.synchronize.Event",
           stop: "mp.synchronize.Event", memory_on: bool) -> None:
    """Answer each frame with a drive; every fifth tick, a joint state; keep every peer's."""
    transport = _client(endpoint)
    drive_key, state_key = f"{ROOT_KEY}/drive/{module_id}", f"{ROOT_KEY}/state/{module_id}"
    drive, state = bytes(DRIVE_BYTES), bytes(STATE_BYTES)
    memory: dict[str, bytes] = {}

    def on_frame(key: str, payload: bytes) -> None:
        tick = int.from_bytes(payload[:4], "little")
        transport.publish(drive_key, payload[:4] + drive)
        if tick % STATE_EVERY_TICKS == 0:
            transport.publish(state_key, state)

    def on_state(key: str, payload: bytes) -> None:
        memory[key] = payload

    transport.subscribe(f"{ROOT_KEY}/frame", on_frame)
    if memory_on:
        transport.subscribe(f"{ROOT_KEY}/state/*", on_state)
    ready.set()
    stop.wait(3600)
    transport.close()


def recorder(endpoint: str, ready: "mp.synchronize.Event", stop: "mp.synchronize.Event") -> None:
    """Take every message, as the recorder's one wildcard subscription does."""
    transport = _client(endpoint)
    seen = [0, 0]

    def on_any(key: str, payload: bytes) -> None:
        seen[0] += 1
        seen[1] += len(payload)

    transport.subscribe(f"{ROOT_KEY}/**", on_any)
    ready.set()
    stop.wait(3600)
    transport.close()


def physics(endpoint: str, n: int, ticks: int, warmup: int, ready: "mp.synchronize.Event",
            go: "mp.synchronize.Event", result: "mp.Queue[dict[str, float]]",
            is_router: bool) -> None:
    """Publish a frame, wait for all ``n`` drives of that tick, and again; time ``ticks`` of it."""
    transport = (open_transport("zenoh", settings=ZenohSettings(mode="router", listen=(endpoint,)))
                 if is_router else _client(endpoint))
    cond = threading.Condition()
    got = {"tick": -1, "drives": 0}

    def on_drive(key: str, payload: bytes) -> None:
        with cond:
            if int.from_bytes(payload[:4], "little") == got["tick"]:
                got["drives"] += 1
                if got["drives"] == n:
                    cond.notify()

    transport.subscribe(f"{ROOT_KEY}/drive/*", on_drive)
    ready.set()
    go.wait(600)
    frame_body = bytes(FRAME_BYTES_PER_MODULE * n)
    t0 = c0 = 0.0
    for tick in range(warmup + ticks):
        if tick == warmup:
            t0, c0 = time.perf_counter(), time.process_time()
        with cond:
            got["tick"], got["drives"] = tick, 0
            while True:   # a frame the subscriptions missed while they spread: sent again
                transport.publish(f"{ROOT_KEY}/frame", tick.to_bytes(4, "little") + frame_body)
                if cond.wait_for(lambda: got["drives"] >= n, timeout=2.0 if tick < warmup else 30):
                    break
                if tick >= warmup:
                    raise SystemExit(f"tick {tick}: only {got['drives']} of {n} drives in 30 s")
                got["drives"] = 0
    result.put({"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0})
    transport.close()


def measure(n: int, ticks: int, warmup: int, period_ms: float, router_in: str,
            memory_on: bool) -> dict[str, object]:
    endpoint = loopback_endpoint(free_port())
    router = (open_transport("zenoh", settings=ZenohSettings(mode="router", listen=(endpoint,)))
              if router_in == "launcher" else None)
    ctx = mp.get_context("spawn")
    stop, go, result = ctx.Event(), ctx.Event(), ctx.Queue()
    physics_ready = ctx.Event()
    physics_process = ctx.Process(target=physics, args=(endpoint, n, ticks, warmup, physics_ready,
                                                        go, result, router_in == "physics"),
                                  daemon=True)
    others = [(ctx.Process(target=module, args=(endpoint, i + 1, ready, stop, memory_on),
                          daemon=True), ready)
              for i, ready in enumerate(ctx.Event() for _ in range(n))]
    ready = ctx.Event()
    others.append((ctx.Process(target=recorder, args=(endpoint, ready, stop), daemon=True), ready))
    children = [physics_process, *(process for process, _ in others)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    router_cpu0 = time.process_time()
    try:
        physics_process.start()
        # the router's process first: a client that finds no router gives up
        if router_in == "physics" and not physics_ready.wait(300):
            raise SystemExit("the physics process (the router) did not start within 300 s")
        for process, _ in others:
            process.start()
        for i, event in enumerate([physics_ready, *(event for _, event in others)]):
            if not event.wait(300):
                raise SystemExit(f"process {i} of {n + 2} did not start within 300 s")
        time.sleep(1.0)                          # let every subscription reach the router
        router_cpu0 = time.process_time()
        go.set()
        while True:     # the physics process ends with the result, or says why it has none
            try:
                timed = result.get(timeout=1.0)
                break
            except queue.Empty:
                if not physics_process.is_alive():
                    raise SystemExit(f"{n} modules: the physics process ended without a "
                                     "result (its error is above)") from None
        router_cpu = time.process_time() - router_cpu0
    finally:
        stop.set()
        for child in children:
            child.join(30)
            if child.is_alive():
                child.kill()
                child.join(5)
        if router is not None:
            router.close()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    children_cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    sim_s = ticks * period_ms / 1000.0
    rtf = sim_s / timed["wall_s"]
    return {
        "modules": n, "processes": n + 3 if router_in == "launcher" else n + 2,
        "router_in": router_in, "failover_memory": memory_on, "ticks": ticks, "sim_s": sim_s,
        "wall_s": round(timed["wall_s"], 3), "rtf": round(rtf, 2),
        "ms_per_tick": round(timed["wall_s"] / ticks * 1000.0, 3),
        "puts_per_tick": round(1 + n + n / STATE_EVERY_TICKS, 1),
        # the frame to N modules and the recorder; each drive to the physics and the recorder;
        # each joint state to the recorder and, with the memory, every module (itself too)
        "deliveries_per_tick": round((n + 1) + 2 * n
                                     + n / STATE_EVERY_TICKS * ((n if memory_on else 0) + 1), 1),
        "physics_cpu_ms_per_tick": round(timed["cpu_s"] / ticks * 1000.0, 3),
        "router_cpu_ms_per_tick": round(router_cpu / ticks * 1000.0, 3),
        # every child's CPU, start-up and warm-up included (their start-up is not a tick's)
        "children_cpu_s_whole_run": round(children_cpu, 2),
        "goal_rtf": CHAIN_GOALS_RTF.get(n),
        "floor_above_goal": None if n not in CHAIN_GOALS_RTF else rtf >= CHAIN_GOALS_RTF[n],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="7,24,100", help="module counts, comma-separated")
    ap.add_argument("--ticks", type=int, default=500, help="timed ticks per size")
    ap.add_argument("--warmup", type=int, default=50, help="ticks before the timing starts")
    ap.add_argument("--period-ms", type=float, default=20.0, help="the control period")
    ap.add_argument("--router", choices=("launcher", "physics"), default="launcher",
                    help="which process is the router: its own (as polybot runs), or the physics")
    ap.add_argument("--no-memory", action="store_true",
                    help="modules keep no peer's joint state (polybot's failover needs them)")
    args = ap.parse_args()
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s]
    except ValueError:
        print(f"--sizes {args.sizes!r}: give module counts such as 7,24,100", file=sys.stderr)
        return 2
    if not sizes or min(sizes) < 1 or args.ticks < 1 or args.warmup < 1:
        print("--sizes, --ticks and --warmup must be at least 1", file=sys.stderr)
        return 2
    cases = []
    for n in sizes:
        print(f"transport floor: {n} modules ({n + 3} processes), {args.ticks} ticks ...",
              file=sys.stderr, flush=True)
        cases.append(measure(n, args.ticks, args.warmup, args.period_ms, args.router,
                             not args.no_memory))
    print(json.dumps({
        "benchmark": "transport_floor",
        "what": "a lockstep tick's frame, drives and joint states over Zenoh (one router, "
                "loopback), opaque bytes, no firmware or physics: the upper bound of a run's "
                "real-time factor",
        "cases": cases,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
