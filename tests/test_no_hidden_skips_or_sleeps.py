"""The suite's own rules (issue 27 item 2): no hidden skip, no fixed sleep as synchronisation.

- A test that needs a real component skips through ``tests.real_components.require_component``
  (a failure under CI=true), never a bare ``pytest.skip(...)``.
- A wait for another process or thread is a poll with a deadline: ``time.sleep`` only inside a
  ``while``/``for`` loop. The few sleeps outside one wait out a timer of the code under test
  before a check that nothing happens; each is listed here with why.
"""

from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent

#: (file, function) → why its sleep outside a loop is not a synchronisation.
TIMER_WAITS = {
    ("pipelines/test_inbox_hostile.py", "test_odd_entries_each_get_a_result_and_nothing_jams"):
        "waits out the watcher's settle time so that the next poll would take anything settled",
    ("storage/test_catalog_session.py", "test_another_process_waits_for_a_duckdb_session"):
        "checks that a reader is still blocked by the session's lock 3 s later",
}


def _calls(tree: ast.AST):
    """(call, enclosing function name, inside a loop of that function) for every call."""
    def walk(node, function, in_loop):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield from walk(child, child.name, False)
            elif isinstance(child, ast.Lambda):
                yield from walk(child, function, False)
            else:
                if isinstance(child, ast.Call):
                    yield child, function, in_loop
                yield from walk(child, function, in_loop or isinstance(child, (ast.While, ast.For, ast.AsyncFor)))
    yield from walk(tree, "<module>", False)


def _is(call: ast.Call, module: str, name: str) -> bool:
    f = call.func
    return isinstance(f, ast.Attribute) and f.attr == name and isinstance(f.value, ast.Name) and f.value.id == module


def _scan(root: Path):
    skips, sleeps = [], []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        for call, function, in_loop in _calls(ast.parse(path.read_text(), filename=str(path))):
            if _is(call, "pytest", "skip") and rel != "real_components.py":
                skips.append(f"{rel}:{call.lineno} ({function})")
            if _is(call, "time", "sleep") and not in_loop and (rel, function) not in TIMER_WAITS:
                sleeps.append(f"{rel}:{call.lineno} ({function})")
    return skips, sleeps


def test_no_bare_skip_and_no_sleep_outside_a_poll():
    skips, sleeps = _scan(TESTS)
    assert skips == [], f"skip through tests.real_components.require_component, not pytest.skip: {skips}"
    assert sleeps == [], ("poll with a deadline instead of a fixed sleep (or list a timer wait in TIMER_WAITS): "
                          f"{sleeps}")


def test_the_rule_sees_a_bare_skip_and_a_fixed_sleep(tmp_path):
    (tmp_path / "test_x.py").write_text(
        "import pytest, time\n"
        "def test_a():\n    pytest.skip('no cc')\n"
        "def test_b():\n    time.sleep(3)\n"
        "def test_c():\n    while True:\n        time.sleep(0.1)\n")
    assert _scan(tmp_path) == (["test_x.py:3 (test_a)"], ["test_x.py:5 (test_b)"])


def test_every_listed_timer_wait_exists():
    for (rel, function) in TIMER_WAITS:
        tree = ast.parse((TESTS / rel).read_text())
        assert any(_is(c, "time", "sleep") and f == function for c, f, _ in _calls(tree)), (rel, function)
