"""The coordinator role, run inside the elected module.

It gathers the robot's joint states from the robot bus and sends motion
commands, each carrying the coordinator's epoch. :mod:`coordinator.election`
picks the module; :mod:`coordinator.tasks` holds what it can be asked to do.
"""
