"""Test hosts: network namespaces joined by veth pairs, made and removed by the tests.

The first namespace is the hub (where ``polybot run`` runs); each other one
is a leaf with a veth pair to the hub, on a /24 of its own
(``10.211.<i>.1`` on the hub's side, ``10.211.<i>.2`` on the leaf's). Names
carry the test run's pid, so that runs can go side by side. Nothing here
reaches beyond the namespaces it made.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass, field

SUBNET = "10.211"


class NamespacesUnavailable(Exception):
    """This machine cannot make network namespaces (not root, no `ip`, a sandbox that refuses)."""


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if done.returncode != 0:
        raise NamespacesUnavailable(f"`ip {' '.join(args)}` failed: {done.stderr.strip()}")


@dataclass
class HostNet:
    """``hosts`` namespaces: ``names[0]`` the hub, the others leaves."""

    hosts: int
    tag: str = field(default_factory=lambda: f"pb{os.getpid()}")
    names: list[str] = field(default_factory=list)
    _links: list[str] = field(default_factory=list)

    def address(self, i: int) -> str:
        """Host ``i``'s own address (the hub's towards leaf 1 for i = 0)."""
        return f"{SUBNET}.{max(i, 1)}.{1 if i == 0 else 2}"

    def create(self) -> HostNet:
        if os.geteuid() != 0:
            raise NamespacesUnavailable("network namespaces need root")
        if shutil.which("ip") is None:
            raise NamespacesUnavailable("no `ip` command (iproute2)")
        try:
            for i in range(self.hosts):
                name = f"{self.tag}h{i}"
                _ip("netns", "add", name)
                self.names.append(name)
                _ip("-n", name, "link", "set", "lo", "up")
            hub = self.names[0]
            for i in range(1, self.hosts):
                a, b = f"{self.tag}v{i}a", f"{self.tag}v{i}b"
                _ip("link", "add", a, "type", "veth", "peer", "name", b)
                self._links.append(a)
                _ip("link", "set", a, "netns", hub)
                _ip("link", "set", b, "netns", self.names[i])
                _ip("-n", hub, "addr", "add", f"{SUBNET}.{i}.1/24", "dev", a)
                _ip("-n", self.names[i], "addr", "add", f"{SUBNET}.{i}.2/24", "dev", b)
                _ip("-n", hub, "link", "set", a, "up")
                _ip("-n", self.names[i], "link", "set", b, "up")
        except NamespacesUnavailable:
            self.destroy()
            raise
        return self

    def run_in(self, i: int, argv: list[str]) -> list[str]:
        """``argv`` run inside host ``i``'s namespace (``ip netns exec`` execs it: same pid)."""
        return ["ip", "netns", "exec", self.names[i], *argv]

    def cut(self, i: int) -> None:
        """Pull host ``i``'s cable: its veth pair goes (a host lost without a word)."""
        subprocess.run(["ip", "-n", self.names[0], "link", "del", f"{self.tag}v{i}a"],
                       capture_output=True, timeout=10)

    def link(self, i: int, up: bool) -> None:
        """Take host ``i``'s link down or bring it back (its addresses stay)."""
        _ip("-n", self.names[0], "link", "set", f"{self.tag}v{i}a", "up" if up else "down")

    def destroy(self) -> None:
        """Remove every namespace made (their veth ends go with them); safe to repeat."""
        for name in reversed(self.names):
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)
        self.names.clear()
        for link in self._links:   # an end left in the root namespace by a half-made pair
            subprocess.run(["ip", "link", "del", link], capture_output=True, timeout=10)
        self._links.clear()

    def leftovers(self) -> list[str]:
        """Namespaces of this run's tag that still exist (none after destroy)."""
        done = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10)
        return [line.split()[0] for line in done.stdout.splitlines()
                if line.startswith(self.tag + "h")]
