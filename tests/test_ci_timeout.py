"""The suite's per-test timeout (pyproject.toml, pytest-timeout): a hung test fails, the run goes on.

A real pytest in a subprocess, with the project's own configuration, runs a test that hangs and
one that passes; the ini value is lowered on the command line (``-o timeout=…``) so the case
takes seconds, not the 300 s the suite allows.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

HANGS_THEN_PASSES = """
import time
import pytest

def test_hangs():
    time.sleep(600)

@pytest.mark.timeout(30)
def test_after_the_hang():
    time.sleep(3)  # longer than the lowered ini value: its own marker allows it
"""


def test_the_suite_sets_a_timeout(pytestconfig):
    assert float(pytestconfig.getini("timeout")) == 300.0


def test_a_hung_test_fails_and_the_run_continues(tmp_path):
    (tmp_path / "test_hang.py").write_text(HANGS_THEN_PASSES)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-c",
                          str(REPO / "pyproject.toml"), "--rootdir", str(tmp_path), "-o", "timeout=2",
                          str(tmp_path / "test_hang.py")], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 1, out.stdout + out.stderr
    assert "Timeout" in out.stdout and "1 failed, 1 passed" in out.stdout, out.stdout[-2000:]
