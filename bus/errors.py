"""The project's exception hierarchy, rooted in one error.

Every error a user can cause says what is wrong and how to fix it in one
line; the command line prints ``str(error)`` and exits with status 2.
"""

from __future__ import annotations


class PolybotError(Exception):
    """Root of every error polybot raises on purpose."""


class ScenarioError(PolybotError):
    """A scenario file is malformed or inconsistent.

    The message names the file, the key and the fix.
    """

    def __init__(self, path: str, key: str, problem: str, fix: str) -> None:
        self.path, self.key, self.problem, self.fix = path, key, problem, fix
        super().__init__(f"{path}: {key}: {problem}; fix: {fix}")

    def __reduce__(self) -> tuple[type, tuple[str, str, str, str]]:
        # Raised in an eval worker, it crosses back to the parent by pickle.
        return type(self), (self.path, self.key, self.problem, self.fix)


class TransportError(PolybotError):
    """A transport could not be opened or used (unknown backend, bad endpoint)."""


class MalformedMessage(PolybotError):
    """A message on a bus could not be decoded or failed validation.

    Receivers count it, log it once per (topic, reason) and drop it.
    """

    def __init__(self, topic: str, reason: str) -> None:
        self.topic, self.reason = topic, reason
        super().__init__(f"{topic}: {reason}")

    def __reduce__(self) -> tuple[type, tuple[str, str]]:
        return type(self), (self.topic, self.reason)


class RunError(PolybotError):
    """A run could not start or was aborted (a child died, a timeout passed)."""


class DiskError(RunError):
    """A run folder could not be written (a full disk, a read-only one, no permission)."""

    def __init__(self, path: object, err: OSError, outcome: str = "") -> None:
        self.path, self.err, self.outcome = path, err, outcome
        super().__init__(f"cannot write {path}: {err.strerror or err}"
                         + (f" ({outcome})" if outcome else "")
                         + "; free some space there or pass another --out")

    def __reduce__(self) -> tuple[type, tuple[object, OSError, str]]:
        return type(self), (self.path, self.err, self.outcome)


class LogError(PolybotError):
    """A log file is missing, unreadable or not an MCAP file."""
