"""Issue 13 item 7: a run whose process was SIGKILLed does not stay 'running'; dead writers' uploads go."""

from __future__ import annotations

import datetime as dt
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from storage.store import Store
from storage.catalog import transaction
from storage.atomic import HOST as _HOST, temp_name

RUN_WORKER = str(Path(__file__).with_name("_run_worker.py"))


class Worker:
    """A real process that creates/claims a run (or leaves an upload) and then waits to be killed."""

    def __init__(self, home: Path, action: str, arg: str, env: dict):
        self.proc = subprocess.Popen([sys.executable, RUN_WORKER, str(home), action, arg], env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline().strip()
        if not line:
            raise AssertionError(f"worker failed: {self.proc.communicate(timeout=30)[1]}")
        self.run_id = line

    def kill(self) -> None:
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)
        assert self.proc.returncode == -signal.SIGKILL
        self.proc.stdout.close()
        self.proc.stderr.close()


def _lease(store: Store, run_id: str):
    return store.sql("SELECT lease_expires_at, owner_pid FROM calibration_runs WHERE run_id = ?",
                     [run_id]).to_pylist()[0]


def _wait_for(condition, what: str, timeout_s: float = 60.0):
    deadline = time.monotonic() + timeout_s
    while not (value := condition()):
        assert time.monotonic() < deadline, f"never happened: {what}"
        time.sleep(0.05)
    return value


def test_a_killed_calibrate_leaves_a_failed_run_not_a_running_one(tmp_path, subprocess_env):
    home = tmp_path / "home"
    store = Store.open(home)
    worker = Worker(home, "create", "AUV-01", subprocess_env)
    assert _lease(store, worker.run_id)["owner_pid"] == worker.proc.pid
    assert store.runs.list(status="running")[1] == 1  # its process lives: it is running
    worker.kill()
    assert store.runs.get(worker.run_id)["status"] == "running"  # nobody has looked yet
    run = Store.open(home).runs.get(worker.run_id)  # any process opening the store
    assert run["status"] == "failed" and run["finished_at"] is not None
    assert run["error"].startswith(f"abandoned: its process {worker.proc.pid} on {_HOST} is gone")
    assert store.runs.list(status="running")[1] == 0 and store.runs.list(status="failed")[1] == 1


def test_listing_runs_alone_marks_the_abandoned_ones(tmp_path, subprocess_env):
    home = tmp_path / "home"
    store = Store.open(home)
    killed, alive = Worker(home, "create", "AUV-01", subprocess_env), Worker(home, "create", "AUV-02", subprocess_env)
    try:
        killed.kill()
        runs, total = store.runs.list(status="running")
        assert total == 1 and [r["run_id"] for r in runs] == [alive.run_id]
        assert store.runs.get(killed.run_id)["status"] == "failed"
    finally:
        alive.kill()


def test_a_live_owner_renews_its_lease_and_an_expired_lease_fails_the_run(tmp_path, subprocess_env):
    home = tmp_path / "home"
    store = Store.open(home)
    env = dict(subprocess_env, MAGCAL_RUN_LEASE_S="1.0")  # renewed every 0.25 s
    worker = Worker(home, "create", "AUV-01", env)
    first = _lease(store, worker.run_id)["lease_expires_at"]
    _wait_for(lambda: _lease(store, worker.run_id)["lease_expires_at"] > first, "the lease was renewed")
    # Past the first expiry the run still runs: the owner renewed it.
    _wait_for(lambda: dt.datetime.now(dt.timezone.utc).replace(tzinfo=None) > first + dt.timedelta(seconds=0.5),
              "the first lease ran out")
    assert store.runs.list(status="running")[1] == 1
    worker.kill()
    # As if the owner were on another host: its pid cannot be checked, only the lease.
    with store._catalog.exclusive() as con, transaction(con):
        con.execute("UPDATE calibration_runs SET owner_host = 'another-host' WHERE run_id = ?", [worker.run_id])
    os.environ["MAGCAL_RUN_LEASE_S"] = "1.0"
    try:
        run = _wait_for(lambda: (r := store.runs.list()[0][0])["status"] != "running" and r, "the lease expired")
    finally:
        del os.environ["MAGCAL_RUN_LEASE_S"]
    assert run["status"] == "failed"
    assert "abandoned: its lease ran out" in run["error"] and "another-host" in run["error"]


def test_a_run_handed_to_a_worker_is_the_worker_s_and_fails_when_it_dies(tmp_path, subprocess_env):
    home = tmp_path / "home"
    store = Store.open(home)
    run_id = store.runs.create("AUV-01", inputs={}, parameters={})  # the API creates it ...
    worker = Worker(home, "claim", run_id, subprocess_env)  # ... a worker takes it over
    assert _lease(store, run_id)["owner_pid"] == worker.proc.pid
    assert store.runs.renew_leases([run_id]) == []  # this process no longer renews it
    worker.kill()
    assert Store.open(home).runs.get(run_id)["status"] == "failed"  # although its creator lives
    with pytest.raises(Exception, match="is failed, not running"):
        store.runs.claim(run_id)


def test_upload_temporaries_of_a_killed_server_go_at_the_next_start(tmp_path, subprocess_env):
    home = tmp_path / "home"
    Store.open(home)
    killed, alive = Worker(home, "upload", "-", subprocess_env), Worker(home, "upload", "-", subprocess_env)
    try:
        killed.kill()
        names = {p.name for p in (home / "tmp").iterdir()}
        assert len(names) == 2 and all(n.startswith("upload-") and n.endswith("@" + _HOST) for n in names)
        foreign = home / "tmp" / temp_name("upload").replace("@" + _HOST, "@another-host")
        foreign.write_bytes(b"x")  # another host's: its process cannot be checked, kept until stale
        Store.open(home)
        left = sorted(p.name for p in (home / "tmp").iterdir())
        assert left == sorted([foreign.name, *(n for n in names if f"-{alive.proc.pid}-" in n)])
    finally:
        alive.kill()
