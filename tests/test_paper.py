"""`polybot paper --quick`: every row of the paper table, and the README spliced; every
quote of the paper verbatim, in the section it names."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest

from deploy.paper import BEGIN, END, SHIPPED, growth_law, latch_near_edge, long_range_error
from deploy.paper_quotes import QUOTES
from tests.conftest import ROOT, run_polybot

PAPER = Path(os.environ.get("POLYBOT_PAPER",
                            ROOT.parent / "shared" / "paper" / "polybot-docking-paper.txt"))
ROMAN = re.compile(r"^(I|II|III|IV|V|VI)\. [A-Z]", re.M)
LETTER = re.compile(r"^([A-H])\. [A-Z]", re.M)


def _flat(text: str) -> str:
    return re.sub(r"\s+", " ", text)


def section_at(text: str, pos: int) -> str:
    """The paper's section at a character position: "IV-A", or "III" before its first letter."""
    roman = [m for m in ROMAN.finditer(text) if m.start() <= pos][-1]
    letters = [m for m in LETTER.finditer(text) if roman.start() < m.start() <= pos]
    return roman.group(1) + (f"-{letters[-1].group(1)}" if letters else "")


@pytest.mark.skipif(not PAPER.is_file(), reason=f"the paper's text is not at {PAPER} "
                    "(set POLYBOT_PAPER to its path)")
@pytest.mark.parametrize("key", sorted(QUOTES))
def test_every_quote_is_verbatim_and_in_its_section(key: str) -> None:
    text = PAPER.read_text()
    quote = QUOTES[key]
    # Line breaks in the text file are not the paper's: compare with white space folded.
    flat, positions = [], []
    for i, ch in enumerate(text):
        if ch.isspace():
            if flat and flat[-1] == " ":
                continue
            ch = " "
        flat.append(ch)
        positions.append(i)
    found = "".join(flat).find(_flat(quote.text))
    assert found >= 0, f"{key}: not in the paper word for word: {quote.text!r}"
    assert section_at(text, positions[found]) == quote.section, key


def test_the_growth_law_fit_recovers_a_power() -> None:
    rows = [{"modules": n, "median_mm": 0.2 * n ** 1.5} for n in (4, 8, 16, 32)]
    fit = growth_law(rows)
    assert fit["exponent"] == 1.5 and fit["a_mm"] == 0.2


@pytest.mark.slow
def test_long_range_error_grows_with_the_chain_and_wiggles_help() -> None:
    short, long = long_range_error(4, True, 4), long_range_error(24, True, 4)
    assert short["ik_converged"] == long["ik_converged"] == 4
    assert long["median_mm"] > 2 * short["median_mm"] > 0
    edge = latch_near_edge(300)
    assert edge["wiggle_pressing"] > edge["single"] + 0.3
    assert edge["wiggle_after_close"] > edge["single"] + 0.3


@pytest.mark.slow
def test_the_quick_paper_run_writes_every_row(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\nbefore\n{BEGIN}\nold table\n{END}\nafter\n")
    out = tmp_path / "paper"
    done = run_polybot("paper", "--quick", "--out", str(out), "--readme", str(readme),
                       "--stream", "tuning", timeout=400)
    assert done.returncode == 0, done.stdout + done.stderr
    table = (out / "paper.md").read_text()
    for words in ("planar G2", "3-D G3", "G2 medium range", "G3 computed offset by gap",
                  "G3 centering", "pins pressed", "--stream tuning",
                  *(f"`{name}`" for name in SHIPPED)):
        assert words in table, words
    assert table.count("\n") == 2 + 6 + len(SHIPPED)
    text = readme.read_text()
    assert "old table" not in text and table in text
    assert text.startswith("# x\n\nbefore\n") and text.endswith(f"{END}\nafter\n")
    result = json.loads((out / "paper.json").read_text())
    assert set(result["scenarios"]) == set(SHIPPED)
