"""Reading telemetry fields defensively and formatting them: shared by the rich view and the plain status line.

Telemetry comes from another process (maybe another version of it), so any part may be missing, null or of the
wrong type. Every reader here returns None instead of raising, and every formatter prints a placeholder for None,
so a view never crashes on a message that decoded but is not what it expected.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

MISSING = "--"


def field(message: Any, *path: str) -> Any:
    """The value at `path` inside nested dicts, or None when any step is missing or not a dict."""
    value = message
    for part in path:
        if not isinstance(value, Mapping):
            return None
        value = value.get(part)
    return value


def number(message: Any, *path: str) -> float | None:
    """A finite number at `path` (bools are not numbers here), else None."""
    return as_number(field(message, *path))


def as_number(value: Any) -> float | None:
    """`value` as a finite float, or None when it is not a finite int/float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def vector(message: Any, *path: str, length: int = 3) -> list[float | None] | None:
    """A list of `length` numbers at `path` (entries that are not numbers become None); None if not a list."""
    value = field(message, *path)
    if not isinstance(value, Sequence) or isinstance(value, (str, bytes)):
        return None
    items = [as_number(v) for v in list(value)[:length]]
    return items + [None] * (length - len(items))


def text(message: Any, *path: str) -> str | None:
    """A string at `path` (numbers are shown as they are), else None."""
    value = field(message, *path)
    if isinstance(value, str):
        return value
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return str(value)
    return None


def flag(message: Any, *path: str) -> bool | None:
    """A boolean at `path`, else None."""
    value = field(message, *path)
    return value if isinstance(value, bool) else None


def fmt(value: float | None, spec: str = ".2f", unit: str = "", missing: str = MISSING) -> str:
    """`value` formatted with `spec` and `unit` appended, or `missing` when it is None."""
    if value is None:
        return missing
    return f"{value:{spec}}{unit}"


def fmt_vector(values: Sequence[float | None] | None, spec: str = "+.2f", sep: str = " ") -> str:
    """Each component formatted with `spec` (placeholders for missing ones)."""
    if values is None:
        return sep.join([MISSING] * 3)
    return sep.join(fmt(v, spec) for v in values)


def fmt_age(seconds: float) -> str:
    """A short duration for "waited"/"stale" notices: 0.4 s, 12 s, 3 min 5 s."""
    if seconds < 10:
        return f"{seconds:.1f} s"
    if seconds < 120:
        return f"{seconds:.0f} s"
    minutes, rest = divmod(int(seconds), 60)
    return f"{minutes} min {rest} s"


def rejected_total(message: Any) -> int | None:
    """Sum of the bridge's rejected-command counters (by reason), or None when absent."""
    rejected = field(message, "link", "bridge", "rejected")
    if not isinstance(rejected, Mapping):
        return None
    return int(sum(v for v in (as_number(x) for x in rejected.values()) if v is not None))


def rejected_reasons(message: Any, limit: int = 3) -> str:
    """The largest non-zero rejection reasons, "stale:3 disarmed:1", or "" when there are none."""
    rejected = field(message, "link", "bridge", "rejected")
    if not isinstance(rejected, Mapping):
        return ""
    counts = [(str(k), int(v)) for k, v in ((k, as_number(x)) for k, x in rejected.items()) if v]
    counts.sort(key=lambda kv: (-kv[1], kv[0]))
    return " ".join(f"{k}:{n}" for k, n in counts[:limit])
