"""Parse and check a payload of a catalogued topic: what every receiver does before taking it.

:func:`decode` checks the size, that it parses, the schema version, enums the
schema defines, the topic's own check and every number; a frame's parts are
checked by the receiver that takes one (:func:`check_part`), or all at once
(:func:`decode_whole`, for the recorder).
"""

from __future__ import annotations

from google.protobuf.message import DecodeError, Message

from bus.catalogue import SCHEMA_VERSION, Topic
from bus.checks import all_finite, defined_enums
from bus.errors import MalformedMessage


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
