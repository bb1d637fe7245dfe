"""``polybot rerun RUN_DIR --module N [--until T]``: one module re-executed against its recording.

After openpilot's process replay: a process kind declares its inputs and
its outputs (:class:`ProcessConfig`). Module N's firmware, and its
coordinator role when it held one, run in this process over a
:class:`~deploy.debug.feed.RecordedTransport` that feeds only its recorded
inputs (the ``SenseFrame`` of each tick, the robot-bus messages others sent, the sim
status) in the log's order; lockstep makes that exact, since each tick takes
only the bus messages stamped before it. Every output (its ``Drive``, the
robot-bus messages it sent, its debug channel) is compared field by field
with the recording, key by key in order. The answer is "identical" or the
first divergence: tick, sim time, key, field, recorded and new values.
Nothing is written anywhere.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from google.protobuf.message import DecodeError, Message

from bus.catalogue import (CAN_FRAME, DRIVE, LIVELINESS_SEEN, SENSES, SIM_STATUS, Plane,
                           Topic, liveliness_key, module_of_key, topic_of_key)
from bus.errors import LogError
from bus.log.reader import LogReader
from bus.node import Node
from bus.recorder import METADATA_NAME, read_polybot_log
from deploy.debug.compare import FieldDiff, first_difference
from deploy.debug.feed import RecordedTransport
from deploy.log_meta import flash_name
from bus.flash import ModuleConfig

Selector = Callable[[Topic, int | None, int, int], bool]
"""(topic, the module in the key or None, the header's src, the process's module) -> selected."""


@dataclass(frozen=True)
class ProcessConfig:
    """One kind of process: what it is fed from a log and what it is judged by."""

    name: str
    inputs: Selector
    outputs: Selector
    trigger: Topic          # the input that advances it one tick
    ignore: frozenset[str] = frozenset()   # fields left out of the comparison


MODULE = ProcessConfig(
    name="module",
    # Its wires, what the others sent on the robot bus (whatever carried it), the sim status.
    inputs=lambda t, key_module, src, n: ((t.plane is Plane.BUS and src != n)
                                          or t is SENSES or t is SIM_STATUS),
    # Its motor drive, what it sent on the robot bus and the debug plane (its debug channel
    # and the liveliness changes it saw: fed back, as tokens, at the tick it saw them).
    outputs=lambda t, key_module, src, n: (((t.plane in (Plane.BUS, Plane.DEBUG))
                                            and src == n) or (t is DRIVE and key_module == n)),
    trigger=SENSES,
)


@dataclass(frozen=True)
class Divergence:
    tick: int
    stamp_ns: int
    key: str
    diff: FieldDiff

    def describe(self) -> str:
        return (f"diverged at tick {self.tick} (sim {self.stamp_ns / 1e9:.3f} s) on {self.key}: "
                f"{self.diff.path}: recorded {self.diff.recorded}, new {self.diff.new}")


@dataclass
class RerunResult:
    module: int
    ticks: int = 0
    compared: int = 0
    end_ns: int = 0
    torn: bool = False
    divergence: Divergence | None = None
    wall_s: float = 0.0

    @property
    def identical(self) -> bool:
        return self.divergence is None


@dataclass
class _Outputs:
    """One output key: the recorded and the new messages, (stamp, bytes), compared in order."""

    recorded: list[tuple[int, bytes]] = field(default_factory=list)
    new: list[tuple[int, bytes]] = field(default_factory=list)
    compared: int = 0


def module_config(reader: LogReader, module: int) -> ModuleConfig:
    """Module ``module``'s flash image: attached to the log, else in the run folder."""
    name = flash_name(module)
    attachment = reader.attachments.get(name)
    try:
        if attachment is not None:
            return ModuleConfig.from_json(attachment.data.decode())
        path = reader.path.parent / name
        if path.is_file():
            return ModuleConfig.read(path)
    except (ValueError, KeyError, TypeError) as err:
        raise LogError(f"{reader.path}: the flash image of module {module} is unreadable "
                       f"({err}); the log is damaged") from None
    known = sorted(int(a.rsplit("-", 1)[1].split(".")[0]) for a in reader.attachments
                   if a.startswith("flash/module-"))
    if not known:
        raise LogError(f"{reader.path}: no flash images (neither attached nor in flash/); "
                       "rerun needs a log written by this polybot's `polybot run`")
    raise LogError(f"--module {module}: the run had no such module; pass one of "
                   f"{', '.join(map(str, known))}")


