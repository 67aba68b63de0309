"""The architecture of docs/architecture.md, checked on the source: layers, no import cycle, room sizes.

Every module of ``gta_core/`` and ``app/`` is parsed (``ast``, nothing is imported), and every import in it,
at module level or inside a function, becomes an edge to the project module it names.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The layers, bottom first. A module may import its own layer and the layers below it, never one above.
LAYERS: tuple[tuple[str, ...], ...] = (
    (
        "errors",
        "io",
        "scene",
        "photos",
        "parsing",
        "support_plane",
        "recordings",
        "bagwrite",
        "capture",
        "gta_core",
    ),  # ``gta_core`` is the package root (__init__.py)
    ("features", "grounding", "synth"),
    ("correspondence",),
    ("skills", "evaluation"),
    ("robot",),
    ("bench",),
    ("app",),
)
RANK = {name: i for i, names in enumerate(LAYERS) for name in names}

#: Longest Python file in gta_core/ and app/ (lines) and longest class (lines).
MAX_FILE_LINES = 700
MAX_CLASS_LINES = 300

#: Files still being split on other branches when this test landed (issue 12, parts 1 to 3). Remove an entry
#: as soon as its split lands, so the limits hold everywhere; an entry that no longer exceeds fails the test.
OVERSIZE_ALLOWED: dict[str, str] = {}


def _modules() -> dict[str, Path]:
    mods: dict[str, Path] = {}
    for base in ("gta_core", "app"):
        for p in sorted((ROOT / base).rglob("*.py")):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = p
    return mods


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The project module ``name`` refers to (itself, or the package holding the imported attribute)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str, path: Path) -> dict[str, int]:
    """``{imported project module: first line}`` of every import statement in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: dict[str, int] = {}
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join(parts + ([base] if base else []))
            # ``from pkg import sub`` names the submodule when there is one, else an attribute of ``pkg``.
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        for name in names:
            target = _resolve(name)
            if target is not None and target != module:
                out.setdefault(target, node.lineno)
    return out


GRAPH: dict[str, dict[str, int]] = {m: _imports(m, p) for m, p in MODULES.items()}


def layer_of(module: str) -> str:
    """``app`` for anything under app/, else the first name below ``gta_core`` (``gta_core`` for the root)."""
    parts = module.split(".")
    if parts[0] == "app":
        return "app"
    return parts[1] if len(parts) > 1 else "gta_core"


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def test_every_module_belongs_to_a_layer() -> None:
    unknown = sorted({layer_of(m) for m in MODULES} - set(RANK))
    assert not unknown, f"modules outside every layer (add them to LAYERS and docs/architecture.md): {unknown}"


def test_no_module_imports_a_layer_above_it() -> None:
    upward = []
    for module, targets in GRAPH.items():
        here = RANK.get(layer_of(module), len(LAYERS))
        for target, line in targets.items():
            if RANK.get(layer_of(target), -1) > here:
                upward.append(
                    f"{_rel(MODULES[module])}:{line}: {module} ({layer_of(module)}) imports {target} "
                    f"({layer_of(target)}, a layer above)"
                )
    assert not upward, "imports running upward:\n" + "\n".join(upward)


def _cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(graph[root]))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(graph.get(w, {}))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        found.append(sorted(comp))
    return found


def test_no_import_cycle() -> None:
    cycles = _cycles(GRAPH)
    assert not cycles, "import cycles (each line: modules that import one another):\n" + "\n".join(
        " <-> ".join(c) for c in cycles
    )


def test_cycle_finder_finds_a_cycle() -> None:
    graph = {"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}, "d": {"a": 1}, "e": {}}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b": 1}, "b": {}}) == []


def test_layer_rules_see_lazy_and_relative_imports(tmp_path: Path) -> None:
    # A function-level import counts as much as a module-level one.
    src = "def f():\n    from app.cli import main\n"
    p = tmp_path / "x.py"
    p.write_text(src)
    assert "app.cli" in _imports("gta_core.scene", p)
    assert layer_of("gta_core.features.sd") == "features" and layer_of("app.web.server") == "app"


def _class_lengths(path: Path) -> list[tuple[str, int]]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return [(n.name, (n.end_lineno or n.lineno) - n.lineno + 1) for n in ast.walk(tree) if isinstance(n, ast.ClassDef)]


def _oversize(path: Path) -> list[str]:
    rel = _rel(path)
    lines = len(path.read_text(encoding="utf-8").splitlines())
    out = [f"{rel}: {lines} lines (> {MAX_FILE_LINES})"] if lines > MAX_FILE_LINES else []
    out += [
        f"{rel}: class {name} has {n} lines (> {MAX_CLASS_LINES})"
        for name, n in _class_lengths(path)
        if n > MAX_CLASS_LINES
    ]
    return out


def test_rooms_stay_small() -> None:
    big = [line for path in MODULES.values() if _rel(path) not in OVERSIZE_ALLOWED for line in _oversize(path)]
    assert not big, "split these (one idea per room):\n" + "\n".join(big)


def test_oversize_allow_list_is_still_needed() -> None:
    stale = []
    for rel in OVERSIZE_ALLOWED:
        path = ROOT / rel
        if not path.exists():
            stale.append(f"{rel} (gone)")
            continue
        if not _oversize(path):
            stale.append(f"{rel} (within the limits now)")
    assert not stale, f"these files are small now; remove them from OVERSIZE_ALLOWED: {stale}"
