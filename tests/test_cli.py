"""The command line's own behaviour: sub-commands, bad arguments."""

from __future__ import annotations

from pathlib import Path

from tests.conftest import run_polybot


def test_ir_curve_writes_png_and_csv_for_each_generation(tmp_path: Path) -> None:
    for gen in ("G2", "G3"):
        done = run_polybot("ir-curve", "--generation", gen, "--out", str(tmp_path),
                           "--samples", "5")
        assert done.returncode == 0, done.stderr
        written = [Path(line) for line in done.stdout.split()]
        assert {p.suffix for p in written} == {".png", ".csv"}
        for path in written:
            assert path.stat().st_size > 500
        csv = next(p for p in written if p.name == f"ir_{gen.lower()}_distance.csv")
        header, *rows = csv.read_text().splitlines()
        assert header.startswith("distance_mm,nominal_strongest") and len(rows) > 20


def test_bad_arguments_give_one_line_and_status_2(tmp_path: Path) -> None:
    for args in (("ir-curve", "--generation", "G9"), ("run",), ("frobnicate",),
                 ("ir-curve", "--generation", "G3", "--samples", "0", "--out", str(tmp_path))):
        done = run_polybot(*args)
        assert done.returncode == 2, args
        assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr
