"""The recorder's cost per message, replaying a demo log through it (prints JSON).

    python bench/recorder_write.py [--run RUN_DIR] [--repeat 3]

Without ``--run`` it first runs the demo over ``local`` into a temporary
folder. Every message the recorder received (the log's channels that are
not derived) is fed, in file order and as the recorder got it (key and
bytes), to :class:`bus.recorder.McapLog` with the log's own description
(so the 3-D scene is derived too), and the CPU time of the whole replay is
divided by the message count; the best of ``--repeat`` replays is reported.
The log written by the replay must hold the same messages, in the same order
at the same log times, as the one replayed.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.replay_rate import demo_run  # noqa: E402
from bus.log.reader import LogReader  # noqa: E402
from bus.recorder import METADATA_NAME, LogDescription, McapLog  # noqa: E402


def _rows(path: Path) -> list[tuple[str, int, bytes]]:
    return [(m.topic, m.log_time, m.data) for m in LogReader(path).messages()]


def replay(run: Path, out: Path) -> tuple[float, int]:
    """CPU seconds to record every received message of ``run`` again into ``out``."""
    reader = LogReader(run)
    meta = dict(reader.metadata.get(METADATA_NAME, {}))
    received = [(m.topic.removesuffix("/malformed"), m.data) for m in reader.messages()
                if m.channel_metadata.get("derived") != "true"]
    log = McapLog(out, meta.get("robot", "robot"), LogDescription(meta))
    t0 = time.process_time()
    for key, data in received:
        log.write(key, data)
    log.close()
    return time.process_time() - t0, len(received)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", default=None, help="a demo run folder (default: run the demo)")
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="polybot-recorder-bench-") as tmp:
        run = demo_run(args.run, Path(tmp), transport="local")
        best, count = float("inf"), 0
        for i in range(args.repeat):
            cpu, count = replay(run / "log.mcap", Path(tmp) / f"replay{i}.mcap")
            best = min(best, cpu)
        same = _rows(run / "log.mcap") == _rows(Path(tmp) / "replay0.mcap")
    print(json.dumps({"bench": "recorder_write", "messages": count,
                      "cpu_s": round(best, 3), "us_per_message": round(best / count * 1e6, 1),
                      "same_messages_as_replayed": same, "python": platform.python_version()},
                     indent=1))


if __name__ == "__main__":
    main()
