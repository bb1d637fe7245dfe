"""``polybot replay LOG_OR_RUN_DIR``: a log republished onto Zenoh, at its recorded pace.

Every message goes out under its original key with its original bytes, in
log order, plus ``sim/clock`` (``SimClock``: the sim time reached) as the
time advances, like ``ros2 bag play``'s ``/clock``. The pace is the
recorded one times ``--rate`` (``--max``: as fast as possible); ``--start``
and ``--end`` cut the log in sim time, ``--topics`` keeps the keys a regular
expression matches, ``--loop`` starts again at the end. The session is its
own Zenoh router on 127.0.0.1 at a free port (multicast scouting off),
printed at the start, or a client of ``--connect ENDPOINT``. When stdin is a
terminal: space pauses and resumes, the right arrow (or ``s``) sends the
next message while paused, the up and down arrows (or ``+``/``-``) change
the rate by 10 %.
"""

from __future__ import annotations

import argparse
import os
import select
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from bus.catalogue import SIM_CLOCK
from bus.errors import LogError, PolybotError
from bus.node import Node
from bus.proto import polybot_pb2 as pb
from bus.recorder import METADATA_NAME, read_polybot_log
from bus.transport import Transport

CLOCK_PERIOD_NS = 10_000_000     # sim/clock at most every 10 ms of sim time
LINGER_S = 0.3                   # our own router: time for its subscribers' queues to drain
RATE_STEP = 1.1


@dataclass(frozen=True)
class Recorded:
    stamp_ns: int                # sim time (log time less the log's epoch offset)
    key: str
    data: bytes


@dataclass
class ReplayStats:
    messages: int = 0
    loops: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0

    @property
    def rate_per_s(self) -> float:
        return self.messages / self.wall_s if self.wall_s > 0 else 0.0


def load(path: str | Path, topics: str | None = None, start_s: float = 0.0,
         end_s: float | None = None) -> tuple[str, list[Recorded]]:
    """The robot name and the messages to replay (derived Foxglove channels left out)."""
    reader = read_polybot_log(path)
    meta = reader.metadata.get(METADATA_NAME, {})
    offset = int(meta.get("log_time_offset_ns", "0") or 0)
    start = offset + int(round(start_s * 1e9))
    end = None if end_s is None else offset + int(round(end_s * 1e9))
    try:
        msgs = [Recorded(m.log_time - offset, m.topic, m.data)
                for m in reader.messages(topics, start, end)
                if m.channel_metadata.get("derived") != "true"]
    except Exception as err:  # noqa: BLE001 - re.error for a bad --topics
        raise LogError(f"--topics {topics!r}: not a regular expression ({err})") from None
    if not msgs:
        raise LogError(f"{reader.path}: no messages to replay between --start {start_s} and "
                       f"--end {end_s} matching --topics {topics!r}")
    robot = meta.get("robot") or msgs[0].key.split("/")[1]
    return robot, msgs


