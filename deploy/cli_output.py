"""What the ``polybot`` commands print and where they write: the run folder, a run's result."""

from __future__ import annotations

from pathlib import Path

from bus.errors import PolybotError


def out_dir(path: Path, flag: str = "--out") -> Path:
    """Make ``path`` a folder polybot can write into, or raise the one-line error."""
    if path.exists() and not path.is_dir():
        raise PolybotError(f"{flag} {path}: is a file, not a folder; pass a folder to write into")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".polybot-write-test"
        probe.touch()
        probe.unlink()
    except OSError as err:
        raise PolybotError(f"{flag} {path}: cannot write there ({err.strerror or err}); "
                           "pass a folder you can write, e.g. --out runs/mine") from None
    return path


def num(value: float, digits: int = 1) -> str:
    """A figure for a table: no "-0.0"."""
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def print_result(s: dict) -> None:
    print(f"{'module':>6}  {'commanded':>9}  {'reached':>8}  {'error':>6}")
    for j in s["joints"]:
        print(f"{j['module_id']:>6}  {num(j['commanded_deg'], 2):>8}°  "
              f"{num(j['final_deg'], 2):>7}°  {num(j['error_deg'], 2):>5}°")
    if s.get("phases"):
        print(f"{'phase':<13} {'method':<19} {'start':>7} {'end':>7}  end error (ground truth)")
        for ph in s["phases"]:
            e = ph.get("end_error") or {}
            err = (f"lateral {num(e['lateral_mm'])} mm, gap {num(e['gap_mm'])} mm, roll "
                   f"{num(e['roll_deg'])}°, pitch {num(e['pitch_deg'])}°, "
                   f"yaw {num(e['yaw_deg'])}°" if e else "-")
            if ph.get("released_mm") is not None:
                err = f"released plate {num(ph['released_mm'])} mm from where it was held"
            elif e and ph["name"] in ("short_range", "latch"):
                err += f"; pins {ph['pins']}" + (", latched" if ph["held"] else "")
            end = f"{ph['end_s']:.2f}" if ph.get("end_s") is not None else "-"
            failed = f"  FAILED: {ph['failure']}" if ph.get("failure") else ""
            print(f"{ph['name']:<13} {ph['method']:<19} {ph['start_s']:>7.2f} {end:>7}  {err}"
                  + failed)
    if s.get("checks"):
        print("checks (ground truth; bounds in physics/bounds.py):")
        for c in s["checks"]:
            print(f"  {'ok  ' if c['ok'] else 'FAIL'} {c['name']:<13} {c['detail']}")
    if s.get("can"):
        c = s["can"]
        print(f"CAN {c['interface']} at {c['bitrate']} bit/s: {c['frames']} frames, "
              f"{c['frames_per_s']:.0f} frames/s, bus load {100 * c['load']['mean']:.1f} % mean, "
              f"{100 * c['load']['peak_100ms']:.1f} % peak (100 ms); {c['error_frames']} error "
              f"frames" + (f", bus-off: {', '.join(c['bus_off'])}" if c["bus_off"] else ""))
    verdict = "SUCCESS" if s["success"] else f"FAILED: {s['failure']}"
    print(f"{verdict} | sim {s['sim_time_s']:.2f} s in {s['wall_time_s']:.2f} s wall "
          f"({s['real_time_factor']:.1f}x real time), mission {s['mission']['state']}")