def rerun(path: str | Path, module: int, until_s: float | None = None,
          process: ProcessConfig = MODULE) -> RerunResult:
    """Re-execute ``module`` against the log at ``path`` (a run folder or its log.mcap)."""
    from modules.runtime import ModuleRuntime

    wall0 = time.perf_counter()
    reader = read_polybot_log(path)
    meta = reader.metadata.get(METADATA_NAME, {})
    if meta.get("mode", "lockstep") != "lockstep":
        raise LogError(f"{reader.path}: a {meta['mode']} run; only lockstep runs replay exactly, "
                       "rerun a run made with --mode lockstep")
    config = module_config(reader, module)
    robot = config.firmware.robot
    framed, fd = _on_can(reader, meta)
    transport = RecordedTransport((liveliness_key(robot, "module", m)
                                   for m in config.firmware.robot_module_ids), framed, fd)
    node = Node(transport, robot, module, inline=True, name=f"rerun {module}")
    runtime = ModuleRuntime(node, config)
    result = RerunResult(module)
    outputs: dict[str, _Outputs] = defaultdict(_Outputs)
    ticks: dict[int, int] = {}           # sense stamp -> tick
    senses: list[int] = []
    until_ns = None if until_s is None else int(round(until_s * 1e9))
    offset = int(meta.get("log_time_offset_ns", "0") or 0)
    first: list[Divergence] = []

    def collect_new() -> None:
        for key, payload in transport.sent:
            outputs[key].new.append((node.stamp_ns, payload))
        transport.sent.clear()

    def compare(key: str, out: _Outputs) -> None:
        while out.compared < min(len(out.recorded), len(out.new)):
            (rec_stamp, rec), (new_stamp, new) = out.recorded[out.compared], out.new[out.compared]
            stamp = min(rec_stamp, new_stamp)       # where the new behaviour departs
            out.compared += 1
            result.compared += 1
            if rec == new:
                continue
            topic = topic_of_key(key)
            assert topic is not None
            ignore = process.ignore
            if framed and topic.can is not None:     # as it travelled: through the frame codec
                new, ignore = as_on_can(topic, new), ignore | {"stamp_ns"}
            diff = _field_diff(topic, rec, new, ignore)
            if diff is not None and (not first or stamp < first[0].stamp_ns):
                first[:] = [Divergence(ticks.get(stamp, stamp // _period(meta)), stamp, key, diff)]

    # A tick's wires wait until the log moves past its time: the module's own
    # record of the liveliness changes it applied at that tick comes after it.
    pending: tuple[str, bytes, int] | None = None
    changes: list[tuple[int, bool]] = []
    last_stamp = 0

    def step(key: str, data: bytes) -> None:
        transport.feed(key, data)
        collect_new()
        for k in [k for k, out in outputs.items() if out.new]:
            compare(k, outputs[k])

    def tick(sense: tuple[str, bytes, int]) -> None:
        key, data, stamp = sense
        frame = SENSES.message.FromString(data)
        if all(part.module != module for part in frame.senses):
            return      # not a tick of this module's: the physics server no longer had it live
        for peer, alive in changes:
            transport.token_event(liveliness_key(robot, "module", peer), alive)
        changes.clear()
        ticks[stamp] = frame.tick
        senses.append(stamp)
        result.ticks += 1
        step(key, data)

    for m in reader.messages(lambda topic: _wanted(topic, module)):
        stamp = m.log_time - offset
        if pending is not None and stamp > pending[2]:
            tick(pending)
            pending = None
        if until_ns is not None and stamp > until_ns:
            break
        if first and stamp > first[0].stamp_ns:
            break                        # every recorded output up to the divergence is in
        topic = topic_of_key(m.topic)
        if topic is None:
            continue
        try:
            msg = topic.message.FromString(m.data)
        except DecodeError:
            continue                     # malformed in the recording: nobody acted on it
        last_stamp = max(last_stamp, stamp)
        key_module = module_of_key(m.topic)
        if process.outputs(topic, key_module, msg.header.src, module):
            if topic is LIVELINESS_SEEN:
                changes.append((msg.module_id, msg.alive))
            out = outputs[m.topic]
            out.recorded.append((stamp, m.data))
            compare(m.topic, out)
            if framed and topic.can is not None:
                step(m.topic, m.data)            # it heard its own frames back off the bus
        elif process.inputs(topic, key_module, msg.header.src, module):
            if topic is process.trigger:
                pending = (m.topic, m.data, stamp)
            else:
                step(m.topic, m.data)
    if pending is not None and (until_ns is None or pending[2] <= until_ns) and not first:
        tick(pending)
    del runtime
    node.close()
    result.torn = reader.torn or not reader.complete
    # A torn log, or a module that died before the run ended, may have lost its last
    # tick's outputs: judge the counts up to the tick before it.
    died = bool(senses) and last_stamp > senses[-1] + _period(meta)
    # On CAN a tick's frames reach their receivers (the recorder too) a tick later, or
    # later still on a busy bus: the run's last ticks' frames never did.
    back = 3 if framed else 2 if result.torn or died else 1
    cutoff = senses[-back] if len(senses) >= back else 0
    if until_ns is not None:
        cutoff = min(cutoff, until_ns)
    if first:
        cutoff = min(cutoff, first[0].stamp_ns)
    result.end_ns = cutoff
    for key, out in sorted(outputs.items()):
        compare(key, out)
        # On CAN the bus stamps a frame within its tick (after the tick's start): count whole
        # ticks before the cutoff.
        rec = [s for s, _ in out.recorded if s < cutoff or (not framed and s == cutoff)]
        new = [s for s, _ in out.new if s < cutoff or (not framed and s == cutoff)]
        if len(rec) != len(new):
            i = min(len(rec), len(new))
            stamp = rec[i] if len(rec) > i else new[i]
            what = (FieldDiff("(message)", "sent", "not sent") if len(rec) > len(new)
                    else FieldDiff("(message)", "not sent", "sent"))
            if not first or stamp < first[0].stamp_ns:
                first[:] = [Divergence(ticks.get(stamp, stamp // _period(meta)), stamp, key, what)]
    result.divergence = first[0] if first else None
    result.wall_s = time.perf_counter() - wall0
    return result


def _on_can(reader: LogReader, meta: dict[str, str]) -> tuple[bool, bool]:
    """Whether the robot bus was CAN, and CAN FD (from the first recorded frame)."""
    if meta.get("robot_bus", "") not in ("can", ""):
        return False, False
    for m in reader.messages(f"/{CAN_FRAME.plane.value}/{CAN_FRAME.path}$"):
        return True, CAN_FRAME.message.FromString(m.data).fd
    return False, False


def as_on_can(topic: Topic, payload: bytes) -> bytes:
    """A robot-bus message as its receivers get it off CAN: its fields at the layout's
    resolution (the stamp is the bus's to give)."""
    from bus.can.codec import FrameDecoder, FrameEncoder

    decoder, decoded = FrameDecoder(), None
    for frame in FrameEncoder().encode(topic, topic.message.FromString(payload)):
        decoded = decoder.feed(frame.arbitration_id, frame.data) or decoded
    if decoded is None:
        return payload
    decoded.message.header.schema = topic.message.FromString(payload).header.schema
    return decoded.message.SerializeToString()


def _period(meta: dict[str, str]) -> int:
    return int(meta.get("control_period_ns", "20000000") or 20000000)


def _wanted(topic: str, module: int) -> bool:
    """Cheap channel filter before decoding: the robot bus, this module's wires, sim, debug."""
    parts = topic.split("/")
    if len(parts) < 4:
        return False
    plane = parts[2]
    if plane == "hw":
        return parts[3] in (str(module), SENSES.path)
    return plane in ("bus", "debug") or topic.endswith("/sim/status")


def _field_diff(topic: Topic, recorded: bytes, new: bytes, ignore: frozenset[str]
                ) -> FieldDiff | None:
    try:
        a: Message = topic.message.FromString(recorded)
        b: Message = topic.message.FromString(new)
    except DecodeError:
        return FieldDiff("(bytes)", recorded.hex(), new.hex())
    return first_difference(a, b, ignore)


# -------------------------------------------------------------------- command
def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rerun", help="re-execute one module (and its coordinator role) against "
                       "a recording; 'identical' or the first divergence (exit 0 / 1)")
    p.add_argument("run_dir", type=Path, help="a run folder (or its log.mcap)")
    p.add_argument("--module", type=int, required=True, help="the module id to re-execute")
    p.add_argument("--until", type=float, default=None, metavar="T",
                   help="stop at sim time T seconds")


def run(args: argparse.Namespace) -> int:
    if args.until is not None and args.until < 0:
        raise LogError(f"--until {args.until}: a sim time in seconds, >= 0")
    result = rerun(args.run_dir, args.module, args.until)
    span = f"{result.ticks} ticks to sim {result.end_ns / 1e9:.3f} s"
    torn = " (a torn log: up to its last whole tick)" if result.torn else ""
    if result.identical:
        print(f"identical: module {args.module}, {span}, {result.compared} outputs compared{torn}"
              f" in {result.wall_s:.2f} s")
        return 0
    assert result.divergence is not None
    print(f"module {args.module} {result.divergence.describe()}{torn}")
    return 1
