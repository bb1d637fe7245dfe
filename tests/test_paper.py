"""`polybot paper --quick`: every row of the paper table, and the README spliced."""

from __future__ import annotations

import json
from pathlib import Path

from deploy.paper import BEGIN, END, SHIPPED, growth_law, latch_near_edge, long_range_error
from tests.conftest import run_polybot


def test_the_growth_law_fit_recovers_a_power() -> None:
    rows = [{"modules": n, "median_mm": 0.2 * n ** 1.5} for n in (4, 8, 16, 32)]
    fit = growth_law(rows)
    assert fit["exponent"] == 1.5 and fit["a_mm"] == 0.2


def test_long_range_error_grows_with_the_chain_and_wiggles_help() -> None:
    short, long = long_range_error(4, True, 4), long_range_error(24, True, 4)
    assert short["ik_converged"] == long["ik_converged"] == 4
    assert long["median_mm"] > 2 * short["median_mm"] > 0
    edge = latch_near_edge(300)
    assert edge["wiggled"] > edge["single_press"]


def test_the_quick_paper_run_writes_every_row(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\nbefore\n{BEGIN}\nold table\n{END}\nafter\n")
    out = tmp_path / "paper"
    done = run_polybot("paper", "--quick", "--out", str(out), "--readme", str(readme),
                       timeout=400)
    assert done.returncode == 0, done.stdout + done.stderr
    table = (out / "paper.md").read_text()
    for words in ("planar G2", "3-D G3", "G2 medium range", "G3 computed offset by gap",
                  "G3 centering", "pins pressed", *(f"`{name}`" for name in SHIPPED)):
        assert words in table, words
    assert table.count("\n") == 2 + 6 + len(SHIPPED)
    text = readme.read_text()
    assert "old table" not in text and table in text
    assert text.startswith("# x\n\nbefore\n") and text.endswith(f"{END}\nafter\n")
    result = json.loads((out / "paper.json").read_text())
    assert set(result["scenarios"]) == set(SHIPPED)
