"""House rule (issue 27): no function in `tqc_jax/` is over 50 lines, counted from its `def` (decorators left
out) to its last line, docstring included, as `ast` sees it. Nested functions count on their own and inside
the function that holds them."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "tqc_jax"
LIMIT = 50


def long_functions(root: Path = PACKAGE, limit: int = LIMIT) -> dict:
    """{"relative/path.py::name": lines} of every function of every module under `root` over `limit` lines."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > limit:
                    out[f"{path.relative_to(root).as_posix()}::{node.name}"] = lines
    return out


def test_no_function_over_50_lines():
    found = long_functions()
    assert not found, f"functions over {LIMIT} lines: {found}"


def test_the_counter_counts_lines_from_def_to_end(tmp_path):
    # a 3-line function, a 51-line one (def + 50 body lines) and a nested 52-line one (def + 51 lines)
    body = "".join(f"    x{i} = {i}\n" for i in range(50))
    nested = "def outer():\n    def inner():\n" + "".join(f"        y{i} = {i}\n" for i in range(50)) + "    return inner\n"
    (tmp_path / "m.py").write_text("def short():\n    a = 1\n    return a\n\n\ndef long():\n" + body + "\n\n" + nested)
    assert long_functions(tmp_path) == {"m.py::long": 51, "m.py::outer": 53, "m.py::inner": 51}
