"""The package's import graph: no circles, layers that only look down, imports at the top.

The graph is read from the source (``ast``: every ``import`` of a hydrocli module, at module and at
function level), so the check needs nothing installed and sees imports that never run in a test.
The layers, lowest first, are those of docs/ARCHITECTURE.md; a module may import its own package
and any lower layer, never a higher one.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "hydrocli"

#: lowest first; the packages of one layer do not import each other
LAYERS = (
    ("core",),
    ("model",),
    ("backends",),
    ("config",),
    ("judge", "storage"),
    ("run",),
    ("analysis", "sweep", "rig"),
    ("commission",),
    ("cli", "api"),
    ("launch",),
    ("__main__",),
)

#: modules whose imports of hydrocli sit inside functions, because start-up time needs it
#: (``hydroservo --help``, ``list`` and ``show`` must not load numpy, numba, h5py or pydantic)
DEFERRED = {
    # the CLI: each command imports what its body needs (typer builds every command at start-up)
    "hydrocli.cli", "hydrocli.cli.runs", "hydrocli.cli.sweep", "hydrocli.cli.analysis", "hydrocli.rig.cli",
    "hydrocli.cli.commission",
    # the store's face: the numpy/h5py modules behind it load on first use (PEP 562), so that
    # `list` and `show` read the index with the standard library alone
    "hydrocli.storage",
    # what `plot` loads imports no config (pydantic, numba) nor scipy: tests/test_plot_speed.py
    "hydrocli.analysis.identify", "hydrocli.analysis.compare", "hydrocli.analysis.runs",
    # the process entry: the signal handlers go in before the CLI is imported
    "hydrocli.launch",
    # the Dask executor: Dask is an optional extra, and its worker plugin (which subclasses one of
    # Dask's) loads with it, only when a sweep runs on Dask (about 0.4 s of imports otherwise)
    "hydrocli.sweep.executors",
}


@functools.cache
def _modules() -> dict[str, Path]:
    out = {}
    for f in PACKAGE.rglob("*.py"):
        parts = f.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = f
    return out


@functools.cache  # (read once for all the tests below; none changes what it returns)
def _graph():
    mods = _modules()

    def resolve(n: str) -> str | None:
        while n and n not in mods:
            n = n.rpartition(".")[0]
        return n or None

    edges: dict[str, set[str]] = {}
    deferred: dict[str, list[int]] = {}
    for name, f in mods.items():
        tree = ast.parse(f.read_text(), str(f))
        pkg = name if f.name == "__init__.py" else name.rpartition(".")[0]
        top_level = {id(n) for n in tree.body}
        for parent in ast.walk(tree):  # imports under `if` / `try` at module level are top level too
            if isinstance(parent, (ast.If, ast.Try)) and id(parent) in top_level:
                top_level |= {id(n) for n in ast.walk(parent)}
        out: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    p = pkg.split(".")
                    base = ".".join(p[:len(p) - node.level + 1] + ([base] if base else []))
                # ``from pkg import sub`` imports the submodule; ``from mod import name`` the module
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            else:
                continue
            hits = {resolve(t) for t in targets if t.split(".")[0] == "hydrocli"} - {None, name}
            if hits and id(node) not in top_level:
                deferred.setdefault(name, []).append(node.lineno)
            out |= hits
        edges[name] = out
    return edges, deferred


def _package(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else "hydrocli"


def _layer(pkg: str) -> int:
    for i, group in enumerate(LAYERS):
        if pkg in group:
            return i
    raise AssertionError(f"package hydrocli.{pkg} is in no layer of tests/test_architecture.py")


def test_every_package_has_a_layer():
    for mod in _modules():
        if mod != "hydrocli":
            _layer(_package(mod))


def test_layers_only_look_down():
    edges, _ = _graph()
    up = []
    for a, targets in edges.items():
        for b in targets:
            if b == "hydrocli":  # the package's own __init__ (version, kernel cache): below everything
                continue
            pa, pb = _package(a), _package(b)
            if pa == "hydrocli":
                assert pb == "core", f"hydrocli/__init__ imports {b}: only hydrocli.core may be imported there"
                continue
            if pa != pb and _layer(pb) >= _layer(pa):
                up.append(f"{a} -> {b}")
    assert not up, "imports that do not look down:\n  " + "\n  ".join(sorted(up))


def test_no_import_circles():
    edges, _ = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    circles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    assert not circles, f"import circles: {circles}"


def test_imports_at_the_top_except_where_start_up_needs_them():
    _, deferred = _graph()
    extra = {m: lines for m, lines in deferred.items() if m not in DEFERRED}
    assert not extra, ("hydrocli imports inside functions (move them to the top of the module, or add "
                       f"the module to DEFERRED with the start-up time that needs it): {extra}")
