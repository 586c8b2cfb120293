"""Package faces that import their modules on first use, so that ``vopdata --help`` stays fast.

A package's ``__init__.py`` re-exports the names its users import (``from vopdata.io import
list_shards``). Importing every module behind those names at once would make any import of the
package (and of a submodule such as ``vopdata.io.cli``) pay for all of them: the MCAP/zstd
stack behind :mod:`vopdata.io.shard`, numba behind the label kernels, torch behind the models.

A lazy face writes its imports as usual, under ``if TYPE_CHECKING:`` (type checkers and
readers see them as they are), lists them in ``__all__``, and ends with::

    __getattr__, __dir__ = lazy_face(__name__, __file__)

:func:`lazy_face` reads those imports from the file the first time a name is asked for (the
same trick as ``lazy_loader``'s stubs: one list, not two), and the module-level ``__getattr__``
(PEP 562) imports a name's module when the name is first read, then caches the value in the
package's namespace. ``tests/test_cli_imports.py`` checks every face against its ``__all__``.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["face_names", "lazy_face"]


def face_names(package: str, init_file: str | Path) -> dict[str, str]:
    """Exported name -> defining module, from the ``if TYPE_CHECKING:`` imports of a face.

    Args:
        package: the package's ``__name__``.
        init_file: its ``__init__.py``.
    """
    import ast  # here: a face's first use pays for it, not every import of the package

    tree = ast.parse(Path(init_file).read_text(encoding="utf-8"))
    names: dict[str, str] = {}
    for node in tree.body:
        if not (isinstance(node, ast.If) and ast.unparse(node.test).endswith("TYPE_CHECKING")):
            continue
        for stmt in node.body:
            if isinstance(stmt, ast.ImportFrom):
                base = "." * stmt.level + (stmt.module or "")
                module = importlib.util.resolve_name(base, package) if stmt.level else base
                for alias in stmt.names:
                    names[alias.asname or alias.name] = module
    return names


def lazy_face(
    package: str, init_file: str | Path
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for a package whose exports are its ``TYPE_CHECKING`` imports.

    Args:
        package: the package's ``__name__``.
        init_file: its ``__init__.py`` (``__file__``).

    Returns:
        The package's module-level ``__getattr__`` and ``__dir__``.
    """
    table: dict[str, str] = {}

    def names() -> dict[str, str]:
        if not table:
            table.update(face_names(package, init_file))
        return table

    def __getattr__(name: str) -> Any:
        module = names().get(name) if not name.startswith("__") else None
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(sys.modules[package], name, value)  # later reads do not come here
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(names()))

    return __getattr__, __dir__
