"""The ``polybot`` command line, the launchers and the supervisor."""
