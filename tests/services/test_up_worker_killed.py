"""A worker killed mid-run (SIGKILL, a real ``magcal up``): the caller following the submitted run
ends with a clear error, not a wait without end, and the run is failed in the store.

The worker stops inside the run's first step, right after it is recorded (the test hook
``run_step_after_commit`` of storage/_faults.py: it writes the worker's pid and sleeps), so the
kill lands mid-run every time. The caller is ``magcal calibrate`` in a process of its own, as a
user runs it while ``up`` runs: submitted to up's worker and following the run in the store.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from service_helpers import MAGCAL, REPO, up_running
from storage.store import Store

pytestmark = pytest.mark.timeout(900)

HOOK = "run_step_after_commit"

def test_a_worker_killed_mid_run_ends_the_follower_with_a_clear_error(tmp_path, trial_files):
    store = Store.open(tmp_path / "home")
    for kind in ("calibration", "out_and_back", "validation"):
        store.trials.ingest_file(trial_files["files"][kind], vehicle_id="AUV-01", kind=kind, source_name=f"{kind}.csv")
    home = store.home
    marker = home / f".hook-{HOOK}"
    up_log = tmp_path / "up.log"
    with up_running(home, up_log, extra_env={"MAGCAL_TEST_HOOK": HOOK, "MAGCAL_TEST_HOOK_SLEEP": "600"}) as (
            up, info, _):
        env = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_API", "MAGCAL_TEST_HOOK"))}
        env.update(MAGCAL_HOME=str(home))  # no PREFECT_API_URL: the command finds up as a user's does
        command = [str(MAGCAL)] if MAGCAL.exists() else [sys.executable, "-m", "services.cli"]
        with open(tmp_path / "caller.out", "w") as out, open(tmp_path / "caller.err", "w") as err:
            caller = subprocess.Popen(command + ["calibrate", "--vehicle", "AUV-01", "--tolerance-nt", "20"], cwd=REPO,
                                      env=env, stdout=out, stderr=err, text=True)
        try:
            deadline = time.monotonic() + 600
            while not (marker.exists() and marker.read_text().strip().isdigit()):  # the pid, once written
                assert caller.poll() is None, (tmp_path / "caller.err").read_text()
                assert time.monotonic() < deadline, up_log.read_text()[-3000:]
                time.sleep(0.5)
            pid = int(marker.read_text())
            # The flow runs in the worker's own process (warm: a thread of it), not in a new one.
            assert pid == info["children"]["worker"]["pid"]
            os.kill(pid, signal.SIGKILL)
            caller.wait(timeout=300)
        finally:
            if caller.poll() is None:
                caller.kill()
                caller.wait()
        # up noticed: it stopped the other parts and exits 1, naming the worker.
        assert up.wait(timeout=180) == 1
    out, err = (tmp_path / "caller.out").read_text(), (tmp_path / "caller.err").read_text()
    assert caller.returncode == 2 and out == "", (out, err)
    lines = err.strip().splitlines()
    assert "Traceback" not in err and all(line.startswith("magcal: ") for line in lines), err
    [submitted] = [line for line in lines if line.startswith(f"magcal: submitted calibrate to the worker of {home} ")]
    run_id = submitted.rsplit("following run ", 1)[1]
    assert any(line.startswith("magcal: sphere_fit: ") for line in lines), err  # the step recorded before the kill
    assert lines[-1].startswith(f"magcal: error: run {run_id} failed: abandoned: its process {pid} "), lines[-1]
    assert "start the calibration again" in lines[-1]
    run = Store.open(home).runs.get(run_id)
    assert run["status"] == "failed" and [s["step"] for s in run["steps"]] == ["sphere_fit"], run
    assert "worker exited with code -9" in up_log.read_text()
    assert not Path(home / "up" / "service.json").exists()
