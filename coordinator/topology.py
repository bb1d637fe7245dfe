"""The robot's topology as its modules report it: which face touches which, and how.

Every G3 face tells the coordinator whom it touches (``FaceContact``: its
face, the peer module and face, and the mating orientation k = alpha / 90).
From those reports the coordinator builds the chains its kinematics need,
on the fly, never from a per-scenario description (paper III-A): walk from a
module's plate A through plate B to the next module's plate A, the
connection's twist being the reported orientation.

A report is one-sided; a connection counts once both faces have reported it
consistently (or once one has, for a face whose peer cannot talk).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

Face = tuple[int, int]   # (module id, face: 0 = A, 1 = B)


@dataclass(frozen=True)
class Contact:
    """One face's report: ``face`` touches ``peer`` in mating orientation ``orientation``."""

    face: Face
    peer: Face
    orientation: int


class Topology:
    """Face-to-face connections of one robot, assembled from contact reports."""

    def __init__(self, modules: Iterable[int] = ()) -> None:
        self.modules = set(modules)
        self._reports: dict[Face, Contact] = {}

    def report(self, contact: Contact) -> None:
        """File a face's latest report (a newer one replaces it)."""
        self.modules.update((contact.face[0], contact.peer[0]))
        self._reports[contact.face] = contact

    def forget(self, face: Face) -> None:
        """A face no longer touches anything (released)."""
        self._reports.pop(face, None)

    def join(self, a: Face, b: Face, orientation: int) -> None:
        """Both faces of a connection made by docking (as if each had reported it)."""
        self.report(Contact(a, b, orientation))
        self.report(Contact(b, a, orientation))

    def apply(self, change: Any) -> None:
        """Apply a ``TopologyChange`` (joined or released); a frame (module 0) is not part of it."""
        a, b = (change.module_a, change.face_a), (change.module_b, change.face_b)
        if not change.module_b:
            return
        if change.joined:
            self.join(a, b, change.orientation)
        else:
            self.forget(a)
            self.forget(b)

    def connections(self, confirmed_only: bool = True) -> list[Contact]:
        """Every connection once, from its lower face; confirmed by both faces if asked."""
        out = []
        for face, c in sorted(self._reports.items()):
            back = self._reports.get(c.peer)
            agreed = back is not None and back.peer == face and back.orientation == c.orientation
            if confirmed_only and not agreed:
                continue
            if agreed and c.peer < face:
                continue   # listed from the other face
            out.append(c)
        return out

    def neighbour(self, face: Face) -> Contact | None:
        for c in self.connections():
            if c.face == face:
                return c
            if c.peer == face:
                return Contact(c.peer, c.face, c.orientation)
        return None

    def chain_from(self, module: int) -> list[tuple[str, int, int]]:
        """The chain that starts at ``module``'s plate A and runs out through plate B.

        Returned as :meth:`coordinator.kinematics.DHChain.from_topology` takes
        it: (kind, module id, alpha of the connection to the previous one).
        """
        chain = [("segment", module, 0)]
        seen = {module}
        current = module
        while True:
            nxt = self.neighbour((current, 1))
            if nxt is None or nxt.peer[1] != 0 or nxt.peer[0] in seen:
                return chain
            current = nxt.peer[0]
            seen.add(current)
            chain.append(("segment", current, nxt.orientation * 90))

    def components(self) -> list[set[int]]:
        """Groups of modules joined by confirmed connections."""
        parent = {m: m for m in self.modules}

        def root(m: int) -> int:
            while parent[m] != m:
                parent[m] = parent[parent[m]]
                m = parent[m]
            return m

        for c in self.connections():
            parent[root(c.face[0])] = root(c.peer[0])
        groups: dict[int, set[int]] = {}
        for m in self.modules:
            groups.setdefault(root(m), set()).add(m)
        return sorted(groups.values(), key=min)

    def would_split(self, face: Face) -> bool:
        """Would releasing ``face``'s connection split the robot into two components?"""
        before = len(self.components())
        c = self.neighbour(face)
        if c is None:
            return False
        trial = Topology(self.modules)
        trial._reports = {f: r for f, r in self._reports.items() if f not in (c.face, c.peer)}
        return len(trial.components()) > before
