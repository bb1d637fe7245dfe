"""Emitter time slots on drifting clocks, end to end on the local transport.

Two G3 segments face each other 30 mm apart. A test driver plays the
coordinator's part: it gives each docking face a slot and, if asked,
re-syncs the modules' cycles. Real firmware (modules.runtime) lights the
emitters and samples the detectors; the physics server's light field adds
up whatever is lit.
"""

from __future__ import annotations


import pytest

from bus.catalogue import IR_SAMPLES, SLOT_ASSIGN, SLOT_SYNC
from bus.proto import polybot_pb2 as pb
from deploy.flash import module_configs
from modules.runtime import ModuleRuntime
from physics.scenario import parse_scenario
from physics.server import PhysicsServer
from physics.variation import module_hardware
from tests.conftest import local_nodes

N_SLOTS, SLOT_US = 8, 8000
CYCLE_NS = N_SLOTS * SLOT_US * 1000


def facing_g3(seed: int, duration_s: float):
    return parse_scenario({
        "robot": "ir", "generation": "G3", "planar": True, "seed": seed,
        "time": {"max_duration_s": duration_s},
        "chain": [
            {"name": "a", "links": ["segment"], "base_position_mm": [0, 0, 0]},
            {"name": "b", "links": ["segment"], "base_position_mm": [130, 0, 0],
             "base_rpy_deg": [0, 0, 180]},
        ],
    })


def run_slots(seed: int, duration_s: float, sync_every_s: float | None):
    """Run with slots 0 and 1 for the two docking faces; return every IR sample set."""
    sc = facing_g3(seed, duration_s)
    sets: list[pb.IrSampleSet] = []
    with local_nodes(4, "ir") as nodes:
        # The test plays the coordinator's part on the coordinator's (module 1's) own node:
        # another node sending in module 1's name would be refused by module 1 as an impostor.
        driver = nodes[1]
        driver.subscribe(IR_SAMPLES, lambda m, k: sets.append(m))
        for config in module_configs(sc):
            ModuleRuntime(nodes[config.firmware.module_id], config)
        server = PhysicsServer(nodes[0], sc, "lockstep")
        period_ns = server.period_ns
        sync_ticks = None if sync_every_s is None else round(sync_every_s * 1e9 / period_ns)

        def drive(tick: int) -> None:
            driver.stamp_ns = tick * period_ns
            if tick == 1:
                for slot, module in enumerate((1, 2)):
                    driver.publish(SLOT_ASSIGN, pb.SlotAssign(
                        epoch=1, target_module=module, face=1, slot=slot, n_slots=N_SLOTS,
                        slot_us=SLOT_US), module=module)
            if tick == 2 or (sync_ticks and tick > 2 and tick % sync_ticks == 0):
                driver.publish(SLOT_SYNC, pb.SlotSync(
                    epoch=1, phase_us=(driver.stamp_ns % CYCLE_NS) // 1000))

        server.on_tick = drive
        server.run()
    return sets


def test_synced_slots_give_clean_readings_of_the_facing_plate() -> None:
    sets = run_slots(seed=1, duration_s=3.0, sync_every_s=1.0)
    by_module = {1: [s for s in sets if s.header.src == 1], 2: [s for s in sets if s.header.src == 2]}
    cycles = 3.0 / (CYCLE_NS / 1e9)
    for module, got in by_module.items():
        assert len(got) > 0.8 * cycles, f"module {module} sent {len(got)} sets"
        assert not any(s.overlap for s in got)
        last = got[-1]
        assert last.n_detectors == 4 and len(last.values) == 16
        assert last.slot == (1 if module == 1 else 0), "each face reads the other face's slot"
        # 30 mm apart and aligned: the facing emitter-detector pairs see plenty of light
        assert max(last.values) > 100


def test_without_sync_drifting_clocks_make_slots_overlap() -> None:
    seed = 5   # clocks 58 ppm apart
    hw = module_hardware(facing_g3(seed, 1.0))
    drift = abs(hw[1].clock_drift_ppm - hw[2].clock_drift_ppm)
    assert drift > 20, "this seed's clocks must drift apart for the test to mean anything"
    # the 0.5 ms dark gap is half-used after about 0.25 ms / drift
    expected_s = 0.25e-3 / (drift * 1e-6)
    sets = run_slots(seed=seed, duration_s=3 * expected_s, sync_every_s=None)
    first = next((s for s in sets if s.overlap), None)
    assert first is not None, f"no overlap within {3 * expected_s:.0f} s at {drift:.0f} ppm"
    assert first.header.stamp_ns / 1e9 < 2 * expected_s
    assert not any(s.overlap for s in sets if s.header.stamp_ns / 1e9 < 0.5 * expected_s)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [5])   # clocks 58 ppm apart
def test_periodic_sync_keeps_slots_apart_for_ten_sim_minutes(seed: int) -> None:
    sets = run_slots(seed=seed, duration_s=600.0, sync_every_s=1.0)
    assert len(sets) > 2 * 600 / (CYCLE_NS / 1e9) * 0.9
    assert not any(s.overlap for s in sets)


def test_the_benchmark_behind_the_readmes_overlap_figure_sees_the_overlap() -> None:
    """``bench/hardware_figures.py`` plays the coordinator as this file's tests do: a driver
    in module 1's name but on another node was refused, its slot never given, no overlap."""
    import importlib.util

    from tests.conftest import ROOT

    spec = importlib.util.spec_from_file_location("hardware_figures",
                                                  ROOT / "bench" / "hardware_figures.py")
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    figures = bench.slot_figures(sim_s=6.0)
    assert figures["first_overlap_without_resync_s"] is not None
    assert 1.0 < figures["first_overlap_without_resync_s"] < 6.0
