"""The emulated hardware's side of the hardware plane: a tick's wires in, its drive out."""

from __future__ import annotations

from bus.catalogue import DRIVE
from bus.proto import polybot_pb2 as pb
from modules.emulated import EmulatedSegment


class _Transport:
    def frames_sent(self) -> int:
        return 0


class _Node:
    """What EmulatedSegment needs of a node: the transport's frame count, and publish."""

    def __init__(self) -> None:
        self.transport = _Transport()
        self.sent: list[tuple[object, pb.Drive, dict[str, int]]] = []

    def publish(self, topic: object, msg: pb.Drive, **ids: int) -> None:
        self.sent.append((topic, msg, ids))


def test_the_drive_carries_each_pulse_and_request_as_entry_i_of_its_arrays() -> None:
    node = _Node()
    seg = EmulatedSegment(node, 6, 4096)      # type: ignore[arg-type]
    seg.ir.pulse(1, 2, 1_000, 2_000)
    seg.ir.pulse(0, 3, 3_000, 4_000)
    seg.ir.sample(7, 1, 0, 1_500)
    seg.ir.sample(8, 0, 1, -2)
    seg.flush()
    topic, drive, ids = node.sent[-1]
    assert topic is DRIVE and ids == {"module": 6}
    assert list(zip(drive.pulse_face, drive.pulse_emitter, drive.pulse_on_local_ns,
                    drive.pulse_off_local_ns)) == [(1, 2, 1_000, 2_000), (0, 3, 3_000, 4_000)]
    assert list(zip(drive.sample_id, drive.sample_face, drive.sample_detector,
                    drive.sample_at_local_ns)) == [(7, 1, 0, 1_500), (8, 0, 1, -2)]
    seg.flush()             # the next tick's drive starts empty
    assert not node.sent[-1][1].pulse_face and not node.sent[-1][1].sample_id


def test_the_frame_returns_each_reading_under_its_request_id() -> None:
    seg = EmulatedSegment(_Node(), 6, 4096)   # type: ignore[arg-type]
    frame = pb.SenseFrame(tick=4, period_ns=20_000_000)
    frame.header.stamp_ns = 80_000_000
    part = frame.senses.add(module=6, encoder_counts=-12, clock_offset_s=0.5, clock_rate=1.0)
    part.photo_id.extend([7, 8])
    part.photo_counts.extend([512, 3])
    seg.load(frame, part)
    assert seg.ir.levels() == [(7, 512), (8, 3)]
    assert (seg.tick, seg.joint.read_encoder(), seg.clock.now()) == (4, -12, 0.5 + 0.08)
    seg.load(frame, frame.senses.add(module=6, clock_rate=1.0))
    assert seg.ir.levels() == []
