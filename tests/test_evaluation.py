"""`polybot eval`: seeded trials, their aggregate, and the same trial on either transport."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bus.errors import PolybotError
from deploy.evaluation import aggregate, failed_check, failed_phase, wilson
from physics.trial import trial_scenario, trial_seed
from physics.scenario import load_scenario
from tests.conftest import TEST_SCENARIOS, run_polybot

QUICK = TEST_SCENARIOS / "eval_quick.toml"


def test_wilson_interval_matches_the_textbook() -> None:
    assert wilson(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson(0, 0) == (0.0, 1.0)


def test_trials_differ_from_each_other_and_repeat_themselves() -> None:
    base = load_scenario(QUICK)
    a, b = trial_scenario(base, 0, "tuning"), trial_scenario(base, 1, "tuning")
    assert a.seed == trial_seed(base.seed, 0, "tuning") != b.seed
    assert a.chains[0].links[0].joint_deg != b.chains[0].links[0].joint_deg
    assert a.chains[1].frame_error_position != b.chains[1].frame_error_position
    assert a.chains[1].frame_error_position[2] == 0.0, "planar: the frame stays in the plane"
    assert abs(a.chains[1].frame_error_rpy_deg[2]) <= 2.0
    assert trial_scenario(base, 0, "tuning") == a
    assert a.trial == (base.seed, 0, "tuning")


def test_the_two_seed_streams_never_share_a_trial() -> None:
    tuning = {trial_seed(3, i, "tuning") for i in range(500)}
    held_out = {trial_seed(3, i, "evaluation") for i in range(500)}
    assert not tuning & held_out


def test_no_test_can_build_a_held_out_trial() -> None:
    """conftest sets POLYBOT_HELD_OUT=forbid: the evaluation stream is out of the tests' reach."""
    with pytest.raises(PolybotError, match="held out"):
        trial_scenario(load_scenario(QUICK), 0, "evaluation")
    done = run_polybot("eval", str(QUICK), "--trials", "1", "--out", "/tmp/never-written")
    assert done.returncode == 2 and "held out" in done.stderr and len(done.stderr.splitlines()) == 1


def _summary(trial: int, ok: list[bool | None], lateral: float, failure: str = "",
             check: str = "") -> dict:
    names = ["long_range", "medium_range"]
    err = {"translation_mm": lateral, "lateral_mm": lateral, "gap_mm": 25.0, "roll_deg": 0.0,
           "pitch_deg": 0.0, "yaw_deg": 1.0, "orientation": 0}
    checks = [{"name": check or "mission", "ok": not failure, "detail": failure,
               "figures": {}, "bound": {}}]
    return {"trial": trial, "seed": trial, "success": all(ok) and not failure, "failure": failure,
            "wall_time_s": 1.0, "checks": checks,
            "phases": [{"name": n, "ok": o, "end_error": err if o else None}
                       for n, o in zip(names, ok)]}


def test_the_aggregate_counts_what_the_trials_say() -> None:
    runs = [_summary(0, [True, True], 0.5), _summary(1, [True, True], 1.5),
            _summary(2, [True, False], 2.0, "medium range did not converge"),
            _summary(3, [False], 40.0, "the IR never saw the other face"),
            _summary(4, [True, True], 4.0, "medium range ended outside the bound",
                     "medium_range")]
    agg = aggregate(runs, ["long_range", "medium_range"], "G3")
    assert agg["overall"]["successes"] == 2 and agg["overall"]["trials"] == 5
    long, medium = agg["phases"]["long_range"], agg["phases"]["medium_range"]
    assert (long["successes"], long["trials"]) == (4, 5)
    assert (medium["successes"], medium["trials"]) == (3, 4)
    assert medium["end_error"]["lateral_mm"]["median"] == 1.5
    assert medium["within_bound"]["successes"] == 2, "4.0 mm is past medium range's 3 mm"
    assert agg["failures"]["by_phase"] == {"medium_range": 1, "long_range": 1, "bounds": 1}
    assert sum(agg["failures"]["by_reason"].values()) == 3
    assert [failed_phase(r) for r in runs] == ["", "", "medium_range", "long_range", "bounds"]
    assert agg["failures"]["by_check"] == {"mission": 2, "medium_range": 1}
    assert [failed_check(r) for r in runs] == ["", "", "mission", "mission", "medium_range"]


@pytest.fixture(scope="module")
def quick_eval(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("eval") / "local"
    done = run_polybot("eval", str(QUICK), "--trials", "3", "--jobs", "2", "--out", str(out),
                       "--stream", "tuning", timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "trial    3/3" in done.stderr and "95 % CI" in done.stderr
    assert "overall:" in done.stdout
    return out


def test_eval_json_agrees_with_the_trial_summaries(quick_eval: Path) -> None:
    result = json.loads((quick_eval / "eval.json").read_text())
    trials = [json.loads((quick_eval / "trials" / f"trial-{i:04d}" / "summary.json").read_text())
              for i in range(3)]
    assert result["trials"] == 3
    assert result["overall"]["successes"] == sum(t["success"] for t in trials)
    assert [p["seed"] for p in result["per_trial"]] == [t["seed"] for t in trials]
    again = aggregate(trials, ["long_range", "medium_range"], "G3")
    assert again["phases"] == result["phases"] and again["failures"] == result["failures"]
    for name in ("end_error.png", "failures.png"):
        assert (quick_eval / name).stat().st_size > 10_000


def test_the_same_trial_gives_the_same_result_again_and_over_zenoh(quick_eval: Path,
                                                                  tmp_path: Path) -> None:
    def phases(folder: Path) -> list:
        s = json.loads((folder / "trials" / "trial-0000" / "summary.json").read_text())
        return [(p["name"], p["ok"], p["start_s"], p["end_s"], p["end_error"])
                for p in s["phases"]]

    for transport in ("local", "zenoh"):
        out = tmp_path / transport
        done = run_polybot("eval", str(QUICK), "--trials", "1", "--transport", transport,
                           "--out", str(out), "--stream", "tuning", timeout=300)
        assert done.returncode == 0, done.stdout + done.stderr
        assert phases(out) == phases(quick_eval), transport


def test_a_trial_that_cannot_run_is_a_failed_trial_not_a_lost_eval(tmp_path: Path) -> None:
    from deploy.evaluation import TrialJob, run_trial

    (tmp_path / "a-file").write_text("")
    summary = run_trial(TrialJob(str(QUICK), 0, "local", str(tmp_path / "a-file" / "t"), False,
                                 "tuning"))
    assert summary["success"] is False and summary["trial"] == 0
    assert "could not run" in summary["failure"] and summary["phases"] == []


def test_eval_refuses_no_trials_in_one_line(tmp_path: Path) -> None:
    done = run_polybot("eval", str(QUICK), "--trials", "0", "--out", str(tmp_path / "x"),
                       "--stream", "tuning")
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1
    assert "at least 1" in done.stderr and not (tmp_path / "x").exists()
