"""``magcal up`` as a real subprocess: start, wait until healthy, calibrate through it, SIGTERM,
check that every process it started is gone (issue 15 item 12). And the service file the flow
commands read: only a live ``up`` with an answering Prefect server is adopted.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
MAGCAL = REPO / ".venv" / "bin" / "magcal"


def _command() -> list[str]:
    return [str(MAGCAL)] if MAGCAL.exists() else [sys.executable, "-m", "services.cli"]


def _env(home: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    env["MAGCAL_HOME"] = str(home)
    return env


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _processes_of(home: Path) -> list[tuple[int, str]]:
    """Every process whose environment names this store (MAGCAL_HOME=home): `up` and its tree."""
    marker = f"MAGCAL_HOME={home}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            env = (entry / "environ").read_bytes().split(b"\0")
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in env:
            found.append((int(entry.name), cmd[:200]))
    return found


def _post_json(url: str, body: dict):
    request = urllib.request.Request(url, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"},
                                     method="POST")
    with urllib.request.urlopen(request, timeout=10) as r:
        return json.loads(r.read())


# ---- the service file, without Prefect -----------------------------------------------------

def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


@pytest.fixture
def answering_url():
    """An HTTP server on loopback answering 200 on /api/health (what a Prefect server answers)."""
    import http.server
    import threading

    class Health(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200 if self.path == "/api/health" else 404)
            self.end_headers()
            self.wfile.write(b"true")

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Health)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/api"
    server.shutdown()


@pytest.mark.parametrize("case", ["dead pid", "no server", "garbage"])
def test_a_stale_service_file_is_not_adopted(tmp_path, monkeypatch, case, answering_url):
    """A dead ``up`` (its server may still answer), a server gone, a broken file: none adopted."""
    from services.cli.service_file import adopt_running_service, read_running_service, service_file

    path = service_file(tmp_path)
    path.parent.mkdir(parents=True)
    url = answering_url if case == "dead pid" else f"http://127.0.0.1:{free_port()}/api"  # nothing listens there
    if case == "garbage":
        path.write_text("{not json")
    else:
        pid = _dead_pid() if case == "dead pid" else os.getpid()
        path.write_text(json.dumps({"pid": pid, "prefect_api_url": url}))
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    assert read_running_service(tmp_path) is None
    assert adopt_running_service(tmp_path) is None
    assert "PREFECT_API_URL" not in os.environ


# ---- the real thing ------------------------------------------------------------------------

@pytest.fixture
def store_with_trials(tmp_path, trial_files):
    from storage.store import Store

    store = Store.open(tmp_path / "home")
    for kind in ("calibration", "out_and_back", "validation"):
        store.trials.ingest_file(trial_files["files"][kind], vehicle_id="AUV-01", kind=kind, source_name=f"{kind}.csv")
    return store.home


@pytest.mark.timeout(900)
def test_up_runs_the_service_calibrates_through_it_and_stops_everything(store_with_trials, tmp_path):
    home = store_with_trials
    api_port, prefect_port = free_port(), free_port()
    log = open(tmp_path / "up.log", "wb")
    up = subprocess.Popen(_command() + ["up", "--port", str(api_port), "--prefect-port", str(prefect_port),
                                        "--no-prefect-ui", "--interval", "1"],
                          env=_env(home), cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    service = home / "up" / "service.json"
    try:
        deadline = time.monotonic() + 600
        while not service.exists():
            assert up.poll() is None, (tmp_path / "up.log").read_text()[-3000:]
            assert time.monotonic() < deadline, (tmp_path / "up.log").read_text()[-3000:]
            time.sleep(1)
        info = json.loads(service.read_text())
        assert info["pid"] == up.pid and info["prefect_api_url"] == f"http://127.0.0.1:{prefect_port}/api"
        assert set(info["children"]) == {"prefect", "worker", "api", "watcher"}
        children = {name: c["pid"] for name, c in info["children"].items()}
        with urllib.request.urlopen(f"http://127.0.0.1:{api_port}/healthz", timeout=10) as r:
            assert r.status == 200
        # The worker serves this store's deployments on up's server (process_trial, calibrate at
        # every level, drift_check), each polled for runs, and the store's background task that
        # submitted flows run in (pipelines/submission.py).
        deployments = _post_json(info["prefect_api_url"] + "/deployments/filter",
                                 {"deployments": {"name": {"any_": [info["deployment"]]}}})
        assert [d["status"] for d in deployments] == ["READY"] * 3
        from pipelines.names import submitted_task_name
        [task_worker] = _post_json(info["prefect_api_url"] + "/task_workers/filter", {})
        assert [key.rsplit("-", 1)[0] for key in task_worker["task_keys"]] == [submitted_task_name(home)]

        # `magcal calibrate` with no PREFECT_API_URL is submitted to up's worker and followed in the
        # store: one line per step as the run records it; its flow run is recorded on up's server.
        cal = subprocess.run(_command() + ["calibrate", "--vehicle", "AUV-01", "--json"], env=_env(home), cwd=tmp_path,
                             capture_output=True, text=True, timeout=600)
        assert cal.returncode == 0, cal.stderr[-3000:]
        assert f"magcal: submitted calibrate to the worker of {home}" in cal.stderr, cal.stderr[-3000:]
        assert "magcal: starting Prefect's temporary local server" not in cal.stderr
        doc = json.loads(cal.stdout)
        assert doc["vehicle_id"] == "AUV-01" and doc["version"] == 1 and doc["status"] == "published"
        flows = _post_json(info["prefect_api_url"] + "/flows/filter", {"flows": {"name": {"any_": ["calibrate"]}}})
        assert len(flows) == 1
        runs = _post_json(info["prefect_api_url"] + "/flow_runs/filter",
                          {"flows": {"id": {"any_": [flows[0]["id"]]}}})
        assert [r["state_type"] for r in runs] == ["COMPLETED"]
        # In-process, the same rule: adopted when PREFECT_API_URL is unset, never over a set one.
        from services.cli.service_file import adopt_running_service
        saved = os.environ.pop("PREFECT_API_URL", None)
        try:
            os.environ["PREFECT_API_URL"] = "http://127.0.0.1:1/api"
            assert adopt_running_service(home) is None and os.environ["PREFECT_API_URL"] == "http://127.0.0.1:1/api"
            del os.environ["PREFECT_API_URL"]
            assert adopt_running_service(home) == info["prefect_api_url"] == os.environ["PREFECT_API_URL"]
        finally:
            os.environ.pop("PREFECT_API_URL", None)
            if saved is not None:
                os.environ["PREFECT_API_URL"] = saved
        # ... and up's API serves the published version at once.
        from storage.store import Store
        _, secret = Store.open(home).tokens.create("vehicle", vehicle_id="AUV-01")
        request = urllib.request.Request(f"http://127.0.0.1:{api_port}/v1/vehicles/AUV-01/coefficients/latest",
                                         headers={"Authorization": f"Bearer {secret}"})
        with urllib.request.urlopen(request, timeout=10) as r:
            assert json.loads(r.read())["version"] == 1

        before = _processes_of(home)
        assert {pid for pid, _ in before} >= {up.pid, *children.values()}
        up.send_signal(signal.SIGTERM)
        assert up.wait(timeout=120) == 0
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait()
        log.close()
    output = (tmp_path / "up.log").read_text()
    assert "SIGTERM: stopping" in output and output.rstrip().endswith("magcal: stopped"), output[-3000:]
    assert not service.exists()
    deadline = time.monotonic() + 10  # the kernel reaps the last ones a moment after up's exit
    while _processes_of(home) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert _processes_of(home) == []


# ---- refusals: one line, nothing started ---------------------------------------------------

def _one_line_error(proc) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("magcal: error: ") and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


def test_up_refuses_a_port_in_use(tmp_path):
    home = tmp_path / "home"
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = subprocess.run(_command() + ["up", "--port", str(port)], env=_env(home), cwd=tmp_path,
                              capture_output=True, text=True, timeout=120)
    assert _one_line_error(proc) == f"magcal: error: port {port} on 127.0.0.1 is in use; choose another with --port"
    assert not (home / "up" / "service.json").exists() and _processes_of(home) == []


def test_up_refuses_to_start_twice_on_one_store(tmp_path, answering_url):
    from services.cli.service_file import service_file

    home = tmp_path / "home"
    path = service_file(home)
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"pid": os.getpid(), "prefect_api_url": answering_url}))
    proc = subprocess.run(_command() + ["up", "--port", str(free_port())], env=_env(home), cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert _one_line_error(proc).startswith(f"magcal: error: magcal up is already running for {home} "
                                            f"(pid {os.getpid()}, Prefect at {answering_url}); stop it first")
    assert json.loads(path.read_text())["pid"] == os.getpid()  # the running one's file is left alone


@pytest.mark.timeout(900)
def test_a_killed_up_leaves_no_orphans(tmp_path):
    """SIGKILL gives ``up`` no chance to stop anything: its children stop by themselves
    (PR_SET_PDEATHSIG), and the stale service file is not adopted."""
    from services.cli.service_file import read_running_service

    home = tmp_path / "home"
    up = subprocess.Popen(_command() + ["up", "--port", str(free_port()), "--no-prefect-ui"], env=_env(home),
                          cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    service = home / "up" / "service.json"
    try:
        deadline = time.monotonic() + 600
        while not service.exists():
            assert up.poll() is None and time.monotonic() < deadline
            time.sleep(1)
        children = {c["pid"] for c in json.loads(service.read_text())["children"].values()}
        assert children <= {pid for pid, _ in _processes_of(home)}
    finally:
        up.kill()
        up.wait()
    deadline = time.monotonic() + 60
    while _processes_of(home) and time.monotonic() < deadline:
        time.sleep(1)
    assert _processes_of(home) == []
    assert service.exists() and read_running_service(home) is None
