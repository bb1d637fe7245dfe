"""The coordinator's loop latency over Zenoh: IR sample set published to motion command received.

    python bench/loop_latency.py [--cycles 300] [--period-ms 20]

Two processes on loopback, joined by a Zenoh router this script starts:

* the *modules* (this process) publish, every period, the two docking
  faces' IR sample sets of the G3 seven-to-one scenario (values from the
  optics model for the moving face where long range leaves it, 2 mm off
  centre), then wait for the joint command to the moving chain's last
  module, and time it (a cycle whose command is not back within 1 s counts
  as lost);
* the *coordinator* (a spawned process) is the real docking task
  (``coordinator.docking.Dock``) in medium range: on each complete pair of
  sets it assembles the readings, takes the centering step, solves the
  inverse kinematics of the move ``T_g = T . T_o`` and sends the joint
  commands, the way its medium-range script does each step.

The coordinator here acts on arrival; inside a module process it acts on
its next control tick, which adds up to one control period (20 ms by
default) on top of this figure. Goals (issue 15): p50 at most 1 ms, p99 at
most 2 ms, and the step's own computation at most 0.3 ms at p50: readings,
centering and IK, timed inside the coordinator process as its thread's CPU
time (other processes' load on a shared machine does not add to it), less
that of its sends (the joint commands' encoding and Zenoh puts, reported
apart).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import queue
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bus.catalogue import IR_SAMPLES, JOINT_COMMAND  # noqa: E402
from bus.node import Node  # noqa: E402
from bus.proto import polybot_pb2 as pb  # noqa: E402
from bus.transport import open_transport  # noqa: E402
from bus.zenoh_config import ZenohSettings, free_port, loopback_endpoint  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "g3_dock_7_1.toml"
ROBOT = "latency"
GOAL_P50_MS = 1.0
GOAL_P99_MS = 2.0
GOAL_STEP_MS = 0.3
TIP = 7


def coordinator(endpoint: str, ready: "mp.synchronize.Event", stop: "mp.synchronize.Event",
                timings: "mp.Queue[list[tuple[float, float, float]]]") -> None:
    """The docking task in medium range, stepping once per complete pair of IR sample sets.

    Puts on ``timings``, once stopped, each step's thread CPU time, wall time and the
    thread CPU time of its sends (encoding and Zenoh puts), in ms.
    """
    from bus.port import RobotBusPort
    from coordinator.docking.centering import CenteringPolicy
    from coordinator.docking.motion import move_face
    from physics.parts.geometry import invert
    from physics.parts.mating import offset_transform

    node = Node(open_transport("zenoh", settings=ZenohSettings(mode="client",
                                                               connect=(endpoint,))),
                ROBOT, 1, inline=True, name="coordinator")
    port = RobotBusPort(node, lockstep=False)
    dock, _, _ = approach(port)
    ctx = dock.ctx
    sending = [0]                       # ns of thread CPU in sends, this step

    def timed_send(topic: object, msg: object, **ids: object) -> None:
        t0 = time.thread_time_ns()
        RobotBusPort.send(port, topic, msg, **ids)     # type: ignore[arg-type]
        sending[0] += time.thread_time_ns() - t0

    port.send = timed_send              # type: ignore[method-assign]
    assert ctx.ir.readings is not None
    policy = CenteringPolicy(ctx.sheet, ctx.profile, ctx.planar)
    lock = threading.Lock()
    times: list[tuple[float, float, float]] = []

    def on_set(msg: pb.IrSampleSet, key: str) -> None:
        try:
            sending[0] = 0
            cpu0, wall0 = time.thread_time_ns(), time.perf_counter_ns()
            if step(msg):
                times.append(((time.thread_time_ns() - cpu0) / 1e6,
                              (time.perf_counter_ns() - wall0) / 1e6, sending[0] / 1e6))
        except Exception as err:   # noqa: BLE001 - the bench must say why, not hang
            print(f"coordinator step failed: {err!r}", file=sys.stderr)
            raise

    def step(msg: pb.IrSampleSet) -> bool:
        with lock:
            now = time.monotonic()
            ctx.ir.add(msg, now)
            readings = ctx.ir.readings.centering_readings(now - 0.1)
            if readings is None or msg.header.src != ctx.target:
                return False
            model = ctx.model_offset()
            p, delta, _ = policy.centering(readings, model, ctx.profile.medium_end_gap_m)
            t_m, _ = ctx.poses()
            goal = t_m @ invert(offset_transform(p)) @ offset_transform(p + delta)
            move = move_face(ctx, goal, required=False)
            next(move)                  # solves the IK and sends the commands
            move.close()
            return True

    node.subscribe(IR_SAMPLES, on_set)
    ready.set()
    stop.wait(600)
    node.close()
    with lock:
        timings.put(list(times))


class _Silent:
    """A bus port that sends nothing (the modules' side only needs the poses)."""

    def listen(self, *args: object) -> None:
        pass

    def send(self, *args: object, **ids: object) -> None:
        pass


def approach(port: object) -> tuple[object, np.ndarray, np.ndarray]:
    """The docking task at the start of medium range: the arm where long range puts it.

    Returns the task and the target and moving faces' poses, the same in
    both processes (the IR sets are the optics model's for these poses,
    the moving face 2 mm off centre).
    """
    from coordinator.docking import Dock
    from coordinator.docking.long_range import plan
    from coordinator.docking.motion import ik
    from deploy.flash import module_configs
    from physics.parts.geometry import transform
    from physics.scenario import load_scenario

    config = module_configs(load_scenario(SCENARIO))[0].firmware
    dock = Dock(config, 1, port)   # type: ignore[arg-type]
    ctx = dock.ctx
    ctx.angles = {m: 0.0 for m in config.robot_module_ids}
    chain = ctx.model.mover
    result = ik(ctx, chain, plan(ctx), ctx.theta(chain))
    ctx.angles.update(zip(chain.module_ids, (float(t) for t in result.theta)))
    ctx.ir.renew(ctx.orientation)
    t_m, t_t = ctx.poses()
    return dock, t_t, t_m @ transform((0.0, 0.002, 0.0))


def _sets(t_pose: np.ndarray, m_pose: np.ndarray, stamp_ns: int, cycle: int
          ) -> list[pb.IrSampleSet]:
    """What faces (7, 1) and (8, 1) publish: each the other's emitters on its detectors."""
    from physics.parts.ir_model import intensity_matrix, nominal_plate

    plate = nominal_plate("G3")
    out = []
    for src, slot, matrix in ((7, 1, intensity_matrix(plate, t_pose, plate, m_pose)),
                              (8, 0, intensity_matrix(plate, m_pose, plate, t_pose))):
        out.append(pb.IrSampleSet(header=pb.Header(src=src, stamp_ns=stamp_ns),
                                  face=1, slot=slot, cycle=cycle % 16,
                                  n_detectors=matrix.shape[1],
                                  values=[int(round(v)) for v in matrix.reshape(-1)]))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=300)
    ap.add_argument("--period-ms", type=float, default=20.0)
    args = ap.parse_args()

    endpoint = loopback_endpoint(free_port())
    router = open_transport("zenoh", settings=ZenohSettings(mode="router", listen=(endpoint,)))
    ctx = mp.get_context("spawn")
    ready, stop, timings = ctx.Event(), ctx.Event(), ctx.Queue()
    child = ctx.Process(target=coordinator, args=(endpoint, ready, stop, timings), daemon=True)
    child.start()
    client = ZenohSettings(mode="client", connect=(endpoint,))
    # One node per module, as the header names its sender.
    node, node8 = (Node(open_transport("zenoh", settings=client), ROBOT, m, inline=True,
                        name=f"module {m}") for m in (7, 8))
    arrived = threading.Event()
    node.subscribe(JOINT_COMMAND, lambda m, k: arrived.set(),
                   JOINT_COMMAND.keyexpr(ROBOT, module=TIP))
    latencies: list[float] = []
    steps: list[tuple[float, float, float]] = []
    _, t_pose, m_pose = approach(_Silent())
    try:
        if not ready.wait(60):
            raise SystemExit("the coordinator process did not start within 60 s")
        time.sleep(0.5)                              # let the subscriptions propagate
        for cycle in range(args.cycles + 20):
            moving, target = _sets(t_pose, m_pose, time.monotonic_ns(), cycle)
            arrived.clear()
            node.publish(IR_SAMPLES, moving, module=7)
            t0 = time.perf_counter()
            node8.publish(IR_SAMPLES, target, module=8)  # completes the pair: the step runs
            if arrived.wait(1.0) and cycle >= 20:        # the first 20 warm the caches
                latencies.append((time.perf_counter() - t0) * 1000.0)
            time.sleep(args.period_ms / 1000.0)
    finally:
        stop.set()
        try:
            steps = timings.get(timeout=10)[20:]     # the same warm-up as the latencies
        except queue.Empty:
            print("the coordinator process sent no step timings", file=sys.stderr)
        child.join(10)
        if child.is_alive():
            child.kill()
        node.close()
        node8.close()
        router.close()
    if not latencies:
        print(json.dumps({"error": "no joint command came back"}))
        return 1
    lat = np.array(latencies)
    cpu, wall, sends = (np.array(column) for column in zip(*steps)) if steps else \
        (np.full(1, np.nan),) * 3

    def pct(a: np.ndarray, q: float) -> float:
        return round(float(np.percentile(a, q)), 3)

    p50, p99, step50 = pct(lat, 50), pct(lat, 99), pct(cpu - sends, 50)
    print(json.dumps({
        "benchmark": "coordinator_loop_latency",
        "transport": "zenoh (loopback, one router)",
        "path": "IR sample set published -> medium-range step (readings, centering, IK) -> "
                "joint command received",
        "cycles": len(lat), "lost": args.cycles - len(lat),
        "p50_ms": p50, "p99_ms": p99, "max_ms": round(float(lat.max()), 3),
        "goal_p50_ms": GOAL_P50_MS, "goal_p99_ms": GOAL_P99_MS,
        # The coordinator's step timed in its process: all of it (CPU and wall), its
        # sends (7 joint commands: encoding and Zenoh puts), and its computation (the rest).
        "steps": len(steps),
        "step_cpu_p50_ms": pct(cpu, 50), "step_cpu_p99_ms": pct(cpu, 99),
        "step_wall_p50_ms": pct(wall, 50), "step_wall_p99_ms": pct(wall, 99),
        "step_sends_cpu_p50_ms": pct(sends, 50),
        "step_compute_cpu_p50_ms": step50, "step_compute_cpu_p99_ms": pct(cpu - sends, 99),
        "goal_step_compute_cpu_p50_ms": GOAL_STEP_MS,
        "transport_and_wakeups_p50_ms": round(p50 - pct(wall, 50), 3),
        "meets_goal": {"p50": p50 <= GOAL_P50_MS, "p99": p99 <= GOAL_P99_MS,
                       "step": step50 <= GOAL_STEP_MS},
        "note": "acting on arrival; a module process acts on its next control tick, "
                "adding up to one control period",
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
