"""Issue 26 item 5: the command line is a package of its own, with one lazy import.

The parser names each command's function as ``"services.cli.MODULE:FUNCTION"``; the dispatcher
imports it when the command runs (services/cli/lazy.py). So every name must resolve, no command
module may import Prefect at its top (the flows come through ``load_flows`` after the
preconditions), and no function in the package defers an import of its own.
"""

from __future__ import annotations

import argparse
import ast
import json
import subprocess
import sys
from pathlib import Path

from services.cli import build_parser
from tests.test_function_local_imports import function_local_imports, project_files

REPO = Path(__file__).resolve().parents[2]

#: Function-local imports the issue allows in product code (calibration … vehicle, not tests or bench).
MAX_FUNCTION_LOCAL_IMPORTS = 20
#: Files not counted (none: the fork server is retired, issue 26 item 4).
RETIRING: set[str] = set()


def command_functions(parser: argparse.ArgumentParser) -> dict[str, str]:
    """``magcal SUBCOMMAND`` → the function the parser names for it."""
    found = {}
    for action in parser._actions:  # argparse has no public walk of its sub-commands
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                if sub.get_default("function"):
                    found[name] = sub.get_default("function")
    return found


def test_every_command_names_a_function_of_the_package():
    functions = command_functions(build_parser())
    assert "vehicle-sync" not in functions  # the vehicle client parses its own options (services.cli.main)
    assert len(functions) == 26 and all(f.startswith("services.cli.") and ":" in f for f in functions.values())
    code = ("import json, sys; from services.cli.lazy import load\n"
            "names = json.loads(sys.argv[1])\n"
            "bad = [n for n in names if not callable(load(n))]\n"
            "print(json.dumps({'bad': bad, 'prefect': 'prefect' in sys.modules}))")
    proc = subprocess.run([sys.executable, "-c", code, json.dumps(sorted(set(functions.values())))], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    loaded = json.loads(proc.stdout.splitlines()[-1])
    assert loaded == {"bad": [], "prefect": False}  # every module imported, and none of them loads Prefect


def test_the_package_defers_no_import_of_its_own():
    deferred = [f"{path.relative_to(REPO)}:{node.lineno}" for path in sorted((REPO / "services" / "cli").glob("*.py"))
                for node in function_local_imports(ast.parse(path.read_text(encoding="utf-8")))]
    assert deferred == []


def test_product_code_has_at_most_twenty_function_local_imports():
    counted = {}
    for path in project_files():
        relative = path.relative_to(REPO).as_posix()
        n = len(function_local_imports(ast.parse(path.read_text(encoding="utf-8"))))
        if n and relative not in RETIRING:
            counted[relative] = n
    assert sum(counted.values()) <= MAX_FUNCTION_LOCAL_IMPORTS, counted
