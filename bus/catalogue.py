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
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from operator import attrgetter

from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import DecodeError, Message

from bus.errors import MalformedMessage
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


Validator = Callable[[Message], str | None]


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


# ------------------------------------------------------------------ checks
# Every check's text begins with one word that says what kind of problem it
# is: receivers count drops by that word (``bus.node.Node.drop``).
def _finite(*names: str) -> Validator:
    def check(msg: Message) -> str | None:
        for name in names:
            value = getattr(msg, name)
            if not math.isfinite(value):
                return f"non-finite {name} ({value})"
        return None

    return check


def _at_most(**limits: int) -> Validator:
    """Integer fields that index something small: a plate face (0, 1), a quarter turn (0..3)."""
    def check(msg: Message) -> str | None:
        for name, limit in limits.items():
            value = getattr(msg, name)
            if value > limit:
                return f"out-of-range {name} {value} (at most {limit})"
        return None

    return check


def _ir_arrays_agree(msg: Message) -> str | None:
    """A drive's packed arrays are read entry by entry together (entry i of each is one
    pulse, one sample request): each group the same length."""
    if not (len(msg.pulse_face) == len(msg.pulse_emitter) == len(msg.pulse_on_local_ns)
            == len(msg.pulse_off_local_ns)):
        return "inconsistent pulse arrays: not one length"
    if not (len(msg.sample_id) == len(msg.sample_face) == len(msg.sample_detector)
            == len(msg.sample_at_local_ns)):
        return "inconsistent sample request arrays: not one length"
    return None


def _all(*checks: Validator) -> Validator:
    def check(msg: Message) -> str | None:
        for c in checks:
            problem = c(msg)
            if problem:
                return problem
        return None

    return check


FLOAT32_SLACK = 1e-6
"""Angles travel as float32: float32(pi) is a little above math.pi."""


def _angle_within_turn(msg: Message) -> str | None:
    if abs(msg.angle_rad) > math.pi + FLOAT32_SLACK:
        return f"out-of-range angle_rad {msg.angle_rad:.3f}: outside [-pi, pi]"
    if msg.max_speed_rad_s < 0:
        return f"out-of-range max_speed_rad_s {msg.max_speed_rad_s}: negative"
    return None


def _torque_non_negative(msg: Message) -> str | None:
    return (None if msg.torque_limit_nm >= 0
            else f"out-of-range torque_limit_nm {msg.torque_limit_nm}: negative")


def _truth_finite(msg: Message) -> str | None:
    for p in msg.plates:
        if not all(math.isfinite(v) for v in (p.px, p.py, p.pz, p.qw, p.qx, p.qy, p.qz)):
            return f"non-finite plate {p.module_id}/{p.face} pose: the pose is not finite"
    for j in msg.joints:
        if not all(math.isfinite(v) for v in (j.angle_rad, j.velocity_rad_s, j.torque_nm)):
            return f"non-finite joint {j.module_id} in the truth"
    return None


def _slot_consistent(msg: Message) -> str | None:
    if msg.n_slots == 0 or msg.slot_us == 0 or msg.slot >= msg.n_slots:
        return f"inconsistent slot {msg.slot} of {msg.n_slots}, {msg.slot_us} us long"
    return None


IR_DETECTORS = (2, 4)    # G2's two receivers, G3's four detectors (modules/ir.py)
IR_EMITTERS = 4


def _ir_set_consistent(msg: Message) -> str | None:
    if msg.n_detectors not in IR_DETECTORS:
        return f"out-of-range n_detectors {msg.n_detectors} (one of {IR_DETECTORS})"
    if len(msg.values) != IR_EMITTERS * msg.n_detectors:
        return (f"inconsistent sample set: {len(msg.values)} values for {IR_EMITTERS} emitters x "
                f"{msg.n_detectors} detectors")
    return None


def _latch_action(msg: Message) -> str | None:
    if msg.action not in (pb.LATCH_ACTION_OPEN, pb.LATCH_ACTION_CLOSE):
        return f"out-of-range action {msg.action} (open or close)"
    return None


def _senses_sane(msg: Message) -> str | None:
    if msg.period_ns == 0:
        return "out-of-range period_ns 0"
    modules = [sense.module for sense in msg.senses]
    if len(set(modules)) != len(modules):
        twice = next(m for m in modules if modules.count(m) > 1)
        return f"conflicting senses: two parts for module {twice}"
    return None


def _sense_part_sane(sense: Message) -> str | None:
    """A module's part of the frame: its clock finite, its photo arrays one length (entry i
    of each is one reading)."""
    if not (math.isfinite(sense.clock_offset_s) and math.isfinite(sense.clock_rate)):
        return (f"non-finite clock of module {sense.module} "
                f"({sense.clock_offset_s}, {sense.clock_rate})")
    if len(sense.photo_id) != len(sense.photo_counts):
        return (f"inconsistent photo arrays of module {sense.module}: "
                f"{len(sense.photo_id)} ids, {len(sense.photo_counts)} counts")
    return None


