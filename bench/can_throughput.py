"""Frames per second the CAN backend sustains through python-can-remote (prints JSON).

    python bench/can_throughput.py [--frames 5000] [--senders 1,4]

A python-can-remote server on 127.0.0.1 (``python -m bus.can.server``), one
to several sending processes' worth of controllers (threads here, each its
own websocket) publishing ``JointState`` as fast as they can through the
CAN backend (encode, send), and one receiving controller (receive, decode,
deliver): frames/s from the first send to the last delivery. For
reference, the same with bare python-can messages (no codec), which is
python-can-remote's own ceiling. 1 Mbit/s classic CAN carries at most
about 7,400-9,000 such frames/s.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402

from bus.backends.can import CanTransport  # noqa: E402
from bus.can.server import remote_channel  # noqa: E402
from bus.can.settings import CanSettings  # noqa: E402
from bus.catalogue import JOINT_STATE  # noqa: E402
from bus.node import Node  # noqa: E402
from bus.proto import polybot_pb2 as pb  # noqa: E402
from bus.zenoh_config import reserve_port  # noqa: E402


def _through_backend(channel: str, senders: int, frames: int) -> float:
    settings = CanSettings("remote", channel)
    rx = Node(CanTransport("bench", settings, name="rx"), "bench", 100)
    got = [0]
    done = threading.Event()

    def on_state(msg: pb.JointState, key: str) -> None:
        got[0] += 1
        if got[0] == frames * senders:
            done.set()

    rx.subscribe(JOINT_STATE, on_state)
    txs = [Node(CanTransport("bench", settings, name=f"tx{i}"), "bench", i + 1)
           for i in range(senders)]

    def send(node: Node) -> None:
        for i in range(frames):
            node.publish(JOINT_STATE, pb.JointState(angle_rad=i * 1e-4, velocity_rad_s=0.1,
                                                    target_rad=0.2), module=node.src)

    t0 = time.monotonic()
    threads = [threading.Thread(target=send, args=(n,)) for n in txs]
    for t in threads:
        t.start()
    done.wait(120)
    elapsed = time.monotonic() - t0
    for t in threads:
        t.join()
    for n in [*txs, rx]:
        n.close()
    return got[0] / elapsed


def _bare(channel: str, senders: int, frames: int) -> float:
    rx = can.Bus(interface="remote", channel=channel)
    txs = [can.Bus(interface="remote", channel=channel) for _ in range(senders)]
    msg = can.Message(arbitration_id=0x9006000, data=bytes(8))
    t0 = time.monotonic()
    threads = [threading.Thread(target=lambda b=b: [b.send(msg) for _ in range(frames)])
               for b in txs]
    for t in threads:
        t.start()
    got = 0
    while got < frames * senders and rx.recv(timeout=5) is not None:
        got += 1
    elapsed = time.monotonic() - t0
    for t in threads:
        t.join()
    for b in [*txs, rx]:
        b.shutdown()
    return got / elapsed


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=5000, help="frames per sender")
    p.add_argument("--senders", default="1,4")
    args = p.parse_args()
    held = reserve_port()
    port = held.getsockname()[1]
    server = subprocess.Popen([sys.executable, "-m", "bus.can.server", "--port", str(port)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert server.stdout is not None and "listening" in server.stdout.readline()
        held.close()
        channel = remote_channel(port)
        out = []
        for n in (int(s) for s in args.senders.split(",")):
            out.append({"senders": n, "frames_per_sender": args.frames,
                        "backend_frames_per_s": round(_through_backend(channel, n, args.frames)),
                        "bare_python_can_frames_per_s": round(_bare(channel, n, args.frames))})
            print(json.dumps(out[-1]), file=sys.stderr, flush=True)
    finally:
        held.close()
        server.terminate()
        server.wait(10)
    print(json.dumps({"bench": "can_throughput", "results": out}, indent=2))


if __name__ == "__main__":
    main()
