"""Code shape: no function in ``src/armsearch`` is longer than :data:`MAX_FUNCTION_LINES` lines (issue 13)."""

from __future__ import annotations

import ast
from pathlib import Path

#: The longest a function (its decorators excluded, its docstring and nested functions included) may be.
MAX_FUNCTION_LINES = 80

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "armsearch"


def long_functions(root: Path, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """``file:line name length`` of every function or method under ``root`` longer than ``limit`` lines."""
    found = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                if length > limit:
                    found.append(f"{path.relative_to(root.parent)}:{node.lineno} {node.name} {length}")
    return found


def test_no_function_is_longer_than_the_limit() -> None:
    too_long = long_functions(PACKAGE)
    assert not too_long, (f"{len(too_long)} functions longer than {MAX_FUNCTION_LINES} lines; split them into "
                          "named steps:\n" + "\n".join(too_long))


def test_the_check_finds_a_long_function(tmp_path: Path) -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    (tmp_path / "long.py").write_text(f"def short():\n    pass\n\n\ndef long():\n{body}\n", encoding="utf-8")
    assert long_functions(tmp_path) == [f"{tmp_path.name}/long.py:5 long {MAX_FUNCTION_LINES + 1}"]
