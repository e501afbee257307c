"""tests/real_components.py: a missing real component skips on a workstation and fails under CI=true.

Each case runs a real pytest in a subprocess on a small test file that needs a component that
is not there, once with ``CI`` unset and once with ``CI=true``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.real_components import require_component, running_in_ci

REPO = Path(__file__).resolve().parents[1]

NEEDS_A_MISSING_PROGRAM = """
import shutil
from tests.real_components import require_component

def test_needs_it():
    require_component("the frobnicator", shutil.which("magcal-no-such-program"), "apt-get install frobnicator")
"""


def _pytest(tmp_path: Path, ci: str | None) -> subprocess.CompletedProcess:
    (tmp_path / "test_needs.py").write_text(NEEDS_A_MISSING_PROGRAM)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    if ci is not None:
        env["CI"] = ci
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "--rootdir",
                           str(tmp_path), str(tmp_path / "test_needs.py")], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)


def test_missing_component_skips_outside_ci(tmp_path):
    out = _pytest(tmp_path, None)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 skipped" in out.stdout and "the frobnicator is not installed: apt-get install frobnicator" in out.stdout


@pytest.mark.parametrize("ci", ["true", "1"])
def test_missing_component_fails_under_ci(tmp_path, ci):
    out = _pytest(tmp_path, ci)
    assert out.returncode == 1, out.stdout + out.stderr
    assert "1 failed" in out.stdout and "skipped" not in out.stdout
    assert "CI=true: the frobnicator is not installed: apt-get install frobnicator" in out.stdout
    # The failure is the message, not a traceback into the helper.
    assert "real_components.py" not in out.stdout and "Traceback" not in out.stdout


def test_ci_values(monkeypatch):
    for value, expected in (("true", True), ("TRUE", True), ("1", True), ("yes", True), ("false", False),
                            ("0", False), ("", False)):
        monkeypatch.setenv("CI", value)
        assert running_in_ci() is expected, value
    monkeypatch.delenv("CI")
    assert running_in_ci() is False


def test_a_present_component_is_returned(monkeypatch):
    monkeypatch.setenv("CI", "true")
    assert require_component("Python", sys.executable, "install Python") == sys.executable