_FLOATS = (FieldDescriptor.CPPTYPE_FLOAT, FieldDescriptor.CPPTYPE_DOUBLE)
_FieldPlan = tuple[tuple[str, bool], ...]     # (field name, repeated)


@functools.lru_cache(maxsize=None)
def _float_paths(descriptor: Descriptor) -> tuple[_FieldPlan, _FieldPlan]:
    """A message type's float fields, and its message fields that hold floats somewhere."""
    floats, nested = [], []
    for f in descriptor.fields:
        if f.cpp_type in _FLOATS:
            floats.append((f.name, f.is_repeated))
        elif f.cpp_type == FieldDescriptor.CPPTYPE_MESSAGE and any(_float_paths(f.message_type)):
            nested.append((f.name, f.is_repeated))
    return tuple(floats), tuple(nested)


@functools.lru_cache(maxsize=None)
def _finite_fast(descriptor: Descriptor, skip: str | None) -> Callable[[Message], bool]:
    """Whether every float of a message of this type (but in field ``skip``) is finite: the
    plan of :func:`_float_paths` read with one ``attrgetter`` call for the scalars, compiled
    once per type (the receive path's most frequent check)."""
    floats, nested = _float_paths(descriptor)
    scalars = tuple(name for name, repeated in floats if not repeated)
    arrays = tuple(name for name, repeated in floats if repeated)
    subs = tuple((name, repeated, _finite_fast(descriptor.fields_by_name[name].message_type, None))
                 for name, repeated in nested if name != skip)
    read = attrgetter(*scalars) if len(scalars) > 1 else None
    one = scalars[0] if len(scalars) == 1 else None
    isfinite = math.isfinite

    def ok(msg: Message) -> bool:
        if read is not None:
            if not all(map(isfinite, read(msg))):
                return False
        elif one is not None and not isfinite(getattr(msg, one)):
            return False
        for name in arrays:
            if not all(map(isfinite, getattr(msg, name))):
                return False
        for name, repeated, sub_ok in subs:
            value = getattr(msg, name)
            if repeated:
                for sub in value:
                    if not sub_ok(sub):
                        return False
            elif not sub_ok(value):
                return False
        return True

    return ok


def all_finite(msg: Message, skip: str | None = None) -> str | None:
    """Every float anywhere in the message (but in its field ``skip``) finite: no NaN or
    infinity reaches a receiver."""
    if _finite_fast(msg.DESCRIPTOR, skip)(msg):
        return None     # the usual answer, found fast; else the first problem, in words
    floats, nested = _float_paths(msg.DESCRIPTOR)
    isfinite = math.isfinite
    for name, repeated in floats:
        value = getattr(msg, name)
        if repeated:
            for v in value:
                if not isfinite(v):
                    return f"non-finite {msg.DESCRIPTOR.name}.{name} ({v})"
        elif not isfinite(value):
            return f"non-finite {msg.DESCRIPTOR.name}.{name} ({value})"
    for name, repeated in nested:
        if name == skip:
            continue
        value = getattr(msg, name)
        for sub in (value if repeated else (value,)):
            problem = all_finite(sub)
            if problem:
                return problem
    return None


@functools.lru_cache(maxsize=None)
def _enum_plan(descriptor: Descriptor) -> tuple[tuple[str, bool, frozenset[int], str], ...]:
    """A message type's own enum fields in field-number order, with the numbers each defines."""
    return tuple((f.name, f.is_repeated, frozenset(f.enum_type.values_by_number), f.enum_type.name)
                 for f in sorted(descriptor.fields, key=lambda f: f.number)
                 if f.enum_type is not None)


def defined_enums(msg: Message) -> str | None:
    """Every enum field set to a value the schema defines (proto3 parses any number)."""
    for name, repeated, defined, enum in _enum_plan(msg.DESCRIPTOR):
        value = getattr(msg, name)
        for v in (value if repeated else (value,)):
            if v not in defined:
                return f"out-of-range {name} {v} (not a {enum})"
    return None


MAX_BYTES = {"bus": 1024}
"""Largest payload a receiver takes, by plane (robot-bus messages fit a few CAN frames);
other planes: :data:`MAX_OTHER_BYTES`."""
MAX_OTHER_BYTES = 1 << 20


