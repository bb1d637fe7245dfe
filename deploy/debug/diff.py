"""``polybot diff RUN_A RUN_B``: where two runs' logs first differ, field by field, key by key.

Each key's messages are compared in order. Fields measured on the wall
clock are ignored (``SimStatus.wall_time_s``, ``real_time_factor``), and so
is the sim status itself, which the physics server sends on a wall-clock
period; the log's publish times and metadata are not compared either. Use
it to compare two commits, two transports or two seeds. A torn log is
compared up to the tick before its tear.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from google.protobuf.message import DecodeError

from bus.catalogue import SIM_STATUS, topic_of_key
from bus.recorder import METADATA_NAME, read_polybot_log
from deploy.debug.compare import WALL_CLOCK_FIELDS, FieldDiff, first_difference

WALL_CLOCK_KEYS = (f"/sim/{SIM_STATUS.path}",)
COMPARED_METADATA = ("scenario", "seed", "trial", "transport", "mode", "git_commit")


@dataclass(frozen=True)
class KeyDivergence:
    key: str
    index: int
    stamp_ns: int
    diff: FieldDiff

    def describe(self) -> str:
        return (f"{self.key} message {self.index} (sim {self.stamp_ns / 1e9:.3f} s): "
                f"{self.diff.path}: A {self.diff.recorded}, B {self.diff.new}")


@dataclass
class DiffResult:
    compared: int
    keys: int
    divergences: list[KeyDivergence]     # the first of each key, earliest first
    metadata: list[tuple[str, str, str]]  # (name, A, B) where they differ
    cutoff_ns: int | None                # a torn log: compared up to here

    @property
    def identical(self) -> bool:
        return not self.divergences


Messages = dict[str, list[tuple[int, bytes]]]


def _read(path: str | Path) -> tuple[Messages, dict[str, str], bool, int]:
    reader = read_polybot_log(path)
    meta = reader.metadata.get(METADATA_NAME, {})
    offset = int(meta.get("log_time_offset_ns", "0") or 0)
    by_key: Messages = defaultdict(list)
    last = 0
    for m in reader.messages(lambda t: not t.endswith(WALL_CLOCK_KEYS)):
        by_key[m.topic].append((m.log_time - offset, m.data))
        last = max(last, m.log_time - offset)
    return by_key, meta, reader.torn or not reader.complete, last


def diff_runs(a: str | Path, b: str | Path) -> DiffResult:
    """Compare two runs' logs (run folders or log.mcap files)."""
    msgs_a, meta_a, torn_a, end_a = _read(a)
    msgs_b, meta_b, torn_b, end_b = _read(b)
    cutoff = None
    if torn_a or torn_b:
        period = int(meta_a.get("control_period_ns", "20000000") or 20000000)
        cutoff = min(end for end, torn in ((end_a, torn_a), (end_b, torn_b)) if torn) - period
    divergences: list[KeyDivergence] = []
    compared = 0
    for key in sorted(set(msgs_a) | set(msgs_b)):
        la = [m for m in msgs_a.get(key, []) if cutoff is None or m[0] <= cutoff]
        lb = [m for m in msgs_b.get(key, []) if cutoff is None or m[0] <= cutoff]
        found = None
        for i, ((sa, da), (sb, db)) in enumerate(zip(la, lb)):
            compared += 1
            if da == db:
                continue
            d = _field_diff(key, da, db)
            if d is not None:
                found = KeyDivergence(key, i, min(sa, sb), d)
                break
        if found is None and len(la) != len(lb):
            i = min(len(la), len(lb))
            stamp = la[i][0] if len(la) > i else lb[i][0]
            found = KeyDivergence(key, i, stamp, FieldDiff("(messages)", str(len(la)),
                                                           str(len(lb))))
        if found is not None:
            divergences.append(found)
    divergences.sort(key=lambda d: (d.stamp_ns, d.key))
    metadata = [(k, meta_a.get(k, ""), meta_b.get(k, "")) for k in COMPARED_METADATA
                if meta_a.get(k, "") != meta_b.get(k, "")]
    return DiffResult(compared, len(set(msgs_a) | set(msgs_b)), divergences, metadata, cutoff)


def _field_diff(key: str, a: bytes, b: bytes) -> FieldDiff | None:
    topic = topic_of_key(key)
    if topic is None:
        return FieldDiff("(bytes)", a.hex()[:64], b.hex()[:64])
    try:
        ma, mb = topic.message.FromString(a), topic.message.FromString(b)
    except DecodeError:
        return FieldDiff("(bytes)", a.hex()[:64], b.hex()[:64])
    return first_difference(ma, mb, WALL_CLOCK_FIELDS)


# -------------------------------------------------------------------- command
def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("diff", help="the first divergence between two runs' logs, field by "
                       "field and key by key (wall-clock fields ignored); exit 0 same, 1 differ")
    p.add_argument("run_a", type=Path, help="a run folder or log.mcap")
    p.add_argument("run_b", type=Path, help="another")
    p.add_argument("--all", action="store_true", help="list every diverging key, not ten")


def run(args: argparse.Namespace) -> int:
    result = diff_runs(args.run_a, args.run_b)
    for name, va, vb in result.metadata:
        print(f"metadata {name}: A {va or '-'}, B {vb or '-'}")
    scope = (f" up to sim {result.cutoff_ns / 1e9:.3f} s (a torn log)"
             if result.cutoff_ns is not None else "")
    if result.identical:
        print(f"identical: {result.compared} messages on {result.keys} keys{scope} "
              "(sim status and wall-clock fields ignored)")
        return 0
    first = result.divergences[0]
    print(f"first divergence: {first.describe()}")
    shown = result.divergences if args.all else result.divergences[:10]
    print(f"{len(result.divergences)} of {result.keys} keys diverge{scope}; the first of each:")
    for d in shown:
        print(f"  {d.describe()}")
    if len(shown) < len(result.divergences):
        print(f"  ... {len(result.divergences) - len(shown)} more (--all lists them)")
    return 1
