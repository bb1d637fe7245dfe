"""Typed access to one table of a scenario file, with errors that name the key and the fix."""

from __future__ import annotations

import math
from typing import Any

from bus.errors import ScenarioError


class TableReader:
    """Typed access to one TOML table with errors that name the key and the fix."""

    def __init__(self, path: str, table: dict[str, Any], where: str, allowed: set[str]) -> None:
        self.path, self.table, self.where = path, table, where
        for key in table:
            if key not in allowed:
                raise self.error(key, f"unknown key {key!r}",
                                 f"remove it or use one of: {', '.join(sorted(allowed))}")

    def error(self, key: str, problem: str, fix: str) -> ScenarioError:
        return ScenarioError(self.path, f"{self.where}{key}", problem, fix)

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = ..., fix: str = "") -> Any:
        if key not in self.table:
            if default is ...:
                raise self.error(key, "missing", fix or f"add `{key} = ...`")
            return default
        value = self.table[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if isinstance(value, bool) and bool not in kinds:
            value_ok = False
        else:
            value_ok = isinstance(value, kinds)
        if not value_ok:
            names = " or ".join(k.__name__ for k in kinds)
            article = "an" if names[0] in "aeiou" else "a"
            raise self.error(key, f"expected {names}, got {type(value).__name__} {value!r}",
                             fix or f"write `{key}` as {article} {names}")
        return value

    def number(self, key: str, default: Any = ..., *, positive: bool = False) -> float:
        value = float(self.get(key, (int, float), default))
        if not math.isfinite(value):
            raise self.error(key, f"{value} is not a finite number", "write a finite number")
        if positive and value <= 0:
            raise self.error(key, f"must be positive, got {value:g}", "write a value above 0")
        return value

    def vector(self, key: str, default: Any = ...) -> tuple[float, float, float]:
        value = self.get(key, list, default)
        if len(value) != 3 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                      and math.isfinite(v) for v in value):
            raise self.error(key, f"expected 3 finite numbers, got {value!r}",
                             "write e.g. [0, 0, 0]")
        return (float(value[0]), float(value[1]), float(value[2]))
