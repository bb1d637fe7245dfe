"""The physics server's cost per control tick with IR on, against chain length (prints JSON).

    python bench/physics_tick.py [--sim-s 20] [--sizes 7,24,48]

Each case is a planar G2 chain whose tip faces a one-segment arm 30 mm away,
as in the demo; with ``ir`` on, both docking faces get emitter slots and
are re-synced every second, so every tick carries emitter pulses and
detector samples through the light field. Real firmware runs in the same
process (local transport); the figures are the physics server's own time
per tick: the light field, the latches, pins and face-to-face IR, the MuJoCo
steps and the ground truth, split into parts.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import uuid
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bus.catalogue import SLOT_ASSIGN, SLOT_SYNC  # noqa: E402
from bus.node import Node  # noqa: E402
from bus.proto import polybot_pb2 as pb  # noqa: E402
from bus.transport import open_transport  # noqa: E402
from deploy.flash import module_configs  # noqa: E402
from modules.runtime import ModuleRuntime  # noqa: E402
from physics.scenario import parse_scenario  # noqa: E402
from physics.server import PhysicsServer  # noqa: E402

N_SLOTS, SLOT_US = 4, 8000


def scenario(n: int, sim_s: float):
    L = 60.0
    return parse_scenario({
        "robot": f"tick{n}", "generation": "G2", "planar": True, "seed": 1,
        "time": {"max_duration_s": sim_s},
        "chain": [{"name": "arm", "links": ["segment"] * n},
                  {"name": "single", "links": ["segment"],
                   "base_position_mm": [n * L + 30 + L, 0, 0], "base_rpy_deg": [0, 0, 180]}],
    })


def timed(obj: object, name: str, totals: dict[str, float]) -> None:
    fn = getattr(obj, name)

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            totals[name] += time.perf_counter() - t0

    setattr(obj, name, wrapper)


def run_case(n: int, sim_s: float, ir: bool) -> dict:
    sc = scenario(n, sim_s)
    channel = uuid.uuid4().hex
    ids = sc.module_ids
    nodes = {i: Node(open_transport("local", channel=channel), sc.robot, i) for i in [0, *ids]}
    try:
        for config in module_configs(sc):
            ModuleRuntime(nodes[config.firmware.module_id], config)
        server = PhysicsServer(nodes[0], sc, "lockstep")
        totals: dict[str, float] = defaultdict(float)
        timed(server, "_apply_light", totals)
        timed(server, "_apply_faces", totals)
        timed(server.connectors, "step", totals)
        timed(server, "_publish_truth", totals)
        # The slots come from the elected coordinator (the lowest id, term 1), as in a
        # docking: the firmware refuses them from anyone else.
        driver = nodes[min(ids)]
        tip, other = ids[n - 1], ids[n]
        cycle_ns = N_SLOTS * SLOT_US * 1000
        mj_time = [0.0]
        import mujoco

        step = mujoco.mj_step

        def counted_step(m, d, nstep=1):   # the server steps a tick's substeps in one call
            t0 = time.perf_counter()
            step(m, d, nstep)
            mj_time[0] += time.perf_counter() - t0

        mujoco.mj_step = counted_step

        def drive(tick: int) -> None:
            if not ir:
                return
            driver.stamp_ns = tick * server.period_ns
            if tick == 1:
                for slot, module in enumerate((tip, other)):
                    driver.publish(SLOT_ASSIGN, pb.SlotAssign(
                        epoch=1, target_module=module, face=1, slot=slot, n_slots=N_SLOTS,
                        slot_us=SLOT_US), module=module)
            if tick % 50 == 2:
                driver.publish(SLOT_SYNC, pb.SlotSync(epoch=1, phase_us=(driver.stamp_ns % cycle_ns) // 1000))

        server.on_tick = drive
        t0 = time.perf_counter()
        try:
            server.run()
        finally:
            mujoco.mj_step = step
        wall = time.perf_counter() - t0
        ticks = server.tick
        us = lambda s: round(s / ticks * 1e6, 1)  # noqa: E731
        physics = (totals["_apply_light"] + totals["_apply_faces"] + totals["step"]
                   + totals["_publish_truth"] + mj_time[0])
        return {"segments": n + 1, "ir": ir, "ticks": ticks,
                "physics_us_per_tick": us(physics),
                "light_us": us(totals["_apply_light"]),
                "latches_us": us(totals["step"] + totals["_apply_faces"]),
                "mujoco_us": us(mj_time[0]), "truth_us": us(totals["_publish_truth"]),
                "whole_tick_us": us(wall), "local_rtf": round(sim_s / wall, 2)}
    finally:
        for node in nodes.values():
            node.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim-s", type=float, default=20.0)
    p.add_argument("--sizes", default="7,24,48", help="segments in all (the arm plus one)")
    args = p.parse_args()
    results = []
    for total in [int(s) for s in args.sizes.split(",")]:
        for ir in (False, True):
            row = run_case(total - 1, args.sim_s, ir)
            print(json.dumps(row), file=sys.stderr)
            results.append(row)
    print(json.dumps({"benchmark": "physics_tick", "cpus": os.cpu_count(),
                      "machine": platform.machine(), "python": platform.python_version(),
                      "control_period_ms": 20, "results": results}, indent=2))


if __name__ == "__main__":
    main()
