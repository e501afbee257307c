"""Function-local imports only where they keep a heavy package out of a read-only command
(issue 14, item 8), and each says why: a comment on the import's own line, or on the line above
it (or above the run of import lines it belongs to).

An import inside a ``def`` hides the real import graph from import-linter and from the reader,
so every one left must be a decision with its reason written beside it (``# Prefect loads in
~2 s: only the flow commands import it``). ``# noqa`` alone is not a reason. Imports under
``if TYPE_CHECKING:`` are for type checkers only and are not counted.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("calibration", "config", "storage", "pipelines", "services", "reports", "vehicle")
_NOQA = re.compile(r"noqa(:\s*[A-Z]+[0-9]+(,\s*[A-Z]+[0-9]+)*)?", re.IGNORECASE)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def function_local_imports(tree: ast.AST) -> list[ast.stmt]:
    """Every ``import``/``from … import`` inside a function body, outside ``if TYPE_CHECKING:``."""
    found: list[ast.stmt] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                for stmt in child.orelse:
                    visit_one(stmt, in_function)
                continue
            visit_one(child, in_function)

    def visit_one(child: ast.AST, in_function: bool) -> None:
        if in_function and isinstance(child, (ast.Import, ast.ImportFrom)):
            found.append(child)
        visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

    visit(tree, False)
    return found


def _comments_by_line(source: str) -> dict[int, str]:
    """Line number → the text of the comment on that line, without ``#`` and ``noqa`` directives."""
    comments = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            text = _NOQA.sub("", tok.string.lstrip("#")).strip(" ()")
            comments[tok.start[0]] = text
    return comments


def uncommented_local_imports(path: Path) -> list[str]:
    """``file:line: statement`` for each function-local import with no reason beside it."""
    source = path.read_text(encoding="utf-8")
    comments = _comments_by_line(source)
    lines = source.splitlines()
    missing = []
    for node in function_local_imports(ast.parse(source, str(path))):
        own = [comments.get(n, "") for n in range(node.lineno, node.end_lineno + 1)]
        first = node.lineno - 1  # one comment may head a run of imports: look above the run
        while first >= 1 and lines[first - 1].strip().startswith(("import ", "from ")):
            first -= 1
        reason_above = first >= 1 and lines[first - 1].strip().startswith("#") and comments.get(first, "")
        if not any(own) and not reason_above:
            missing.append(f"{path.relative_to(REPO)}:{node.lineno}: {ast.unparse(node)}")
    return missing


def project_files() -> list[Path]:
    return [path for package in PACKAGES for path in sorted((REPO / package).rglob("*.py"))]


def test_every_function_local_import_says_why():
    missing = [line for path in project_files() for line in uncommented_local_imports(path)]
    assert missing == [], ("function-local imports without a reason (move them to the module's top, or say on the "
                           "line above which heavy import they keep out of which command):\n" + "\n".join(missing))


def test_the_rule_sees_an_uncommented_import(tmp_path):
    module = REPO / "tests" / "_local_import_probe.py"
    source = ("import os\n\n\ndef f():\n    from json import dumps\n    return dumps\n\n\n"
              "def g():\n    # pyarrow loads in ~0.4 s: only the export needs it\n    import csv\n\n\n"
              "def h():\n    import re  # noqa: F401\n\n\n"
              "def k():\n    import string  # stdlib, but shadowed below\n\n\n"
              "def m():\n    # prefect loads in ~2 s\n    import os.path\n    import shutil\n    x = 1\n    import glob\n")
    module.write_text(source, encoding="utf-8")
    try:
        missing = uncommented_local_imports(module)
    finally:
        module.unlink()
    assert [m.split(": ", 1)[1] for m in missing] == ["from json import dumps", "import re", "import glob"]


def test_type_checking_imports_are_not_counted():
    tree = ast.parse("def f():\n    if TYPE_CHECKING:\n        import json\n    else:\n        import re\n")
    assert [ast.unparse(n) for n in function_local_imports(tree)] == ["import re"]
