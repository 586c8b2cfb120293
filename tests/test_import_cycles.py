"""No import circles between the package's modules or between its packages, function-level
imports included.

Circles hide easily behind imports inside functions, which work until the day a module is
imported in another order. This reads every module of the installed tree (``vopdata/``,
``collectors/``, ``models/``) with ``ast`` and fails on any circle, naming it, at two levels:
between modules, and between packages (``vopdata.io``, ``vopdata.models``, ...; a top-level
module such as ``vopdata.schema`` is its own), where an import of ``vopdata.x.y`` anywhere in
package ``a`` is a tie ``a -> vopdata.x``: two packages that import each other, even through
different modules, are one circle (``vopdata.models`` <-> ``vopdata.export`` was one). Imports
under ``if TYPE_CHECKING:`` run only for type checkers and do not count, except in a lazy
package face (:mod:`vopdata.lazy`), which runs them on first use.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# Installed package -> folder in the checkout (pyproject.toml's package-dir).
ROOTS = {"vopdata": "vopdata", "vopdata.collectors": "collectors", "vopdata.models": "models"}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg, folder in ROOTS.items():
        for path in sorted((REPO / folder).rglob("*.py")):
            parts = list(path.relative_to(REPO / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join([pkg, *parts])] = path
    return mods


def _type_checking_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    if any(isinstance(n, ast.Name) and n.id == "lazy_face" for n in ast.walk(tree)):
        return lines  # a lazy face: its TYPE_CHECKING imports run when a name is first read
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            t = node.test
            name = (
                t.id if isinstance(t, ast.Name) else t.attr if isinstance(t, ast.Attribute) else ""
            )
            if name == "TYPE_CHECKING":
                for child in node.body:
                    lines.update(range(child.lineno, (child.end_lineno or child.lineno) + 1))
    return lines


def _targets(module: str, is_pkg: bool, node: ast.AST, mods: dict[str, Path]) -> set[str]:
    """The project modules an import statement executes (the named module or package)."""
    names: list[str] = []
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:  # relative import: resolve against this module's package
            parts = module.split(".") if is_pkg else module.split(".")[:-1]
            parts = parts[: len(parts) - (node.level - 1)]
            base = ".".join(parts + ([base] if base else []))
        for a in node.names:
            sub = f"{base}.{a.name}"
            names.append(sub if sub in mods else base)  # a submodule, else the package itself
    out = set()
    for name in names:
        while name and name not in mods and "." in name:
            name = name.rsplit(".", 1)[0]
        if name in mods and name != module:
            out.add(name)
    return out


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports anywhere in its body."""
    mods = _modules()
    graph = {}
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        skip = _type_checking_lines(tree)
        deps: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom) and node.lineno not in skip:
                deps |= _targets(mod, path.name == "__init__.py", node, mods)
        graph[mod] = deps
    return graph


def package_of(module: str) -> str:
    """``vopdata.io.shard`` -> ``vopdata.io``; a top-level module (``vopdata.schema``) is one."""
    return ".".join(module.split(".")[:2])


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """package -> the other packages that any of its modules imports (anywhere in its body)."""
    out: dict[str, set[str]] = {}
    for mod, deps in graph.items():
        a = package_of(mod)
        out.setdefault(a, set()).update(package_of(d) for d in deps if package_of(d) != a)
    return out


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One circle per strongly connected component of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    comps: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    cycles = []
    for comp in comps:  # walk one concrete circle inside the component, to name it
        members, start = set(comp), min(comp)
        path, seen, v = [start], {start}, start
        while True:
            v = min(w for w in graph[v] if w in members)
            if v in seen:
                cycles.append(path[path.index(v) :] + [v])
                break
            path.append(v)
            seen.add(v)
    return cycles


def test_the_package_has_no_import_circle():
    graph = import_graph()
    assert len(graph) > 60, "the walk found too few modules; is ROOTS right?"
    cycles = find_cycles(graph)
    assert not cycles, "import circles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_no_two_packages_import_each_other():
    packages = package_graph(import_graph())
    assert {"vopdata.io", "vopdata.models", "vopdata.export", "vopdata.collectors"} <= set(packages)
    cycles = find_cycles(packages)
    assert not cycles, "package circles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_package_ties_join_different_modules():
    # models.runtime -> export.core and export.core -> models.vopnet: no circle between the
    # modules, one between the packages (the tie this check was added for).
    graph = {
        "vopdata.models.runtime": {"vopdata.export.core"},
        "vopdata.models.vopnet": set(),
        "vopdata.export.core": {"vopdata.models.vopnet", "vopdata.schema"},
        "vopdata.schema": set(),
    }
    assert find_cycles(graph) == []
    assert package_graph(graph)["vopdata.export"] == {"vopdata.models", "vopdata.schema"}
    assert find_cycles(package_graph(graph)) == [
        ["vopdata.export", "vopdata.models", "vopdata.export"]
    ]


def test_a_lazy_face_counts_its_type_checking_imports():
    face = ast.parse(
        "from typing import TYPE_CHECKING\n"
        "__getattr__, __dir__ = lazy_face(__name__, __file__)\n"
        "if TYPE_CHECKING:\n    from vopdata.y import f\n"
    )
    assert _type_checking_lines(face) == set()
    plain = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import vopdata.y\n")
    assert _type_checking_lines(plain) == {3}


def test_the_check_finds_a_circle_and_names_it():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert find_cycles(graph) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []


def test_function_level_and_relative_imports_count(tmp_path):
    mods = {"vopdata.x": Path("x.py"), "vopdata.y": Path("y.py"), "vopdata": Path("i.py")}
    tree = ast.parse("def f():\n    from vopdata import y\n    from . import y as z\n")
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            found |= _targets("vopdata.x", False, node, mods)
    assert found == {"vopdata.y"}
