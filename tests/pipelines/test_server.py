"""The server path: flows against a real ``prefect server start`` on loopback, and a served
deployment that picks up the automatic processing of an ingested trial.

The server gets its own PREFECT_HOME in tmp; the processes that talk to it (``magcal
calibrate``, ``magcal worker``, the uploader calling on_trial_ingested) are subprocesses with
PREFECT_API_URL set, so this test process' harness is not involved.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
PREFECT = REPO / ".venv" / "bin" / "prefect"
MAGCAL = REPO / ".venv" / "bin" / "magcal"

# A Prefect server, a worker and flow runs: its waits add up to more than the suite's 300 s per test.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


@pytest.fixture(scope="module")
def prefect_server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("prefect-server")
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(PREFECT_HOME=str(folder / "prefect-home"), PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1",
               PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="90")
    log = open(folder / "server.log", "wb")
    proc = subprocess.Popen([str(PREFECT), "server", "start", "--host", "127.0.0.1", "--port", str(port)],
                            stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    url = f"http://127.0.0.1:{port}/api"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/health", timeout=2).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        if proc.poll() is not None:
            raise RuntimeError(f"prefect server exited: {(folder / 'server.log').read_text()[-2000:]}")
        time.sleep(0.5)
    else:
        _stop(proc)
        raise RuntimeError("prefect server did not answer /api/health in 90 s")
    client_env = dict(env, PREFECT_API_URL=url, PREFECT_HOME=str(folder / "client-home"))
    yield {"url": url, "env": client_env, "folder": folder}
    _stop(proc)
    log.close()


def _flow_runs(url: str, flow_name: str) -> list[dict]:
    r = httpx.post(f"{url}/flow_runs/filter", json={"flows": {"name": {"any_": [flow_name]}}}, timeout=10)
    r.raise_for_status()
    return r.json()


def test_calibrate_runs_against_the_server(prefect_server, axis_aligned_set, tmp_path):
    _, files = axis_aligned_set
    env = dict(prefect_server["env"], MAGCAL_HOME=str(tmp_path / "home"))
    for kind, path in files.items():
        subprocess.run([str(MAGCAL), "ingest", str(path), "--vehicle", "AUV-11", "--kind", kind], env=env,
                       check=True, capture_output=True, timeout=60)
    proc = subprocess.run([str(MAGCAL), "calibrate", "--vehicle", "AUV-11", "--json"], env=env, capture_output=True,
                          text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(proc.stdout)
    assert doc["status"] == "published" and doc["version"] == 1 and doc["run_id"].startswith("run_")
    runs = [r for r in _flow_runs(prefect_server["url"], "calibrate") if r["name"] == "calibrate-swing-AUV-11"]
    # The run is on that server, not on a temporary one the command started for itself.
    assert len(runs) == 1 and runs[0]["state_type"] == "COMPLETED"


def test_served_deployment_processes_an_ingested_trial(prefect_server, axis_aligned_set, tmp_path):
    _, files = axis_aligned_set
    home = tmp_path / "home"
    env = dict(prefect_server["env"], MAGCAL_HOME=str(home), PREFECT_RUNNER_POLL_FREQUENCY="2")
    worker_log = open(tmp_path / "worker.log", "wb")
    worker = subprocess.Popen([str(MAGCAL), "worker", "--home", str(home)], env=env, stdout=worker_log,
                              stderr=subprocess.STDOUT, start_new_session=True, cwd=REPO)
    try:
        from pipelines.names import deployment_name
        name = f"process_trial/{deployment_name(home)}"
        deadline = time.monotonic() + 90
        while httpx.get(f"{prefect_server['url']}/deployments/name/{name}", timeout=5).status_code != 200:
            assert worker.poll() is None, (tmp_path / "worker.log").read_text()[-3000:]
            assert time.monotonic() < deadline, "the worker did not register its deployment"
            time.sleep(1)
        # The uploader's side: ingest (no Prefect), then on_trial_ingested returns at once.
        code = ("import json, sys; from pathlib import Path; from pipelines.flows import ingest_path; "
                "from pipelines.automation import on_trial_ingested; home = Path(sys.argv[1]); ids = []\n"
                "for kind, path in json.loads(sys.argv[2]).items():\n"
                "    ids.append(ingest_path(home, path, vehicle_id='AUV-12', kind=kind)['trial_id'])\n"
                "print(json.dumps([on_trial_ingested(home, ids[-1])]))")
        upload = subprocess.run([sys.executable, "-c", code, str(home), json.dumps({k: str(v) for k, v in files.items()})],
                                env=env, capture_output=True, text=True, timeout=60, cwd=REPO)
        assert upload.returncode == 0, upload.stderr[-3000:]
        assert json.loads(upload.stdout.strip().splitlines()[-1]) == ["event"]
        from storage.store import Store
        deadline = time.monotonic() + 120
        while Store.open(home).versions.latest_published("AUV-12") is None:
            assert worker.poll() is None, (tmp_path / "worker.log").read_text()[-3000:]
            assert time.monotonic() < deadline, (tmp_path / "worker.log").read_text()[-3000:]
            time.sleep(1)
        runs = _flow_runs(prefect_server["url"], "process_trial")
        assert any(r["deployment_id"] and r["state_type"] in ("COMPLETED", "RUNNING") for r in runs)
    finally:
        _stop(worker)
        worker_log.close()
