"""No function over 80 lines in motionkit/ or trainer/ (issue 14, item 8), counted from the ``def`` line through
the last line of the body (decorators not counted; nested functions count on their own and within their parent).

Run as a script it lists them: ``.venv/bin/python tests/test_function_length.py [MAX_LINES]``.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 80


def long_functions(max_lines: int = MAX_LINES) -> list[tuple[str, int, str, int]]:
    """``(file, def line, qualified name, lines)`` of every function in motionkit/ and trainer/ longer than
    ``max_lines``, longest first."""
    out = []
    for pkg in ("motionkit", "trainer"):
        for f in sorted((ROOT / pkg).rglob("*.py")):
            out += _long_in(ast.parse(f.read_text()), str(f.relative_to(ROOT)), max_lines)
    return sorted(out, key=lambda r: -r[3])


def _long_in(tree: ast.AST, path: str, max_lines: int) -> list[tuple[str, int, str, int]]:
    """The functions of one module longer than ``max_lines``, named ``Class.method`` / ``outer.inner``."""
    out = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            name = prefix
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = f"{prefix}{child.name}."
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = child.end_lineno - child.lineno + 1
                if n > max_lines:
                    out.append((path, child.lineno, name[:-1], n))
            visit(child, name)

    visit(tree, "")
    return out


def test_no_function_over_80_lines():
    long = long_functions()
    assert not long, "functions over 80 lines (split them along their seams):\n" + "\n".join(
        f"  {f}:{line} {name}: {n} lines" for f, line, name, n in long)


def test_the_count_runs_from_def_to_the_last_body_line():
    src = "@decorator\ndef f(\n    a,\n):\n    x = 1\n\n    return x\n\n\nclass C:\n    def g(self):\n        pass\n"
    assert _long_in(ast.parse(src), "m.py", 5) == [("m.py", 2, "f", 6)]
    assert _long_in(ast.parse(src), "m.py", 6) == []
    assert [r[2] for r in _long_in(ast.parse(src), "m.py", 0)] == ["f", "C.g"]


if __name__ == "__main__":
    rows = long_functions(int(sys.argv[1]) if len(sys.argv) > 1 else MAX_LINES)
    for f, line, name, n in rows:
        print(f"{f}:{line} {name} {n}")
    print(f"{len(rows)} functions over {sys.argv[1] if len(sys.argv) > 1 else MAX_LINES} lines")
