"""Compare trees of results (dicts, lists, numbers, strings) where floats may differ by rounding only.

For results computed again from a committed fixture or received from another process: the same arithmetic on another
CPU may take other SIMD paths (AVX-512 or AVX2 kernels of sin, exp, a reduction) and differ in the last bits, so
floats are compared within a stated tolerance, everything else (keys, counts, strings, integers) exactly.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any


def differences(got: Any, expected: Any, *, rel: float, abs_: float, path: str = "") -> list[str]:
    """Every place where `got` and `expected` differ: floats by more than abs_ + rel * |expected|, others at all."""
    if isinstance(expected, float) or isinstance(got, float):
        if not isinstance(got, (int, float)) or not isinstance(expected, (int, float)) or isinstance(got, bool):
            return [f"{path}: {got!r} != {expected!r}"]
        if math.isnan(expected) and math.isnan(got):
            return []
        if got == expected or abs(got - expected) <= abs_ + rel * abs(expected):
            return []
        return [f"{path}: {got!r} != {expected!r} (differs by {abs(got - expected):.3g})"]
    if isinstance(expected, Mapping) and isinstance(got, Mapping):
        if set(got) != set(expected):
            return [f"{path}: keys {sorted(map(str, got))} != {sorted(map(str, expected))}"]
        return [d for key in expected for d in differences(got[key], expected[key], rel=rel, abs_=abs_, path=f"{path}.{key}")]
    if isinstance(expected, Sequence) and not isinstance(expected, str) and isinstance(got, Sequence) and not isinstance(got, str):
        if len(got) != len(expected):
            return [f"{path}: {len(got)} elements != {len(expected)}"]
        return [d for i, (g, e) in enumerate(zip(got, expected)) for d in differences(g, e, rel=rel, abs_=abs_, path=f"{path}[{i}]")]
    return [] if got == expected else [f"{path}: {got!r} != {expected!r}"]
