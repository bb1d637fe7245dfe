"""``polybot replay --max`` against the demo's recorded message rate (prints JSON).

    python bench/replay_rate.py [--run runs/demo]

Without ``--run`` it first runs the demo over Zenoh (``make demo``'s
command) into a temporary folder. The recorded rate is the log's messages
over the demo's own wall time (the stricter of the two rates: the demo runs
faster than real time). Then ``polybot replay --max --connect`` republishes
the log to a plain Zenoh router here that counts what it receives; the
replay's rate is the logged messages the subscriber got over the time from
the first to the last (the replay's own ``sim/clock`` is counted apart, as
the log has none). Goal (issue 12): at least 10x the recorded rate.
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from bus.log.reader import LogReader  # noqa: E402
from bus.zenoh_config import ZenohSettings, build_config, free_port, loopback_endpoint  # noqa: E402

GOAL_FACTOR = 10.0
DEMO = ["run", "scenarios/g2_grow_arm.toml", "--quiet"]


def demo_run(run: str | None, tmp: Path, transport: str = "zenoh") -> Path:
    """``run`` if given, else a fresh demo run over ``transport`` in ``tmp``."""
    if run:
        return Path(run)
    out = tmp / "demo"
    subprocess.run([sys.executable, "-m", "deploy.cli", *DEMO, "--transport", transport,
                    "--out", str(out)], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", default=None, help="a demo run folder (default: run the demo)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="polybot-replay-bench-") as tmp:
        run = demo_run(args.run, Path(tmp))
        summary = json.loads((run / "summary.json").read_text())
        logged = [m for m in LogReader(run).messages()
                  if m.channel_metadata.get("derived") != "true"]
        recorded_rate = len(logged) / summary["wall_time_s"]
        endpoint = loopback_endpoint(free_port())
        times: list[float] = []
        clocks = [0]
        lock = threading.Lock()

        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                if str(sample.key_expr).endswith("/sim/clock"):
                    clocks[0] += 1
                else:
                    times.append(time.perf_counter())

        session = zenoh.open(build_config(ZenohSettings(mode="router", listen=(endpoint,))))
        try:
            sub = session.declare_subscriber("polybot/**",
                                             zenoh.handlers.Callback(on_sample, indirect=False))
            done = subprocess.run([sys.executable, "-m", "deploy.cli", "replay", str(run), "--max",
                                   "--connect", endpoint], cwd=ROOT, capture_output=True,
                                  text=True, check=True)
            time.sleep(0.5)
            sub.undeclare()
        finally:
            session.close()
    m = re.search(r"replay: (\d+) messages in ([\d.]+) s", done.stdout)
    sent, send_s = (int(m.group(1)), float(m.group(2))) if m else (0, 0.0)
    received_rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
    print(json.dumps({
        "benchmark": "replay_rate", "log_messages": len(logged),
        "demo_wall_time_s": round(summary["wall_time_s"], 2),
        "demo_sim_time_s": round(summary["sim_time_s"], 2),
        "recorded_rate_per_wall_s": round(recorded_rate),
        "recorded_rate_per_sim_s": round(len(logged) / summary["sim_time_s"]),
        "replay_sent": sent, "replay_send_s": send_s,
        "replay_sent_per_s": round(sent / send_s) if send_s else None,
        "subscriber_received": len(times), "subscriber_received_clocks": clocks[0],
        "subscriber_rate_per_s": round(received_rate),
        "factor_over_recorded": round(received_rate / recorded_rate, 1),
        "goal_factor": GOAL_FACTOR, "met": received_rate >= GOAL_FACTOR * recorded_rate,
        "python": platform.python_version(),
    }, indent=2))


if __name__ == "__main__":
    main()
