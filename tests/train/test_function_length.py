"""The trainer stays readable: no function or method in ``vopdata/train/`` is over 80 lines.

The length is the function's source span (``def`` line to its last line, docstring and
decorators included), read with ``ast``.
"""

from __future__ import annotations

import ast
from pathlib import Path

TRAIN = Path(__file__).resolve().parents[2] / "vopdata" / "train"
LIMIT = 80


def function_lengths() -> list[tuple[int, str]]:
    """(lines, "file:line name") of every function in vopdata/train/*.py, longest first."""
    out = []
    for path in sorted(TRAIN.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                out.append((node.end_lineno - first + 1, f"{path.name}:{node.lineno} {node.name}"))
    return sorted(out, reverse=True)


def test_no_function_in_the_trainer_is_over_80_lines():
    lengths = function_lengths()
    assert len(lengths) > 50  # the walk found the trainer's functions
    too_long = [f"{where}: {n} lines" for n, where in lengths if n > LIMIT]
    assert not too_long, "split these:\n" + "\n".join(too_long)


if __name__ == "__main__":
    for n, where in function_lengths()[:5]:
        print(n, where)
