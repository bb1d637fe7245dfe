"""The robot bus on CAN: identifier layout, frame codec, bit timing, DBC, lockstep.

Only the robot bus (``polybot/<robot>/bus/...``) goes on CAN; the hardware
plane, sim control, ground truth and liveliness stay on Zenoh or ``local``
(``bus.can.routing``). Everything here is generated from the catalogue's
:class:`~bus.catalogue.CanLayout` s, so a catalogue change needs only
``polybot can dbc`` to regenerate the checked-in ``polybot.dbc``.
"""
