"""What a message must satisfy before a receiver takes it: the checks the catalogue names.

Every check's text begins with one word that says what kind of problem it is:
receivers count drops by that word (``bus.node.Node.drop``). :func:`all_finite`
and :func:`defined_enums` hold for every message, planned once per message type
from its descriptor; the others are one topic's own (:class:`bus.catalogue.Topic`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from operator import attrgetter

from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import Message

from bus.proto import polybot_pb2 as pb

Validator = Callable[[Message], str | None]
"""A check: the problem in words, or None."""


def finite(*names: str) -> Validator:
    def check(msg: Message) -> str | None:
        for name in names:
            value = getattr(msg, name)
            if not math.isfinite(value):
                return f"non-finite {name} ({value})"
        return None

    return check


def at_most(**limits: int) -> Validator:
    """Integer fields that index something small: a plate face (0, 1), a quarter turn (0..3)."""
    def check(msg: Message) -> str | None:
        for name, limit in limits.items():
            value = getattr(msg, name)
            if value > limit:
                return f"out-of-range {name} {value} (at most {limit})"
        return None

    return check


def ir_arrays_agree(msg: Message) -> str | None:
    """A drive's packed arrays are read entry by entry together (entry i of each is one
    pulse, one sample request): each group the same length."""
    if not (len(msg.pulse_face) == len(msg.pulse_emitter) == len(msg.pulse_on_local_ns)
            == len(msg.pulse_off_local_ns)):
        return "inconsistent pulse arrays: not one length"
    if not (len(msg.sample_id) == len(msg.sample_face) == len(msg.sample_detector)
            == len(msg.sample_at_local_ns)):
        return "inconsistent sample request arrays: not one length"
    return None


def every(*checks: Validator) -> Validator:
    def check(msg: Message) -> str | None:
        for c in checks:
            problem = c(msg)
            if problem:
                return problem
        return None

    return check


FLOAT32_SLACK = 1e-6
"""Angles travel as float32: float32(pi) is a little above math.pi."""


def angle_within_turn(msg: Message) -> str | None:
    if abs(msg.angle_rad) > math.pi + FLOAT32_SLACK:
        return f"out-of-range angle_rad {msg.angle_rad:.3f}: outside [-pi, pi]"
    if msg.max_speed_rad_s < 0:
        return f"out-of-range max_speed_rad_s {msg.max_speed_rad_s}: negative"
    return None


def torque_non_negative(msg: Message) -> str | None:
    return (None if msg.torque_limit_nm >= 0
            else f"out-of-range torque_limit_nm {msg.torque_limit_nm}: negative")


def truth_finite(msg: Message) -> str | None:
    for p in msg.plates:
        if not all(math.isfinite(v) for v in (p.px, p.py, p.pz, p.qw, p.qx, p.qy, p.qz)):
            return f"non-finite plate {p.module_id}/{p.face} pose: the pose is not finite"
    for j in msg.joints:
        if not all(math.isfinite(v) for v in (j.angle_rad, j.velocity_rad_s, j.torque_nm)):
            return f"non-finite joint {j.module_id} in the truth"
    return None


def slot_consistent(msg: Message) -> str | None:
    if msg.n_slots == 0 or msg.slot_us == 0 or msg.slot >= msg.n_slots:
        return f"inconsistent slot {msg.slot} of {msg.n_slots}, {msg.slot_us} us long"
    return None


IR_DETECTORS = (2, 4)    # G2's two receivers, G3's four detectors (modules/ir.py)
IR_EMITTERS = 4


def ir_set_consistent(msg: Message) -> str | None:
    if msg.n_detectors not in IR_DETECTORS:
        return f"out-of-range n_detectors {msg.n_detectors} (one of {IR_DETECTORS})"
    if len(msg.values) != IR_EMITTERS * msg.n_detectors:
        return (f"inconsistent sample set: {len(msg.values)} values for {IR_EMITTERS} emitters x "
                f"{msg.n_detectors} detectors")
    return None


def latch_action(msg: Message) -> str | None:
    if msg.action not in (pb.LATCH_ACTION_OPEN, pb.LATCH_ACTION_CLOSE):
        return f"out-of-range action {msg.action} (open or close)"
    return None


def senses_sane(msg: Message) -> str | None:
    if msg.period_ns == 0:
        return "out-of-range period_ns 0"
    modules = [sense.module for sense in msg.senses]
    if len(set(modules)) != len(modules):
        twice = next(m for m in modules if modules.count(m) > 1)
        return f"conflicting senses: two parts for module {twice}"
    return None


def sense_part_sane(sense: Message) -> str | None:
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
