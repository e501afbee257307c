"""``magcal --help``, a command's ``--help``, ``config`` and ``vehicle-sync --help`` never import
Prefect, and ``--help`` not the store either (issue 14, item 8: local imports only where they keep
these fast). Each runs in a fresh interpreter and looks at ``sys.modules`` afterwards."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def modules_after(argv: list[str], home: Path) -> tuple[int, set[str]]:
    code = ("import sys\nfrom services.cli import main\ntry:\n    rc = main(sys.argv[1:])\nexcept SystemExit as e:\n"
            "    rc = e.code\nprint('MODULES', ' '.join(m for m in ('prefect', 'storage', 'matplotlib', 'duckdb') "
            "if m in sys.modules)); print('RC', rc)")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_API", "MAGCAL_"))}
    env["MAGCAL_HOME"] = str(home)
    proc = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, env=env, cwd=REPO,
                          timeout=120)
    lines = dict(line.split(" ", 1) if " " in line else (line, "") for line in proc.stdout.splitlines()
                 if line.startswith(("MODULES", "RC")))
    return int(lines["RC"] or 0), set(lines["MODULES"].split())


@pytest.mark.parametrize("argv", [["--help"], ["calibrate", "--help"], ["vehicle-sync", "--help"]])
def test_help_imports_neither_prefect_nor_the_store(tmp_path, argv):
    rc, modules = modules_after(argv, tmp_path)
    assert rc == 0 and modules == set(), modules


def test_config_does_not_import_prefect(tmp_path):
    rc, modules = modules_after(["config"], tmp_path)
    assert rc == 0 and "prefect" not in modules and "matplotlib" not in modules, modules
