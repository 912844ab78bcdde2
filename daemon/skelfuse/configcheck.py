"""What every part of the config loader shares: the problem list and small checks."""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import Any, TypeGuard

from skelfuse.jsonin import quote


class Problems:
    """Every mistake of one file, collected before anything is raised."""

    def __init__(self) -> None:
        self.items: list[str] = []

    def add(self, key: str, expected: str, got: Any) -> None:
        self.items.append(f"{key}: expected {expected}, got {quote(got)}")

    def unknown(self, prefix: str, table: dict[str, Any], known: set[str]) -> None:
        for k in table:
            if k not in known:
                near = difflib.get_close_matches(k, sorted(known), n=1)
                hint = f" (did you mean {near[0]!r}?)" if near else ""
                self.items.append(f"{prefix}{k}: unknown key{hint}")

    def table(self, key: str, raw: Any) -> dict[str, Any]:
        """``raw`` if it is a table, else a problem and an empty table."""
        if isinstance(raw, dict):
            return raw
        self.add(key, "a table", raw)
        return {}

    def number(
        self,
        key: str,
        raw: Any,
        default: float,
        lo: float = -math.inf,
        hi: float = math.inf,
        what: str = "a number",
    ) -> float:
        """A finite number in [lo, hi], else a problem and ``default``."""
        if raw is None:
            return default
        if not is_number(raw) or not lo <= raw <= hi:
            self.add(key, what, raw)
            return default
        return float(raw)


def is_number(v: Any) -> TypeGuard[int | float]:
    """A finite int or float (not a bool); an integer too large for a float is not one."""
    if not isinstance(v, int | float) or isinstance(v, bool):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def resolve(raw: str, base: Path | None) -> Path:
    """A path from the config: relative ones resolve from the config file's folder."""
    p = Path(raw)
    return base / p if not p.is_absolute() and base is not None else p
