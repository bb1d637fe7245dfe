"""The transport abstraction, the message catalogue and the recorder.

Components talk through :class:`bus.node.Node`, which sits on a
:class:`bus.transport.Transport` backend chosen by name (``local``, ``zenoh``).
"""

from bus.errors import MalformedMessage, PolybotError, TransportError
from bus.transport import Transport, open_transport, registered_backends

__all__ = [
    "MalformedMessage",
    "PolybotError",
    "Transport",
    "TransportError",
    "open_transport",
    "registered_backends",
]
