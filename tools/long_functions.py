"""List the functions longer than a limit (60 lines by default) in groundstation/ and firmware_bridge/.

    python -m tools.long_functions [--limit 60] [ROOT ...]

A function's length runs from its `def` line (its first decorator, if any) to its last line, nested functions
included (they are part of what a reader must hold at once). Exit status 0; tests/unit/test_long_functions.py holds
the list to the few that have a reason.
"""

from __future__ import annotations

import argparse
import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("groundstation", "firmware_bridge")
LIMIT = 60


@dataclass(frozen=True)
class LongFunction:
    path: str  # relative to the repository: groundstation/flight/flight.py
    name: str  # qualified within the module: Flight.run, main.<locals>.serve -> main.serve
    line: int
    lines: int

    @property
    def key(self) -> str:
        return f"{self.path}::{self.name}"


def _functions(tree: ast.AST, prefix: str = "") -> Iterator[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield f"{prefix}{node.name}", node
            yield from _functions(node, f"{prefix}{node.name}.")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, f"{prefix}{node.name}.")


def long_functions(roots: list[Path] | None = None, limit: int = LIMIT) -> list[LongFunction]:
    """Every function over `limit` lines below `roots` (default: the two packages), longest first."""
    found = []
    for root in roots or [REPO / p for p in PACKAGES]:
        for path in sorted(root.rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            for name, node in _functions(tree):
                first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                length = (node.end_lineno or node.lineno) - first + 1
                if length > limit:
                    relative = path.resolve().relative_to(REPO) if path.resolve().is_relative_to(REPO) else path
                    found.append(LongFunction(str(relative), name, first, length))
    return sorted(found, key=lambda f: (-f.lines, f.key))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit", type=int, default=LIMIT, help=f"longest allowed, in lines (default {LIMIT})")
    ap.add_argument("roots", nargs="*", type=Path, help="folders to read (default: groundstation firmware_bridge)")
    args = ap.parse_args(argv)
    found = long_functions(args.roots or None, args.limit)
    for f in found:
        print(f"{f.lines:4d}  {f.path}:{f.line}  {f.name}")
    print(f"{len(found)} functions over {args.limit} lines")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
