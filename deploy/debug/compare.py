"""Field-by-field comparison of two protobuf messages: the first field that differs."""

from __future__ import annotations

from dataclasses import dataclass

from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message

WALL_CLOCK_FIELDS = frozenset({"wall_time_s", "real_time_factor"})
"""SimStatus fields measured on the wall clock: they differ between any two runs."""


@dataclass(frozen=True)
class FieldDiff:
    """``path`` (e.g. ``pulses[3].on_local_ns``), the recorded and the new value as text."""

    path: str
    recorded: str
    new: str


def _text(value: object) -> str:
    if isinstance(value, Message):
        return "{" + " ".join(str(value).split()) + "}"
    if isinstance(value, float):
        return repr(value)
    return repr(value)


def _enum_text(field: FieldDescriptor, value: object) -> str:
    if field.type == FieldDescriptor.TYPE_ENUM and isinstance(value, int):
        named = field.enum_type.values_by_number.get(value)
        if named is not None:
            return named.name
    return _text(value)


def first_difference(recorded: Message, new: Message, ignore: frozenset[str] = frozenset(),
                     prefix: str = "") -> FieldDiff | None:
    """The first field (in declaration order) whose values differ, or None if none does.

    ``ignore`` names fields (at any depth) left out of the comparison.
    """
    for field in recorded.DESCRIPTOR.fields:
        if field.name in ignore:
            continue
        path = f"{prefix}{field.name}"
        a, b = getattr(recorded, field.name), getattr(new, field.name)
        if field.is_repeated:
            for i, (x, y) in enumerate(zip(a, b)):
                d = _compare_value(field, x, y, f"{path}[{i}]", ignore)
                if d is not None:
                    return d
            if len(a) != len(b):
                return FieldDiff(f"{path} (length)", str(len(a)), str(len(b)))
            continue
        d = _compare_value(field, a, b, path, ignore)
        if d is not None:
            return d
    return None


def _compare_value(field: FieldDescriptor, a: object, b: object, path: str,
                   ignore: frozenset[str]) -> FieldDiff | None:
    if field.type == FieldDescriptor.TYPE_MESSAGE:
        assert isinstance(a, Message) and isinstance(b, Message)
        return first_difference(a, b, ignore, path + ".")
    if a != b:
        return FieldDiff(path, _enum_text(field, a), _enum_text(field, b))
    return None
