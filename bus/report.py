"""What one process's receivers dropped and missed, and the run's total of them.

Each process of a run writes a :class:`BusReport` when it exits (``--bus-report``);
the launcher gathers them into ``summary.json``'s ``bus`` with
:func:`bus_summary`: drops by topic and reason, by reason alone, messages lost
(sequence numbers that never arrived) and copies (numbers not above the last),
per process, and which processes left no report (killed before they could).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from bus.node import Node

SUFFIX = ".bus.json"


@dataclass
class BusReport:
    """One process's counts: ``dropped`` by ``"topic reason"``, ``lost`` and
    ``out_of_order`` by topic."""

    process: str
    dropped: dict[str, int] = field(default_factory=dict)
    lost: dict[str, int] = field(default_factory=dict)
    out_of_order: dict[str, int] = field(default_factory=dict)

    @classmethod
    def of(cls, node: Node, extra: Mapping[tuple[str, str], int] | None = None) -> BusReport:
        """``node``'s counts, with ``extra`` drops (a CAN controller's) added."""
        dropped = Counter(node.dropped)
        dropped.update(extra or {})
        return cls(node.name, {f"{t} {kind}": n for (t, kind), n in sorted(dropped.items())},
                   dict(sorted(node.lost.items())), dict(sorted(node.out_of_order.items())))

    def write(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(asdict(self), indent=1) + "\n")

    @classmethod
    def read(cls, path: Path) -> BusReport | None:
        """The report at ``path``, or None if it is missing or cut short (a killed process)."""
        try:
            raw = json.loads(path.read_text())
            return cls(str(raw["process"]), *({str(k): int(v) for k, v in raw[name].items()}
                                              for name in ("dropped", "lost", "out_of_order")))
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return None


def report_path(logs: Path, name: str) -> Path:
    """Where process ``name`` (e.g. ``module-3``) leaves its report in a run's ``logs/``."""
    return logs / f"{name}{SUFFIX}"


def bus_summary(reports: Iterable[BusReport], unreported: Iterable[str] = ()) -> dict[str, Any]:
    """``summary.json``'s ``bus``: every process's counts and their totals."""
    reports = list(reports)
    dropped: Counter[str] = Counter()
    by_reason: Counter[str] = Counter()
    lost: Counter[str] = Counter()
    copies: Counter[str] = Counter()
    for r in reports:
        dropped.update(r.dropped)
        for what, n in r.dropped.items():
            by_reason[what.split(" ", 1)[-1]] += n
        lost.update(r.lost)
        copies.update(r.out_of_order)
    return {"dropped": dict(sorted(dropped.items())), "by_reason": dict(sorted(by_reason.items())),
            "lost": dict(sorted(lost.items())), "out_of_order": dict(sorted(copies.items())),
            "processes": {r.process: {"dropped": r.dropped, "lost": r.lost,
                                      "out_of_order": r.out_of_order} for r in reports},
            "unreported": sorted(unreported)}
