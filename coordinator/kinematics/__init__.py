"""The robot's kinematic model, built on the fly from its topology, and inverse kinematics.

:mod:`~coordinator.kinematics.dh` is the chain model (DH parameters, FK, the
analytic Jacobian, reversed and joined chains), :mod:`~coordinator.kinematics.residuals`
what Newton's method minimises, :mod:`~coordinator.kinematics.ik` the solver,
:mod:`~coordinator.kinematics.feasibility` whether a goal can be reached before
anything moves (reach, joint limits, the robot's own body, the drives' load).
The names most callers need are here.
"""

from coordinator.kinematics.dh import ChainLink, DHChain, DHParam, Face
from coordinator.kinematics.ik import IKOptions, IKResult, solve_ik, solve_loop

__all__ = ["ChainLink", "DHChain", "DHParam", "Face", "IKOptions", "IKResult", "solve_ik",
           "solve_loop"]
