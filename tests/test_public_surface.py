"""The public surface: every public module says what it exports, and the package ships typed.

Read from the source (ast), so the optional extras need not be installed. A module is private
when any part of its dotted name starts with ``_`` (``vopdata.labels._kernel``, the numba
kernels); ``__init__`` is the package itself and public.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"vopdata": "vopdata", "vopdata.collectors": "collectors", "vopdata.models": "models"}
# The format and reading contract: every public top-level class and function is exported.
CONTRACT = {"vopdata.schema", "vopdata.records", "vopdata.errors", "vopdata.io.reader",
            "vopdata.io.shard"}  # fmt: skip
# Being edited on other branches while this one landed; the lead adds their __all__ at the merge.


def _modules() -> dict[str, Path]:
    out = {}
    for prefix, folder in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join((prefix, *parts))] = path
    return out


MODULES = _modules()
PUBLIC = sorted(m for m in MODULES if not any(p.startswith("_") for p in m.split(".")))


def _defined(tree: ast.Module) -> set[str]:
    """Names bound at module level: defs, classes, assignments, imports, also inside top-level
    ``if``/``try``/``with`` blocks (not inside functions or classes)."""
    names: set[str] = set()
    todo: list[ast.stmt] = list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.stmt):
                todo.append(child)
            elif isinstance(child, ast.excepthandler):
                todo.extend(child.body)
        for sub in ast.walk(node) if not isinstance(node, (ast.If, ast.Try, ast.With)) else ():
            if isinstance(sub, ast.Name) and isinstance(sub.ctx, ast.Store):
                names.add(sub.id)
    return names


def _top_level_api(tree: ast.Module) -> set[str]:
    return {n.name for n in tree.body
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
            and not n.name.startswith("_")}  # fmt: skip


def _all(tree: ast.Module) -> list[str] | None:
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else (
            [node.target] if isinstance(node, ast.AnnAssign) and node.value else [])  # fmt: skip
        if any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets):
            value = ast.literal_eval(node.value)
            assert isinstance(value, (list, tuple)), "__all__ must be a literal list"
            return list(value)
    return None


def test_the_walk_sees_every_folder():
    assert len(PUBLIC) > 80 and "vopdata.labels._kernel" not in PUBLIC
    assert {"vopdata.collectors.sim.env", "vopdata.models.vopnet", "vopdata.io.shard"} <= set(
        PUBLIC
    )
    assert CONTRACT <= set(PUBLIC)


@pytest.mark.parametrize("name", PUBLIC)
def test_public_module_declares_all(name):
    tree = ast.parse(MODULES[name].read_text())
    exported = _all(tree)
    assert exported is not None, f"{MODULES[name]}: add __all__"
    assert len(set(exported)) == len(exported), f"{MODULES[name]}: __all__ repeats a name"
    missing = set(exported) - _defined(tree)
    if missing and "__getattr__" in _defined(tree):  # lazy exports (PEP 562): resolve them
        module = importlib.import_module(name)
        try:
            missing = {n for n in missing if not hasattr(module, n)}
        except ModuleNotFoundError as e:  # an optional extra the lazy name needs
            pytest.skip(f"{e.name} not installed")
    assert not missing, f"{MODULES[name]}: __all__ names undefined {sorted(missing)}"
    if name in CONTRACT:
        unlisted = _top_level_api(tree) - set(exported)
        assert not unlisted, f"{MODULES[name]}: public but not in __all__ {sorted(unlisted)}"


def test_py_typed_ships():
    assert (ROOT / "vopdata" / "py.typed").is_file()
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "py.typed" in data["package-data"]["vopdata"]
