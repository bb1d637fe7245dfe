"""The IR driver's plan: split windows plan exactly what one window over them plans."""
# (Planned by windows the calls come in time order, at once slot by slot; so compared as sets.)

from __future__ import annotations

from hypothesis import given, settings, strategies as st

from bus.catalogue import SLOT_ASSIGN, SLOT_SYNC
from bus.port import RobotBusPort
from bus.proto import polybot_pb2 as pb
from modules.hardware import IrHardware
from modules.ir import IrDriver
from tests.test_fuzz import with_header

MODULE = 3


class _Port(RobotBusPort):
    def __init__(self) -> None:
        pass

    def refuse(self, *args: object) -> None:
        raise AssertionError(f"refused: {args}")

    def send(self, *args: object, **ids: object) -> None:
        pass


class _Hw(IrHardware):
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def pulse(self, face: int, emitter: int, on_local_ns: int, off_local_ns: int) -> None:
        self.calls.append(("pulse", face, emitter, on_local_ns, off_local_ns))

    def sample(self, request_id: int, face: int, detector: int, at_local_ns: int) -> None:
        self.calls.append(("sample", face, detector, at_local_ns))

    def levels(self) -> list[tuple[int, int]]:
        return []


def _driver(n_slots: int, slot_us: int, phase_us: int, owners: list[tuple[int, int]]) -> IrDriver:
    ir = IrDriver(MODULE, "G3", _Port())
    ir.epoch, ir.leader = 1, 1
    for slot, (module, face) in enumerate(owners[:n_slots]):
        ir.handle(SLOT_ASSIGN, with_header(pb.SlotAssign(
            epoch=1, target_module=module, face=face, slot=slot, n_slots=n_slots,
            slot_us=slot_us), src=1), rx_local_ns=0)
    ir.handle(SLOT_SYNC, with_header(pb.SlotSync(epoch=1, phase_us=phase_us), src=1),
              rx_local_ns=10**9)
    return ir


@settings(max_examples=60, deadline=None)
@given(n_slots=st.integers(1, 4), slot_us=st.integers(50, 5000), phase_us=st.integers(0, 5000),
       owners=st.lists(st.tuples(st.sampled_from([MODULE, 4, 5]), st.integers(0, 1)),
                       min_size=4, max_size=4, unique=True),
       start=st.integers(0, 10**8), cuts=st.lists(st.integers(1, 5 * 10**6), min_size=2, max_size=6))
def test_planning_window_by_window_is_planning_them_at_once(n_slots, slot_us, phase_us, owners,
                                                            start, cuts) -> None:
    """Every pulse and sample, each once, however the ticks cut the time up (none lost or
    doubled at a window's edge), and each inside the window that planned it."""
    whole, split = _driver(n_slots, slot_us, phase_us, owners), _driver(n_slots, slot_us,
                                                                        phase_us, owners)
    edges = [start]
    for c in cuts:
        edges.append(edges[-1] + c)
    hw_whole, hw_split = _Hw(), _Hw()
    whole.plan(edges[0], edges[-1], hw_whole)
    for a, b in zip(edges, edges[1:]):
        before = len(hw_split.calls)
        split.plan(a, b, hw_split)
        assert all(a <= call[3] < b for call in hw_split.calls[before:])
    assert sorted(hw_split.calls) == sorted(hw_whole.calls)
    assert len(set(hw_whole.calls)) == len(hw_whole.calls)
