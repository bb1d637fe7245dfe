"""Messaging cost per message: a typed publication received by a robot's nodes.

    python bench/receive_path.py [--messages 4000] [--repeats 5]

Two figures, CPU seconds per message (``time.process_time``, the best of
``--repeats``), so that a loaded machine disturbs them less than wall time:

* ``local``: one hub, a sender and eight typed receivers (seven modules and
  the supervisor) plus a raw subscriber that decodes as the recorder does;
  a mix of a tick's messages (drive, joint state, IR sample set, truth).
  This is the receive path: decode, checks, key parsing, the own-key guard.
* ``zenoh_guarded_put``: a sender that guards its own keys (as every module
  and the physics server do) publishing through a router in this process to
  one subscriber; the cost of its put with whatever comes back to it.

Only the public API of ``bus/`` is used, so the same script, copied into
an older checkout's ``bench/``, measures that one too.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bus.backends.local import LocalTransport  # noqa: E402
from bus.catalogue import DRIVE, IR_SAMPLES, JOINT_STATE, TRUTH, topic_of_key  # noqa: E402
from bus.decoding import decode  # noqa: E402
from bus.node import Node  # noqa: E402
from bus.proto import polybot_pb2 as pb  # noqa: E402

ROBOT = "bench"
MODULES = 7


def _mix() -> list[tuple[object, object, dict[str, int]]]:
    """One tick's kinds of message, as (topic, message, key ids)."""
    drive = pb.Drive(tick=1, setpoint_rad=0.3, torque_limit_nm=1.5,
                     pulse_face=[1] * 4, pulse_emitter=list(range(4)),
                     pulse_on_local_ns=[1] * 4, pulse_off_local_ns=[2] * 4,
                     sample_id=list(range(8)), sample_face=[1] * 8,
                     sample_detector=[i % 2 for i in range(8)], sample_at_local_ns=[3] * 8)
    truth = pb.Truth()
    for m in range(1, MODULES + 1):
        for face in (0, 1):
            truth.plates.add(module_id=m, face=face, px=0.1, py=0.2, pz=0.3, qw=1.0)
        truth.joints.add(module_id=m, angle_rad=0.1, velocity_rad_s=0.0, torque_nm=0.2)
    return [
        (DRIVE, drive, {"module": 3}),
        (JOINT_STATE, pb.JointState(angle_rad=0.1, velocity_rad_s=0.0, target_rad=0.1), {}),
        (IR_SAMPLES, pb.IrSampleSet(face=1, slot=2, n_detectors=2, values=list(range(8))), {}),
        (TRUTH, truth, {}),
    ]


def _best(run: Callable[[], None], n: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.process_time()
        run()
        best = min(best, time.process_time() - t0)
    return best / n


def local_receive(messages: int, repeats: int) -> float:
    channel = f"bench-{uuid.uuid4()}"
    sender = Node(LocalTransport(channel=channel), ROBOT, 3, name="sender")
    sender.guard_own(JOINT_STATE.keyexpr(ROBOT, src=3), DRIVE.key(ROBOT, module=3),
                     IR_SAMPLES.keyexpr(ROBOT, src=3))
    receivers = [Node(LocalTransport(channel=channel), ROBOT, m) for m in range(MODULES + 1)]
    got = [0]

    def count(msg: object, key: str) -> None:
        got[0] += 1

    for node in receivers:
        for topic in (DRIVE, JOINT_STATE, IR_SAMPLES, TRUTH):
            node.subscribe(topic, count)

    def recorder(key: str, payload: bytes) -> None:
        topic = topic_of_key(key)
        if topic is not None:
            decode(topic, payload)

    receivers[0].subscribe_raw(f"polybot/{ROBOT}/**", recorder)
    mix = _mix()

    def run() -> None:
        for i in range(messages):
            topic, msg, ids = mix[i % len(mix)]
            sender.publish(topic, msg, **ids)

    try:
        return _best(run, messages, repeats)
    finally:
        for node in [sender, *receivers]:
            node.close()
        assert got[0] > 0


def zenoh_guarded_put(messages: int, repeats: int) -> float | None:
    try:
        from bus.backends.zenoh import ZenohTransport
        from bus.zenoh_config import ZenohSettings, free_port, loopback_endpoint
    except ImportError:
        return None
    endpoint = loopback_endpoint(free_port())
    router = ZenohTransport(ZenohSettings(mode="router", listen=(endpoint,)))
    client = ZenohSettings(mode="client", connect=(endpoint,))
    sender = Node(ZenohTransport(client), ROBOT, 3, name="sender")
    receiver = Node(ZenohTransport(client), ROBOT, 0, name="receiver")
    got = [0]
    receiver.subscribe(JOINT_STATE, lambda msg, key: got.__setitem__(0, got[0] + 1))
    sender.guard_own(JOINT_STATE.keyexpr(ROBOT, src=3))
    sender.subscribe(JOINT_STATE, lambda msg, key: None)   # as a module hears its own
    time.sleep(0.5)
    msg = pb.JointState(angle_rad=0.1, velocity_rad_s=0.0, target_rad=0.1)

    def run() -> None:
        want = got[0] + messages
        for _ in range(messages):
            sender.publish(JOINT_STATE, msg)
        sender.transport.flush()
        deadline = time.monotonic() + 10
        while got[0] < want and time.monotonic() < deadline:
            time.sleep(0.001)

    try:
        return _best(run, messages, repeats)
    finally:
        receiver.close()
        sender.close()
        router.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    local = local_receive(args.messages, args.repeats)
    put = zenoh_guarded_put(args.messages, args.repeats)
    print(json.dumps({
        "benchmark": "receive_path",
        "local_us_per_publication": round(local * 1e6, 1),
        "local_receivers": MODULES + 1,
        "zenoh_guarded_put_us": None if put is None else round(put * 1e6, 1),
        "messages": args.messages,
        "note": "CPU per message (process time, best of the repeats): every thread of this "
                "process, the in-process Zenoh router included",
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
