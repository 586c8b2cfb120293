"""Optional extras: the one rule for verbs whose dependencies may not be installed.

A verb module (``vopdata/<stage>/cli.py``, a collector's ``cli.py``) registers its parser
without importing its heavy dependencies; it names the optional modules its verb cannot run
without in ``REQUIRES`` (a tuple of top-level module names, empty if absent).
:func:`register_verbs` offers a verb only if those are installed (looked up with
``importlib.util.find_spec``, which imports nothing), and also skips a verb module whose own
import fails on a missing optional module. A missing optional module that a verb meets while it
runs (a flag's extra, such as ``--png`` needing OpenCV) is one line naming the ``pip install``
(:func:`missing_extra_message`, used by ``vopdata/cli.py``'s ``main``).
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Iterable

__all__ = ["EXTRAS", "missing", "missing_extra_message", "register_verbs"]

# Optional top-level module -> the pyproject extra that installs it.
EXTRAS = {
    "torch": "train",
    "mujoco": "sim",
    "rerun": "viz",
    "cv2": "viz",
    "ray": "ray",
    "gymnasium": "policy",
    "trimesh": "mesh",
    "shapely": "mesh",
    "fsspec": "s3",
    "s3fs": "s3",
    "gcsfs": "gcs",
}


def missing(modules: Iterable[str]) -> tuple[str, ...]:
    """The modules of ``modules`` that are not installed (none is imported to find out)."""
    return tuple(m for m in modules if importlib.util.find_spec(m) is None)


def missing_extra_message(exc: ModuleNotFoundError) -> str | None:
    """One line for a missing optional module, or None when ``exc`` is not about one."""
    top = (exc.name or "").partition(".")[0]
    if top not in EXTRAS:
        return None
    return f"this needs the optional module {top}: pip install 'vopdata[{EXTRAS[top]}]'"


def register_verbs(subparsers, modules: Iterable[str]) -> None:
    """Call ``register(subparsers)`` of each verb module whose ``REQUIRES`` are installed.

    Args:
        subparsers: the ``add_subparsers()`` action the verbs join.
        modules: importable names of verb modules, in ``--help`` order.
    """
    for name in modules:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            # A verb module left out of this install, or one that itself imports an optional
            # extra: not offered without it.
            left_out = exc.name is not None and (name + ".").startswith(exc.name + ".")
            if not left_out and missing_extra_message(exc) is None:
                raise
            continue
        if not missing(getattr(module, "REQUIRES", ())):
            module.register(subparsers)
