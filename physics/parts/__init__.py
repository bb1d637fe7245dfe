"""The parts' datasheet: what a real module's firmware may know too.

Geometry (rigid transforms, how two plates mate, the 6-D offsets), each
generation's figures (:mod:`physics.parts.datasheet`) and the nominal IR
model of perfect parts. Pure numpy; imports nothing else of the project, so
the world (``physics``), the robot (``modules``, ``coordinator``) and the
operator (``deploy``) all build on it, and robot code may import it without
importing the simulated world (``tests/test_no_ground_truth.py``).
"""