class Controls:
    """Pause, step and rate from the keyboard; inert unless stdin is a terminal."""

    def __init__(self, rate: float, enabled: bool) -> None:
        self.rate, self.enabled = rate, enabled
        self.paused = False
        self.step = False
        self.changed = False            # the pace must be re-anchored

    def poll(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for a key (just sleep without a terminal)."""
        if not self.enabled:
            if timeout > 0:
                time.sleep(timeout)
            return
        ready, _, _ = select.select([sys.stdin], [], [], max(0.0, timeout))
        if not ready:
            return
        keys = os.read(sys.stdin.fileno(), 16).decode(errors="ignore")
        for key in ("\x1b[A", "\x1b[B", "\x1b[C", " ", "+", "-", "s"):
            for _ in range(keys.count(key)):
                self._press(key)
            keys = keys.replace(key, "")

    def _press(self, key: str) -> None:
        if key == " ":
            self.paused = not self.paused
        elif key in ("\x1b[C", "s") and self.paused:
            self.step = True
        elif key in ("\x1b[A", "+") and self.rate > 0:
            self.rate *= RATE_STEP
        elif key in ("\x1b[B", "-") and self.rate > 0:
            self.rate /= RATE_STEP
        self.changed = True
        state = "paused" if self.paused else f"playing at {self.rate:.2f}x" if self.rate else "max"
        print(f"\rreplay: {state}    ", end="", file=sys.stderr, flush=True)


@contextmanager
def _terminal(enabled: bool) -> Iterator[None]:
    """cbreak mode on stdin while replaying, restored afterwards."""
    if not enabled:
        yield
        return
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    tty.setcbreak(fd)
    try:
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def play(messages: list[Recorded], publish: Callable[[str, bytes], None],
         clock: Callable[[int, float, bool], None], rate: float, loop: bool = False,
         controls: Controls | None = None, stop: Callable[[], bool] = lambda: False
         ) -> ReplayStats:
    """Publish ``messages`` at ``rate`` times their recorded pace (0: as fast as possible)."""
    controls = controls or Controls(rate, enabled=False)
    stats = ReplayStats()
    wall0 = time.perf_counter()
    while True:
        anchor_wall, anchor_sim = time.perf_counter(), messages[0].stamp_ns
        last_clock = None
        for m in messages:
            if controls.changed:
                anchor_wall, anchor_sim, controls.changed = time.perf_counter(), m.stamp_ns, False
            while controls.paused and not controls.step and not stop():
                controls.poll(0.1)
                anchor_wall, anchor_sim = time.perf_counter(), m.stamp_ns
            controls.step = False
            if controls.rate > 0:
                while not stop():
                    wait = anchor_wall + (m.stamp_ns - anchor_sim) / 1e9 / controls.rate \
                        - time.perf_counter()
                    if wait <= 0 or controls.paused or controls.changed:
                        break
                    controls.poll(min(wait, 0.1))
            elif controls.enabled and stats.messages % 512 == 0:
                controls.poll(0.0)
            if stop():
                break
            if last_clock is None or m.stamp_ns - last_clock >= CLOCK_PERIOD_NS:
                clock(m.stamp_ns, controls.rate, controls.paused)
                last_clock = m.stamp_ns
            publish(m.key, m.data)
            stats.messages += 1
        stats.loops += 1
        if not loop or stop():
            break
    stats.wall_s = time.perf_counter() - wall0
    stats.sim_s = (messages[-1].stamp_ns - messages[0].stamp_ns) / 1e9 * stats.loops
    return stats


def open_session(connect: str | None) -> tuple[Transport, str]:
    """A Zenoh client of ``connect``, or a router of its own on 127.0.0.1 at a free port."""
    from bus.transport import open_transport
    from bus.zenoh_config import ZenohSettings, free_port, loopback_endpoint

    if connect:
        return open_transport("zenoh", settings=ZenohSettings(mode="client",
                                                              connect=(connect,))), connect
    endpoint = loopback_endpoint(free_port())
    return open_transport("zenoh", settings=ZenohSettings(mode="router",
                                                          listen=(endpoint,))), endpoint


# -------------------------------------------------------------------- command
def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="republish a log onto Zenoh at its recorded pace "
                       "(original keys and bytes, plus sim/clock)")
    p.add_argument("log", type=Path, help="a run folder or a log.mcap")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=float, default=1.0, help="times the recorded pace (1)")
    pace.add_argument("--max", action="store_true", help="as fast as possible")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="from sim time S s")
    p.add_argument("--end", type=float, default=None, metavar="E", help="to sim time E s")
    p.add_argument("--topics", default=None, metavar="REGEX", help="only keys matching REGEX")
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument("--connect", default=None, metavar="ENDPOINT",
                   help="join this Zenoh router (e.g. tcp/127.0.0.1:7447) instead of being one")
    p.add_argument("--delay", type=float, default=0.0, metavar="SECONDS",
                   help="wait this long before the first message (time for subscribers to join)")


def run(args: argparse.Namespace) -> int:
    if not args.max and args.rate <= 0:
        raise PolybotError(f"--rate {args.rate}: must be above 0; use --max for no pacing")
    if args.start < 0 or (args.end is not None and args.end < args.start) or args.delay < 0:
        raise PolybotError("--start, --end and --delay: 0 <= S <= E seconds, delay >= 0")
    robot, messages = load(args.log, args.topics, args.start, args.end)
    transport, endpoint = open_session(args.connect)
    tty = sys.stdin is not None and sys.stdin.isatty()
    controls = Controls(0.0 if args.max else args.rate, enabled=tty)
    try:
        node = Node(transport, robot, 0, name="replay")
        seen = "joined" if args.connect else "router at"
        print(f"replay: {len(messages)} messages of {robot!r}, {seen} {endpoint}"
              + (" (space: pause, right arrow: step, up/down: rate)" if tty else ""), flush=True)
        if args.delay:
            time.sleep(args.delay)

        def clock(stamp_ns: int, rate: float, paused: bool) -> None:
            node.stamp_ns = stamp_ns
            node.publish(SIM_CLOCK, pb.SimClock(rate=rate, paused=paused))

        with _terminal(tty):
            stats = play(messages, transport.publish, clock, controls.rate, args.loop, controls)
        transport.flush()                # a session closed with puts queued drops them
        if not args.connect:
            time.sleep(LINGER_S)
    except KeyboardInterrupt:
        print("\nreplay: interrupted", file=sys.stderr)
        return 130
    finally:
        transport.close()
    print(f"replay: {stats.messages} messages in {stats.wall_s:.2f} s "
          f"({stats.rate_per_s:.0f} a second, {stats.sim_s / max(stats.wall_s, 1e-9):.1f}x the "
          f"recorded pace)")
    return 0
