"""No function of the project's packages runs past MAX_LINES: a reader keeps the thread of one that fits a
screen; a longer one is split into named phases."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("harness", "controller", "plant_sim", "fr3_bridge")
MAX_LINES = 80  # from the def line to the last line of the body, decorators and docstring included


def long_functions(root: Path = ROOT, limit: int = MAX_LINES) -> list[str]:
    out = []
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                    n = node.end_lineno - first + 1
                    if n > limit:
                        out.append(f"{path.relative_to(root)}:{node.lineno} {node.name}: {n} lines")
    return out


def test_no_function_is_longer_than_the_limit():
    assert not long_functions(), "split into named phases:\n" + "\n".join(long_functions())


def test_the_measure_sees_a_long_function(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    (tmp_path / "harness").mkdir()
    (tmp_path / "harness" / "long.py").write_text(f"@staticmethod\ndef long():\n{body}\n")
    (tmp_path / "harness" / "short.py").write_text("def short():\n    return 1\n")
    for pkg in PACKAGES[1:]:
        (tmp_path / pkg).mkdir()
    assert long_functions(tmp_path) == [f"harness/long.py:2 long: {MAX_LINES + 2} lines"]
