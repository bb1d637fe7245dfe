"""The message catalogue: every topic, its plane, key, message type and checks.

Keys are namespaced by robot name and plane::

    polybot/<robot>/bus/...     robot bus (module <-> module, CAN-mappable)
    polybot/<robot>/hw/...      hardware plane (module <-> physics server)
    polybot/<robot>/sim/...     sim control (supervisor <-> physics server)
    polybot/<robot>/truth/...   ground truth (physics server -> evaluation only)
    polybot/<robot>/debug/...   what the coordinator decided and estimated (for people, not CAN)
    polybot/<robot>/live/...    liveliness tokens

Every robot-bus key names its sender, as a CAN identifier does
(``bus/joint_cmd/<src>/<target>``, ``bus/mission/<src>``), so that access
control can let each identity publish only its own keys, and receivers drop
a message whose header claims another sender than its key.

Every robot-bus topic carries a :class:`CanLayout`: how its fields pack
into one classic CAN frame (29-bit identifier, 8 data bytes). The CAN
protocol (``bus/can/``: identifier layout, frame codec, DBC) is generated
from these layouts; tests check that each fits and that the checked-in DBC
follows them.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from enum import Enum

from google.protobuf.message import Message

from bus.checks import (Validator, angle_within_turn, at_most, every, finite, ir_arrays_agree,
                        ir_set_consistent, latch_action, sense_part_sane, senses_sane,
                        slot_consistent, torque_non_negative, truth_finite)
from bus.proto import polybot_pb2 as pb
from bus.transport import keyexpr_matches

SCHEMA_VERSION = 2
"""Bumped whenever a message changes incompatibly; receivers drop other versions."""

MAX_CACHED_KEYS = 4096
"""Keys whose parse a topic keeps: a flood of new keys cannot grow it further."""

ROBOT_NAME = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")
ROOT = "polybot"


class Plane(str, Enum):
    BUS = "bus"
    HW = "hw"
    SIM = "sim"
    TRUTH = "truth"
    CAN = "can"       # raw frames of the robot bus, as one CAN controller saw them (logs only)
    DEBUG = "debug"


@dataclass(frozen=True)
class CanField:
    """One field packed into a CAN frame: ``bits`` wide, ``lsb`` units per count.

    ``limit`` is the largest value a receiver accepts (a frame beyond it is
    counted and dropped); None: the field's whole range, or for an enum
    field its largest defined value.
    """

    name: str
    bits: int
    lsb: float = 1.0
    signed: bool = False
    limit: float | None = None


@dataclass(frozen=True)
class CanLayout:
    """How a robot-bus message maps onto one classic CAN frame.

    ``code`` is the topic's priority in CAN arbitration (the lowest wins;
    ``bus/can/identifier.py`` lays out the 29-bit identifier: code, source,
    destination). ``id_fields`` travel in the identifier (``src``, and the
    destination module for commands); ``data`` fields pack little-endian
    into at most 64 bits. The header's ``stamp_ns`` is not sent: a CAN
    receiver stamps frames on arrival.
    """

    code: int
    id_fields: tuple[str, ...]
    data: tuple[CanField, ...]
    repeated: CanField | None = None   # a repeated field, streamed ``per_frame`` items a frame
    per_frame: int = 0
    per_fd_frame: int = 0              # items in one CAN FD frame (64 data bytes)
    items_per: tuple[str, int] = ("", 0)   # items = that data field's value x this factor

    @property
    def data_bits(self) -> int:
        extra = self.repeated.bits * self.per_frame if self.repeated else 0
        return sum(f.bits for f in self.data) + extra

    def frames(self, items: int = 0) -> int:
        """Frames one message takes (a ``frame`` index in ``data`` numbers them)."""
        return max(1, -(-items // self.per_frame)) if self.repeated else 1




@dataclass(frozen=True)
class Topic:
    """One kind of message under one key pattern."""

    name: str
    plane: Plane
    path: str  # below polybot/<robot>/<plane>/, with {module} placeholders
    message: type[Message]
    validate: Validator | None = None
    can: CanLayout | None = None
    # The placeholder that names the sender: on the robot bus ``{src}`` (the
    # CAN identifier's source), on the hardware plane the module a drive
    # comes from. Access control lets an identity publish only its own keys.
    sender: str | None = None
    # A repeated field of parts, one per receiver (the physics server's frame: one Sense a
    # module). Decoding checks the frame; each receiver checks the part it takes
    # (check_part), so N receivers of an N-part frame do not each check all N.
    parts: str | None = None
    validate_part: Validator | None = None

    def __post_init__(self) -> None:
        if self.sender is None and "{src}" in self.path:
            object.__setattr__(self, "sender", "src")
        pattern = "/".join(f"(?P<{c[1:-1]}>[^/]+)" if c.startswith("{") else re.escape(c)
                           for c in self.path.split("/"))
        object.__setattr__(self, "_key_pattern",
                           re.compile(rf"{ROOT}/[^/]+/{self.plane.value}/{pattern}"))
        object.__setattr__(self, "_fields_of", {})
        # Looked up once: an Enum's value is a Python-level lookup, and every receipt asks.
        object.__setattr__(self, "_max_bytes", MAX_BYTES.get(self.plane.value, MAX_OTHER_BYTES))

    def key(self, robot: str, **ids: int | str) -> str:
        """The concrete key, e.g. ``polybot/grow/bus/joint_cmd/1/3`` (from 1 to 3)."""
        return f"{ROOT}/{robot}/{self.plane.value}/{self.path.format(**ids)}"

    def keyexpr(self, robot: str = "*", **ids: int | str) -> str:
        """A key expression for this topic: the ``ids`` given, every value of the others."""
        path = re.sub(r"{([a-z_]+)}", lambda m: str(ids.get(m.group(1), "*")), self.path)
        return f"{ROOT}/{robot}/{self.plane.value}/{path}"

    def fields(self, key: str) -> dict[str, str]:
        """The placeholder values of a concrete key of this topic (``{}`` if it is not one).

        Parsed once per key (receivers ask for every message); do not change the result.
        """
        cache: dict[str, dict[str, str]] = self._fields_of   # type: ignore[attr-defined]
        fields = cache.get(key)
        if fields is None:
            m = self._key_pattern.fullmatch(key)    # type: ignore[attr-defined]
            fields = m.groupdict() if m else {}
            if len(cache) < MAX_CACHED_KEYS:
                cache[key] = fields
        return fields

    def sender_of(self, key: str) -> int | None:
        """The sender a concrete key names, or None (a topic without one, a bad key)."""
        value = self.fields(key).get(self.sender or "")
        return int(value) if value is not None and value.isdigit() else None

    @property
    def schema_name(self) -> str:
        return self.message.DESCRIPTOR.full_name


MAX_BYTES = {"bus": 1024}
"""Largest payload a receiver takes, by plane (robot-bus messages fit a few CAN frames);
other planes: :data:`MAX_OTHER_BYTES`."""
MAX_OTHER_BYTES = 1 << 20


# --------------------------------------------------------------- catalogue
JOINT_STATE = Topic(
    "joint_state", Plane.BUS, "joint_state/{src}", pb.JointState,
    finite("angle_rad", "velocity_rad_s", "target_rad"),
    CanLayout(0x48, ("src",), (     # state: after commands and elections
        CanField("angle_rad", 16, 1e-4, True),       # +-3.27 rad at 0.1 mrad
        CanField("velocity_rad_s", 16, 1e-3, True),  # +-32 rad/s
        CanField("target_rad", 16, 1e-4, True),
        CanField("flags", 8, limit=7),               # JointFlags bits
        CanField("seq", 8),
    )),
)
JOINT_COMMAND = Topic(
    "joint_cmd", Plane.BUS, "joint_cmd/{src}/{module}", pb.JointCommand,
    every(finite("angle_rad", "max_speed_rad_s"), angle_within_turn),
    CanLayout(0x14, ("src", "target_module"), (   # a command: wins over all but sync and latches
        CanField("epoch", 16),
        CanField("angle_rad", 16, 1e-4, True),
        CanField("max_speed_rad_s", 16, 1e-3),
        CanField("seq", 16),
    )),
)
MISSION = Topic(
    "mission", Plane.BUS, "mission/{src}", pb.MissionStatus, finite("value", "limit"),
    CanLayout(0x30, ("src",), (
        CanField("epoch", 12),
        CanField("state", 2),
        CanField("phase", 3),
        CanField("detail", 9),
        CanField("reason", 6),
        CanField("value", 16, 0.1, True),   # a failure's figure: +-3276 mm, degrees, s...
        CanField("limit", 16, 0.1, True),
    )),
)
PHASE = Topic(
    "phase", Plane.BUS, "phase/{src}", pb.PhaseReport, finite("value", "limit"),
    CanLayout(0x34, ("src",), (
        CanField("epoch", 8),
        CanField("phase", 3),
        CanField("event", 2),
        CanField("ok", 1),
        CanField("method", 4),
        CanField("reason", 6),
        CanField("value", 16, 0.1, True),
        CanField("limit", 16, 0.1, True),
        CanField("seq", 8),     # orders an end and the next start within one tick
    )),
)
ELECTION = Topic(
    "election", Plane.BUS, "election/{src}", pb.Election, None,
    CanLayout(0x20, ("src",), (     # elections: after commands, before everything else
        CanField("epoch", 16),
        CanField("leader", 8),
        CanField("live_count", 8),
        CanField("seq", 16),
    )),
)
SLOT_ASSIGN = Topic(
    "slot_assign", Plane.BUS, "slot_assign/{src}/{module}", pb.SlotAssign,
    every(at_most(face=1), slot_consistent),
    CanLayout(0x2C, ("src", "target_module"), (
        CanField("epoch", 16),
        CanField("face", 8, limit=1),
        CanField("slot", 8),
        CanField("n_slots", 8),
        CanField("slot_us", 16),   # up to 65 ms
        CanField("seq", 8),
    )),
)
SLOT_SYNC = Topic(
    "slot_sync", Plane.BUS, "slot_sync/{src}", pb.SlotSync, None,
    CanLayout(0x04, ("src",), (     # the time reference: first on the bus, so its stamp is its send time
        CanField("epoch", 16),
        CanField("phase_us", 32),
        CanField("seq", 16),
    )),
)
IR_SAMPLES = Topic(
    "ir", Plane.BUS, "ir/{src}", pb.IrSampleSet, every(at_most(face=1), ir_set_consistent),
    CanLayout(0x60, ("src",), (     # bulk data: the lowest priority
        CanField("frame", 3),       # index of this frame in the message
        CanField("face", 1),
        CanField("slot", 4),
        CanField("cycle", 4),       # wraps; enough to pair the two plates' sets
        CanField("n_detectors", 3, limit=4),
        CanField("overlap", 1),
    ), repeated=CanField("values", 12), per_frame=4,    # 16 values: 4 frames
        per_fd_frame=16, items_per=("n_detectors", 4)),  # CAN FD: one frame; 4 emitters
)
LATCH_COMMAND = Topic(
    "latch_cmd", Plane.BUS, "latch_cmd/{src}/{module}", pb.LatchCommand,
    every(at_most(face=1), latch_action),
    CanLayout(0x10, ("src", "target_module"), (   # safety first: latches win arbitration
        CanField("epoch", 16),
        CanField("face", 8, limit=1),
        CanField("action", 8),
        CanField("seq", 16),
    )),
)
LATCH_REPORT = Topic(
    "latch", Plane.BUS, "latch/{src}", pb.LatchReport,
    every(at_most(face=1), finite("temperature_c")),
    CanLayout(0x40, ("src",), (
        CanField("face", 8, limit=1),
        CanField("state", 8),
        CanField("engaged", 8, limit=1),
        CanField("temperature_c", 16, 0.01, True),
        CanField("seq", 8),
    )),
)
FACE_CONTACT = Topic(
    "contact", Plane.BUS, "contact/{src}", pb.FaceContact,
    at_most(face=1, peer_face=1, orientation=3),
    CanLayout(0x50, ("src",), (
        CanField("face", 8, limit=1),
        CanField("peer_module", 8),
        CanField("peer_face", 8, limit=1),
        CanField("orientation", 8, limit=3),
        CanField("seq", 8),
    )),
)
TOPOLOGY = Topic(
    "topology", Plane.BUS, "topology/{src}", pb.TopologyChange,
    at_most(face_a=1, face_b=1, orientation=3),
    CanLayout(0x38, ("src",), (
        CanField("epoch", 16),
        CanField("module_a", 8),
        CanField("face_a", 1),
        CanField("module_b", 8),
        CanField("face_b", 1),
        CanField("orientation", 2),
        CanField("joined", 4, limit=1),
        CanField("seq", 16),
    )),
)
SENSES = Topic("senses", Plane.HW, "senses", pb.SenseFrame, senses_sane, parts="senses",
               validate_part=sense_part_sane)
DRIVE = Topic(
    "drive", Plane.HW, "{module}/drive", pb.Drive,
    every(finite("setpoint_rad", "torque_limit_nm"), torque_non_negative, ir_arrays_agree),
    sender="module",
)
SIM_STATUS = Topic("sim_status", Plane.SIM, "status", pb.SimStatus)
SIM_CONTROL = Topic("sim_control", Plane.SIM, "control", pb.SimControl)
CAN_TICK = Topic("can_tick", Plane.SIM, "can_tick", pb.CanTick)
TRUTH = Topic("truth", Plane.TRUTH, "state", pb.Truth, truth_finite)
CAN_FRAME = Topic("can_frame", Plane.CAN, "frames", pb.CanFrame)
SIM_CLOCK = Topic("sim_clock", Plane.SIM, "clock", pb.SimClock)
COORDINATOR_DEBUG = Topic("coordinator_debug", Plane.DEBUG, "coordinator/{src}",
                          pb.CoordinatorDebug)
LIVELINESS_SEEN = Topic("liveliness_seen", Plane.DEBUG, "liveliness/{src}", pb.LivelinessChange)

TOPICS: tuple[Topic, ...] = (
    JOINT_STATE, JOINT_COMMAND, MISSION, PHASE, ELECTION, SLOT_ASSIGN, SLOT_SYNC, IR_SAMPLES,
    LATCH_COMMAND, LATCH_REPORT, FACE_CONTACT, TOPOLOGY, SENSES, DRIVE, SIM_STATUS, SIM_CONTROL,
    SIM_CLOCK, CAN_TICK, TRUTH, CAN_FRAME, COORDINATOR_DEBUG, LIVELINESS_SEEN,
)


def sender_keyexprs(robot: str, module: int) -> list[str]:
    """Every key only ``module`` may send on: its robot-bus and debug keys, its drive."""
    return [t.keyexpr(robot, src=module) for t in TOPICS
            if t.sender == "src" and t.plane in (Plane.BUS, Plane.DEBUG)] + [
        DRIVE.key(robot, module=module)]


def robot_prefix(robot: str) -> str:
    return f"{ROOT}/{robot}"


def liveliness_key(robot: str, role: str, ident: int | str) -> str:
    """Token key of one participant, e.g. ``polybot/grow/live/module/3``."""
    return f"{ROOT}/{robot}/live/{role}/{ident}"


@functools.lru_cache(maxsize=4096)
def topic_of_key(key: str) -> Topic | None:
    """The topic a concrete key belongs to, or None for a key outside the catalogue."""
    for topic in TOPICS:
        if keyexpr_matches(topic.keyexpr(), key):
            return topic
    return None


def module_of_key(key: str) -> int | None:
    """The module a per-module key is about (a command's target, else its sender), or None."""
    topic = topic_of_key(key)
    if topic is None:
        return None
    value = topic.fields(key).get("module", topic.fields(key).get("src"))
    return int(value) if value is not None and value.isdigit() else None


def file_descriptor_set() -> bytes:
    """The serialized FileDescriptorSet of the catalogue, for embedding in logs."""
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    pb.DESCRIPTOR.CopyToProto(fds.file.add())
    return fds.SerializeToString()
