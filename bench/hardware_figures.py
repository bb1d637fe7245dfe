"""Measured figures of the emulated hardware, against the paper's (prints JSON).

    python bench/hardware_figures.py

Each figure is measured from the same model code the physics server runs:
the IR cut-off and saturation distances, angle sensitivity, how well a
model-based distance estimate does on each generation, latch and SMA
timing, the seat rate near the edge of the pins' tolerance with and without
wiggling, the sag of a 24-segment chain, and how soon unsynced slots overlap.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from deploy.paper import latch_near_edge  # noqa: E402
from physics.latch import LatchState, SmaLatch, SmaParams  # noqa: E402
from physics.optics import ambient_subtracted, sample_plate  # noqa: E402
from physics.parts.datasheet import DATASHEETS, datasheet  # noqa: E402
from physics.parts.ir_model import facing_readings  # noqa: E402
from physics.parts.ir_parts import ADC_MAX  # noqa: E402
from physics.parts.mating import MatingError, aligned_offset  # noqa: E402
from physics.pins import CaptureModel  # noqa: E402

MM, DEG = 1e-3, math.pi / 180


def strongest(gen: str, gap_m: float) -> float:
    return float(facing_readings(gen, aligned_offset(gap_m)).max())


def ir_figures() -> dict:
    grid = np.arange(0.0, 80.0, 0.25)
    g2 = [strongest("G2", g * MM) for g in grid]
    g3 = [strongest("G3", g * MM) for g in grid]
    g2_blind_below = float(grid[next(i for i, v in enumerate(g2) if v > 0)])
    g3_saturated_to = float(grid[max(i for i, v in enumerate(g3) if v >= ADC_MAX)])
    c15 = np.array(math.cos(15 * DEG))
    one = np.array(1.0)
    tilt = {}
    for gen in tuple(DATASHEETS):
        m = datasheet(gen).ir.optics.model
        tilt[gen] = float(1 - m.emitter_response(c15, one) / m.emitter_response(one, one))
    # Model-based distance estimate (nominal model, 1-D search) on sampled plates.
    fit_grid = np.arange(5.0, 90.0, 0.25) * MM
    errors = {}
    for gen in tuple(DATASHEETS):
        offsets = np.repeat(aligned_offset(0.0)[None, :], len(fit_grid), axis=0)
        offsets[:, 0] = fit_grid
        table = facing_readings(gen, offsets)
        errs = []
        for seed in range(100):
            rng = np.random.default_rng(seed)
            p1, p2 = sample_plate(gen, rng), sample_plate(gen, rng)
            for gap in (30 * MM, 40 * MM):
                clean = facing_readings(gen, aligned_offset(gap), p1, p2)
                measured = ambient_subtracted(clean, 60.0, 60.0, rng)
                fit = fit_grid[np.argmin(((table - measured) ** 2).sum(axis=1))]
                errs.append(abs(fit - gap) / MM)
        errors[gen] = {"median_mm": round(float(np.median(errs)), 2),
                       "p90_mm": round(float(np.percentile(errs, 90)), 2)}
    return {
        "g2_signal_zero_below_mm": g2_blind_below,
        "g3_saturated_up_to_mm": g3_saturated_to,
        "g3_strongest_at_50mm_counts": round(strongest("G3", 0.050)),
        "part_drop_at_15deg": {k: round(v, 3) for k, v in tilt.items()},
        "g2_over_g3_angle_sensitivity": round(tilt["G2"] / tilt["G3"], 1),
        "distance_estimate_error_200_plates": errors,
    }


def latch_figures() -> dict:
    params = SmaParams()
    latch = SmaLatch(params)
    dt, t, opened = 0.02, 0.0, None
    while t < 30 and opened is None:
        t += dt
        if latch.step(dt, params.nominal_current_a, False).state is LatchState.OPEN:
            opened = t
    closed = None
    t = 0.0
    while t < 30 and closed is None:
        t += dt
        if latch.step(dt, 0.0, False).state is LatchState.CLOSED_EMPTY:
            closed = t
    cap = CaptureModel()
    edge = latch_near_edge(1000)
    inside = MatingError.ideal(lateral_m=2.95 * MM)
    outside = MatingError.ideal(lateral_m=3.05 * MM)
    return {
        "sma_open_s": round(opened, 2) if opened else None,
        "sma_close_after_current_off_s": round(closed, 2) if closed else None,
        "latched_near_edge_one_press": edge["single"],
        "latched_near_edge_5_wiggles_while_pressing": edge["wiggle_pressing"],
        "latched_near_edge_5_wiggles_after_the_latches_close": edge["wiggle_after_close"],
        "near_edge_error": "2.6 mm lateral, 4 deg tilt",
        "jam_probability_at_the_edge_assumed": edge["jam_prob_edge"],
        "captured_at_2.95mm": bool(cap.in_tolerance(inside)),
        "captured_at_3.05mm": bool(cap.in_tolerance(outside)),
    }


def slot_figures(seed: int = 5, sim_s: float = 30.0) -> dict:
    """Two G3 faces 30 mm apart with slots 0 and 1, synced once at the start only."""
    import uuid

    from bus.catalogue import IR_SAMPLES, SLOT_ASSIGN, SLOT_SYNC
    from bus.node import Node
    from bus.proto import polybot_pb2 as pb
    from bus.transport import open_transport
    from deploy.flash import module_configs
    from modules.runtime import ModuleRuntime
    from physics.scenario import parse_scenario
    from physics.server import PhysicsServer
    from physics.variation import module_hardware

    sc = parse_scenario({
        "robot": "slots", "generation": "G3", "planar": True, "seed": seed,
        "time": {"max_duration_s": sim_s},
        "chain": [{"name": "a", "links": ["segment"]},
                  {"name": "b", "links": ["segment"], "base_position_mm": [130, 0, 0],
                   "base_rpy_deg": [0, 0, 180]}]})
    hw = module_hardware(sc)
    channel = uuid.uuid4().hex
    nodes = [Node(open_transport("local", channel=channel), sc.robot, i) for i in range(4)]
    overlaps: list[float] = []
    # The bench plays the coordinator's part on the coordinator's (module 1's) own node:
    # firmware acts only on its term's coordinator, and another node sending in module 1's
    # name would be refused by module 1 as an impostor (its slot never assigned).
    driver = nodes[1]
    try:
        driver.subscribe(IR_SAMPLES, lambda m, k: overlaps.append(m.header.stamp_ns / 1e9)
                         if m.overlap else None)
        for config in module_configs(sc):
            ModuleRuntime(nodes[config.firmware.module_id], config)
        server = PhysicsServer(nodes[0], sc, "lockstep")

        def drive(tick: int) -> None:
            driver.stamp_ns = tick * server.period_ns
            if tick == 1:
                for slot, module in enumerate((1, 2)):
                    driver.publish(SLOT_ASSIGN, pb.SlotAssign(
                        epoch=1, target_module=module, face=1, slot=slot, n_slots=8,
                        slot_us=8000), module=module)
            if tick == 2:
                driver.publish(SLOT_SYNC, pb.SlotSync(
                    epoch=1, phase_us=(driver.stamp_ns % 64_000_000) // 1000))

        server.on_tick = drive
        server.run()
    finally:
        for n in nodes:
            n.close()
    return {"relative_drift_ppm": round(abs(hw[1].clock_drift_ppm - hw[2].clock_drift_ppm), 1),
            "first_overlap_without_resync_s": round(overlaps[0], 2) if overlaps else None,
            "dark_gap_ms": 0.5}


def main() -> None:
    print(json.dumps({"benchmark": "hardware_figures", "ir": ir_figures(),
                      "latch": latch_figures(), "slots": slot_figures()}, indent=2))


if __name__ == "__main__":
    main()
