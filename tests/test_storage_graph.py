"""The modules of hydrocli.storage import each other without a circle, only the face
(``hydrocli/storage/__init__.py``) defers imports, no module of the store imports the face,
and the package outside the store uses only the face."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import ROOT

PKG = ROOT / "hydrocli"
STORAGE = PKG / "storage"
#: the store's modules that must not import numpy, h5py or yaml (``hydroservo list``)
LIGHT = {"names", "folders", "index", "__init__"}


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(imported module, outside any function?) of every import in a file; ``from a import
    b`` counts as ``a.b`` when ``a.b`` is a module of the package."""
    out = []

    def walk(node, in_function: bool):
        for child in ast.iter_child_nodes(node):
            inside = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.Import):
                out.extend((a.name, not in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module:
                for a in child.names:
                    sub = f"{child.module}.{a.name}"
                    is_module = (PKG.parent / (sub.replace(".", "/") + ".py")).is_file()
                    out.append((sub if is_module else child.module, not in_function))
            walk(child, inside)

    walk(ast.parse(path.read_text(encoding="utf-8")), False)
    return out


def graph() -> dict[str, set[str]]:
    """The store's modules (short names) -> the store's modules each imports."""
    out = {}
    for f in STORAGE.glob("*.py"):
        name = f.stem
        out[name] = set()
        for mod, _ in _imports(f):
            if mod == "hydrocli.storage":
                out[name].add("__init__")
            elif mod.startswith("hydrocli.storage."):
                out[name].add(mod.rsplit(".", 1)[1])
    return out


def _cycle(g: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(g.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(g):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_no_circle_and_nothing_imports_the_face():
    g = graph()
    assert {"names", "folders", "index", "lowlevel", "image", "readers", "entries", "writer", "stream",
            "repair", "deferred"} <= set(g)
    assert _cycle(g) is None, _cycle(g)
    assert not [m for m, deps in g.items() if "__init__" in deps and m != "__init__"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]  # (the check can fail)


def test_only_the_face_defers_imports_and_the_light_modules_stay_light():
    for f in STORAGE.glob("*.py"):
        deferred = [m for m, at_top in _imports(f) if not at_top]
        if f.stem == "__init__":
            assert set(deferred) == {f"hydrocli.storage.{m}" for m in ("readers", "entries", "writer", "stream", "lowlevel",
                                                                           "repair", "deferred")}
        else:
            assert deferred == [], (f.stem, deferred)
        if f.stem in LIGHT:
            heavy = [m for m, _ in _imports(f) if m.split(".")[0] in ("numpy", "h5py", "yaml")]
            store = [m for m, _ in _imports(f) if m.startswith("hydrocli.storage.")
                     and m.rsplit(".", 1)[1] not in LIGHT]
            assert heavy == [] and (store == [] or f.stem == "__init__"), (f.stem, heavy, store)


def test_the_package_uses_the_store_through_its_face():
    """Outside hydrocli/storage/, only ``hydrocli.storage`` itself is imported (tests may look
    inside; the store's modules are its own business)."""
    bad = []
    for f in PKG.rglob("*.py"):
        if STORAGE in f.parents:
            continue
        for mod, _ in _imports(f):
            if mod.startswith("hydrocli.storage."):
                bad.append((str(f.relative_to(ROOT)), mod))
    assert bad == []
