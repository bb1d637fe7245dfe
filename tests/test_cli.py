"""The command line's own behaviour: sub-commands, bad arguments."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import SCENARIOS, run_polybot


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


def _out_args(command: str, out: str, grow_scenario: str, run_dir: str) -> tuple[str, ...]:
    return {"run": ("run", grow_scenario, "--transport", "local", "--out", out),
            "eval": ("eval", grow_scenario, "--trials", "1", "--stream", "tuning", "--out", out),
            "ir-curve": ("ir-curve", "--generation", "G3", "--out", out),
            "render": ("render", run_dir, "--out", out),
            "paper": ("paper", "--quick", "--stream", "tuning", "--out", out),
            "certs": ("certs", "--hosts", f"{run_dir}/hosts.toml", "--scenario", grow_scenario,
                      "--out", out),
            "module": ("module", "--scenario", grow_scenario, "--id", "1", "--connect",
                       "tcp/127.0.0.1:9", "--out", out),
            "record": ("record", "--scenario", grow_scenario, "--connect", "tcp/127.0.0.1:9",
                       "--out", out)}[command]


@pytest.mark.parametrize("command", ["run", "eval", "ir-curve", "render", "paper", "certs",
                                     "module", "record"])
@pytest.mark.parametrize("kind", ["a file", "unmakeable"])
def test_an_out_folder_that_cannot_be_written_gives_one_line_and_status_2(
        tmp_path: Path, command: str, kind: str) -> None:
    a_file = tmp_path / "a-file"
    a_file.write_text("keep me\n")
    out = str(a_file) if kind == "a file" else "/proc/polybot-cannot-make-this"
    run_dir = tmp_path / "run"            # render checks --out after reading the run
    run_dir.mkdir()
    (run_dir / "summary.json").write_text("{}")
    (run_dir / "hosts.toml").write_text('[hosts.base]\n[place]\nsupervisor = "base"\n')
    done = run_polybot(*_out_args(command, out, str(SCENARIOS / "g2_grow_arm.toml"), str(run_dir)))
    assert done.returncode == 2, (command, done.stdout, done.stderr)
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr
    assert "--out" in done.stderr
    assert a_file.read_text() == "keep me\n", "nothing is written over the file"


def test_the_readmes_usage_lists_every_subcommand_and_flag() -> None:
    """The front door stays true: each flag of each subcommand is in the README's Usage."""
    import argparse

    from deploy.cli import _parser
    from tests.conftest import ROOT

    text = (ROOT / "README.md").read_text()
    usage = text[text.index("## Usage"):text.index("\n## ", text.index("## Usage") + 1)]
    block = usage[usage.index("```sh"):usage.index("```", usage.index("```sh") + 5)]
    lines: dict[str, str] = {}            # subcommand -> its usage line(s)
    for line in block.splitlines():
        words = line.split()
        if len(words) > 1 and words[0].endswith("polybot"):
            lines[words[1]] = lines.get(words[1], "") + " " + line
    parser = _parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, command in sub.choices.items():
        if name not in lines:
            missing.append(f"polybot {name}")
            continue
        for action in command._actions:
            for flag in action.option_strings:
                if flag.startswith("--") and flag != "--help" and flag not in lines[name]:
                    missing.append(f"polybot {name} {flag}")
    assert not missing, f"README ## Usage lacks: {missing}"
