"""Issue 25 item 5: a run and its version never contradict each other, whenever the process dies.

A worker runs the publication decision exactly as the flow's task does
(:meth:`fleet.calibration_run.CalibrationRun.decide_and_store`) and is SIGKILLed at each step boundary (the crash
hooks of storage/_faults.py). The next process to open the store finds either no version and a
failed run (calibrate again), or the version and its run succeeded with that version linked —
and a repeated calibration on the same inputs finds that version instead of making another.
Before the fix, the kill after the version's commit left it published with its run 'failed'
("start the calibration again").
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from storage_helpers import document
from storage.store import Store

WORKER = str(Path(__file__).with_name("_worker.py"))
RUN_WORKER = str(Path(__file__).with_name("_run_worker.py"))
INPUT_KEY = "inputs-of-the-first-calibration"


def _kill_at(home: Path, hook: str, env: dict) -> str:
    """Run the publication decision until ``hook``, SIGKILL it there; return the run's id."""
    proc = subprocess.Popen([sys.executable, WORKER, "store_new_version", str(home), "AUV-01", INPUT_KEY],
                            env=dict(env, MAGCAL_TEST_HOOK=hook), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    marker = home / f".hook-{hook}"
    deadline = time.monotonic() + 60
    while not marker.exists():
        if proc.poll() is not None:
            raise AssertionError(f"worker ended before the hook: {proc.communicate()[1][-2000:]}")
        assert time.monotonic() < deadline, "worker never reached the hook"
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    marker.unlink()
    return json.loads(out.splitlines()[0])["run_id"]


def _run_to_the_end(home: Path, env: dict) -> dict:
    out = subprocess.run([sys.executable, WORKER, "store_new_version", str(home), "AUV-01", INPUT_KEY], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("hook, version_stored", [("run_step_after_commit", False),
                                                   ("publish_before_commit", False),
                                                   ("publish_after_commit", True)])
def test_a_kill_at_every_step_boundary_leaves_run_and_version_agreeing(tmp_path, subprocess_env, hook,
                                                                       version_stored):
    home = tmp_path / "home"
    Store.open(home)
    run_id = _kill_at(home, hook, subprocess_env)

    store = Store.open(home)  # the next process: recovery on open ends the abandoned run
    run = store.runs.get(run_id)
    versions = store.versions.list("AUV-01")
    if version_stored:
        assert [v["version"] for v in versions] == [1]
        assert run["status"] == "succeeded" and run["version"] == 1 and not run["error"]
        assert store.versions.latest_published("AUV-01")["version"] == 1
    else:
        assert versions == []
        assert run["status"] == "failed" and run["version"] is None
        assert "start the calibration again" in run["error"]

    # Calibrating the same inputs again: the stored version is found, never a duplicate.
    again = _run_to_the_end(home, subprocess_env)
    assert again["version"] == 1 and again["status"] == "published"
    assert again["reused"] is version_stored
    store = Store.open(home)
    assert store.versions.find_by_input_key("AUV-01", INPUT_KEY)["version"] == 1
    assert store.sql("SELECT count(*) AS n FROM coefficient_versions").column("n")[0].as_py() == 1
    if not version_stored:
        assert store.runs.get(again["run_id"])["version"] == 1


def test_a_run_abandoned_after_its_version_was_stored_is_completed_from_the_catalog(tmp_path, subprocess_env):
    """A catalog written before version and run were one transaction: the version committed, the
    run's process killed before it finished the run."""
    home = tmp_path / "home"
    Store.open(home)
    proc = subprocess.Popen([sys.executable, RUN_WORKER, str(home), "create", "AUV-01"], env=subprocess_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        run_id = proc.stdout.readline().strip()
        assert run_id.startswith("run_"), proc.stderr.read()
        # The worker holds no connection between calls: this process stores the run's version.
        Store.open(home).versions.add("AUV-01", document(quality={"gates": [
            {"name": "swing_residual", "passed": True, "code": "swing_residual", "message": "0.4 deg"}]}),
            status="published", run_id=run_id, input_key=INPUT_KEY)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)

    store = Store.open(home)  # recovery on open ends the abandoned run
    run = store.runs.get(run_id)
    assert run["status"] == "succeeded"
    assert run["version"] == 1
    assert not run["error"]
    assert [g["name"] for g in run["gates"]] == ["swing_residual"]
    assert store.versions.latest_published("AUV-01")["version"] == 1
