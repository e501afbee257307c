"""scripts/mutation.py's own rules: what it skips as equivalent and which lines it mutates."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("mutation_script", REPO / "scripts" / "mutation.py")
mutation = importlib.util.module_from_spec(_spec)
sys.modules["mutation_script"] = mutation  # its dataclasses look their module up by name
_spec.loader.exec_module(mutation)

SOURCE = '''from __future__ import annotations


def f(a: int | None, *, b: str = "x") -> list[int]:
    c: dict | None = None
    return [a or 0]
'''


def test_annotations_are_found_and_code_is_not():
    spans = mutation.annotation_spans(SOURCE)
    inside = lambda line, col: any(s <= (line, col) < e for s, e in spans)  # noqa: E731
    line = SOURCE.splitlines()[3]
    assert inside(4, line.index("int | None") + 4)  # the | of a parameter's annotation
    assert inside(4, line.index("list[int]"))  # the return annotation
    assert inside(5, SOURCE.splitlines()[4].index("dict"))  # a variable's annotation
    assert not inside(4, line.index('"x"'))  # a default value is code
    assert not inside(6, SOURCE.splitlines()[5].index("or"))


def test_every_target_names_functions_that_exist_and_tests_that_exist():
    for target in mutation.TARGETS:
        spans = target.line_spans(REPO)
        assert len(spans) == len(target.functions)
        for test in target.tests:
            assert (REPO / test).is_file(), (target.name, test)
        config = mutation._config(target, "python", REPO)
        assert f'module-path = "{target.module}"' in config and "exclude-operators" in config
        assert ("line-filter" in config) == bool(target.functions)