# --------------------------------------------------------------- catalogue
JOINT_STATE = Topic(
    "joint_state", Plane.BUS, "joint_state/{src}", pb.JointState,
    _finite("angle_rad", "velocity_rad_s", "target_rad"),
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
    _all(_finite("angle_rad", "max_speed_rad_s"), _angle_within_turn),
    CanLayout(0x14, ("src", "target_module"), (   # a command: wins over all but sync and latches
        CanField("epoch", 16),
        CanField("angle_rad", 16, 1e-4, True),
        CanField("max_speed_rad_s", 16, 1e-3),
        CanField("seq", 16),
    )),
)
MISSION = Topic(
    "mission", Plane.BUS, "mission/{src}", pb.MissionStatus, _finite("value", "limit"),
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
    "phase", Plane.BUS, "phase/{src}", pb.PhaseReport, _finite("value", "limit"),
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
    _all(_at_most(face=1), _slot_consistent),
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
    "ir", Plane.BUS, "ir/{src}", pb.IrSampleSet, _all(_at_most(face=1), _ir_set_consistent),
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
    _all(_at_most(face=1), _latch_action),
    CanLayout(0x10, ("src", "target_module"), (   # safety first: latches win arbitration
        CanField("epoch", 16),
        CanField("face", 8, limit=1),
        CanField("action", 8),
        CanField("seq", 16),
    )),
)
LATCH_REPORT = Topic(
    "latch", Plane.BUS, "latch/{src}", pb.LatchReport,
    _all(_at_most(face=1), _finite("temperature_c")),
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
    _at_most(face=1, peer_face=1, orientation=3),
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
    _at_most(face_a=1, face_b=1, orientation=3),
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
SENSES = Topic("senses", Plane.HW, "senses", pb.SenseFrame, _senses_sane, parts="senses",
               validate_part=_sense_part_sane)
DRIVE = Topic(
    "drive", Plane.HW, "{module}/drive", pb.Drive,
    _all(_finite("setpoint_rad", "torque_limit_nm"), _torque_non_negative, _ir_arrays_agree),
    sender="module",
)
SIM_STATUS = Topic("sim_status", Plane.SIM, "status", pb.SimStatus)
SIM_CONTROL = Topic("sim_control", Plane.SIM, "control", pb.SimControl)
CAN_TICK = Topic("can_tick", Plane.SIM, "can_tick", pb.CanTick)
TRUTH = Topic("truth", Plane.TRUTH, "state", pb.Truth, _truth_finite)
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


_last_decoded: tuple[bytes, Topic, Message | MalformedMessage] | None = None


def decode(topic: Topic, payload: bytes) -> Message:
    """Parse and check a payload; raise :class:`MalformedMessage` with the reason.

    The checks: its size, that it parses, its schema version, enum fields
    the schema defines, the topic's own check (faces and turns in range,
    consistent counts, angles within a turn), and every number finite.

    The same payload object decoded again (the ``local`` hub hands one
    publication to every subscriber) gives the same message object: a
    receiver must not change a message it was given.
    """
    global _last_decoded
    last = _last_decoded
    if last is not None and last[0] is payload and last[1] is topic and type(payload) is bytes:
        if isinstance(last[2], MalformedMessage):
            raise MalformedMessage(last[2].topic, last[2].reason)
        return last[2]
    try:
        msg = _decode(topic, payload)
    except MalformedMessage as err:
        _last_decoded = (payload, topic, err)
        raise
    _last_decoded = (payload, topic, msg)
    return msg


def _decode(topic: Topic, payload: bytes) -> Message:
    limit: int = topic._max_bytes    # type: ignore[attr-defined]
    if len(payload) > limit:
        raise MalformedMessage(topic.name, f"oversized payload of {len(payload)} bytes "
                               f"(at most {limit})")
    msg = topic.message()
    try:
        msg.ParseFromString(payload)
    except (DecodeError, RuntimeError, ValueError) as err:
        raise MalformedMessage(topic.name, f"undecodable bytes ({err})") from None
    if msg.header.schema != SCHEMA_VERSION:
        raise MalformedMessage(
            topic.name, f"schema version {msg.header.schema}, expected {SCHEMA_VERSION}"
        )
    problem = defined_enums(msg)
    if problem is None and topic.validate is not None:
        problem = topic.validate(msg)
    if problem is None:
        problem = all_finite(msg, skip=topic.parts)
    if problem:
        raise MalformedMessage(topic.name, problem)
    return msg


def check_part(topic: Topic, part: Message) -> str | None:
    """What is wrong with one part of a frame (``topic.parts``) a receiver takes, if anything:
    the checks :func:`decode` leaves to the receiver."""
    problem = defined_enums(part)
    if problem is None and topic.validate_part is not None:
        problem = topic.validate_part(part)
    return problem if problem is not None else all_finite(part)


def decode_whole(topic: Topic, payload: bytes) -> Message:
    """:func:`decode`, and every part of a frame checked too (for a reader of whole frames:
    the recorder); raise :class:`MalformedMessage` with the first part's problem."""
    msg = decode(topic, payload)
    for part in getattr(msg, topic.parts) if topic.parts else ():
        problem = check_part(topic, part)
        if problem:
            raise MalformedMessage(topic.name, problem)
    return msg


def file_descriptor_set() -> bytes:
    """The serialized FileDescriptorSet of the catalogue, for embedding in logs."""
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    pb.DESCRIPTOR.CopyToProto(fds.file.add())
    return fds.SerializeToString()
