"""The layout's contract: packages form layers, lower layers never import higher ones, and no module imports itself
back through others (no import cycles), counting every import statement (also those inside functions and under
TYPE_CHECKING: a lazy import is still a dependency).

The layers, lowest first, are documented in docs/architecture.md; this test is their definition.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("groundstation", "firmware_bridge")

# Lowest first. A module belongs to the first layer with a prefix that names it (or a package above it).
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("shared contract (runs on the Pi too)", ("firmware_bridge.shared",)),
    ("the bridge on the Pi", ("firmware_bridge",)),
    ("domain core", ("groundstation.config", "groundstation.records", "groundstation.rotations", "groundstation.model",
                     "groundstation.fleet",
                     "groundstation.trajectory", "groundstation.estimator", "groundstation.safety",
                     "groundstation.metrics", "groundstation.impairment", "groundstation.security", "groundstation.router",
                     "groundstation.__init__")),
    ("controllers, NatNet, real-time infrastructure", ("groundstation.control", "groundstation.natnet",
                                                        "groundstation.realtime")),
    ("flight logs", ("groundstation.logs",)),
    ("emulator", ("groundstation.emulator",)),
    ("flight", ("groundstation.flight",)),
    ("offline analysis", ("groundstation.analysis",)),
    ("lab doctor", ("groundstation.doctor",)),
    ("live views", ("groundstation.dashboard", "groundstation.foxglove")),
    ("command line", ("groundstation.commands", "groundstation.cli", "groundstation.__main__")),
]


def module_files() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            out[".".join(parts)] = path
    return out


def imported_modules(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """Project modules that `name` imports anywhere in its source."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def resolve(module: str) -> str | None:
        while module and module not in known and f"{module}.__init__" not in known:
            module = module.rpartition(".")[0]
        if not module:
            return None
        return module if module in known else f"{module}.__init__"

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            # `from pkg import sub` imports the submodule when there is one
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known or f"{base}.{alias.name}.__init__" in known
                       else base for alias in node.names]
        else:
            continue
        for target in targets:
            if target.split(".")[0] in PACKAGES:
                resolved = resolve(target)
                if resolved is not None and resolved != name:
                    found.add(resolved)
    return found


def layer_of(module: str) -> int:
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if module == prefix or module.startswith(prefix + "."):
                return index
    raise AssertionError(f"{module} belongs to no layer: add it to LAYERS (and to docs/architecture.md)")


def graph() -> dict[str, set[str]]:
    known = module_files()
    return {name: imported_modules(name, path, known) for name, path in known.items()}


def test_every_module_has_a_layer():
    for module in module_files():
        layer_of(module)


def test_lower_layers_never_import_higher_ones():
    violations = []
    for module, imports in sorted(graph().items()):
        mine = layer_of(module)
        for target in sorted(imports):
            theirs = layer_of(target)
            if theirs > mine:
                violations.append(f"{module} ({LAYERS[mine][0]}) imports {target} ({LAYERS[theirs][0]})")
    assert not violations, "\n".join(violations)


def test_no_import_cycles():
    g = graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(g):
        if v not in index:
            visit(v)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_layer_rules_catch_a_violation(tmp_path):
    """The checker itself: a module that imports upwards and a pair that import each other are both reported."""
    known = {"groundstation.model": tmp_path / "model.py", "groundstation.flight.flight": tmp_path / "flight.py"}
    known["groundstation.model"].write_text("def f():\n    from groundstation.flight.flight import Flight\n")
    known["groundstation.flight.flight"].write_text("from groundstation import model\n")
    up = imported_modules("groundstation.model", known["groundstation.model"], known)
    assert up == {"groundstation.flight.flight"}
    assert layer_of("groundstation.flight.flight") > layer_of("groundstation.model")
    down = imported_modules("groundstation.flight.flight", known["groundstation.flight.flight"], known)
    assert down == {"groundstation.model"}


def test_at_most_twelve_modules_at_the_root_of_groundstation():
    root = sorted(p.name for p in (REPO / "groundstation").glob("*.py"))
    assert len(root) <= 12, root
