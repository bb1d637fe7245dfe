"""The module process: the firmware-like loop of one PolyBot segment.

Firmware (:mod:`modules.firmware`) talks to its hardware only through the
small interface in :mod:`modules.hardware`; :mod:`modules.emulated`
implements that interface over the hardware plane, and a port to a real board
would implement it over real drivers.
"""
