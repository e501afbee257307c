"""Issue 13 item 7 over real HTTP: the API's status=running count drops when a calibrate is SIGKILLed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import httpx

RUN_WORKER = str(Path(__file__).resolve().parents[1] / "storage" / "_run_worker.py")


def test_running_count_is_true_after_a_kill(tmp_path, template):
    from tests.services.conftest import REPO, LiveServer, copy_seed

    seed = copy_seed(template, tmp_path / "home")
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    worker = subprocess.Popen([sys.executable, RUN_WORKER, str(seed.home), "create", "AUV-01"], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run_id = worker.stdout.readline().strip()
    assert run_id.startswith("run_"), worker.communicate(timeout=30)[1]
    srv = LiveServer(seed.home)
    try:
        with httpx.Client(base_url=srv.url, timeout=30, headers=seed.auth("engineer")) as http:
            running = http.get("/v1/calibrations", params={"status": "running"}).json()
            assert running["count"] == 1 and running["data"][0]["run_id"] == run_id
            os.kill(worker.pid, signal.SIGKILL)
            worker.wait(timeout=30)
            running = http.get("/v1/calibrations", params={"status": "running"}).json()
            assert running["count"] == 0 and running["data"] == []
            run = http.get(f"/v1/calibrations/{run_id}").json()
            assert run["status"] == "failed" and run["error"].startswith("abandoned: its process")
            assert http.get("/v1/calibrations", params={"status": "failed"}).json()["count"] == 1
    finally:
        srv.stop()
        if worker.poll() is None:
            worker.kill()
        worker.stdout.close()
        worker.stderr.close()
