"""A process killed with SIGKILL inside an ingest or a publish leaves nothing half-done behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from storage_helpers import document, trial_columns, write_csv
from storage.store import Store

WORKER = str(Path(__file__).with_name("_worker.py"))


def run_and_kill(home: Path, hook: str, args: list[str], env: dict) -> None:
    """Start a worker that stops at ``hook``, wait until it is there, SIGKILL it."""
    env = dict(env, MAGCAL_TEST_HOOK=hook)
    proc = subprocess.Popen([sys.executable, WORKER, args[0], str(home), *args[1:]], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    marker = home / f".hook-{hook}"
    deadline = time.monotonic() + 30
    while not marker.exists():
        if proc.poll() is not None:
            raise AssertionError(f"worker ended before the hook: {proc.communicate()[1]}")
        assert time.monotonic() < deadline, "worker never reached the hook"
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    marker.unlink()


def run(home: Path, args: list[str], env: dict) -> dict:
    out = subprocess.run([sys.executable, WORKER, args[0], str(home), *args[1:]], env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("hook", ["ingest_mid_write", "ingest_before_commit"])
def test_kill_during_ingest(tmp_path, subprocess_env, hook):
    home = tmp_path / "home"
    store = Store.open(home)
    path = write_csv(tmp_path / "spin.csv", trial_columns(2000))
    run_and_kill(home, hook, ["ingest", str(path), "AUV-01"], subprocess_env)
    if hook == "ingest_before_commit":  # the folder was renamed in, the row never committed
        assert list((home / "trials").rglob("*.parquet"))
    assert store.trials.list()[1] == 0  # never visible, even before any clean-up
    assert store.sql("SELECT count(*) AS n FROM samples").column("n")[0].as_py() == 0
    # The next process opens the store, tidies up and works normally.
    record = run(home, ["ingest", str(path), "AUV-01"], subprocess_env)
    assert record["created"] is True
    assert list((home / "tmp").iterdir()) == []
    assert len(list((home / "trials").rglob("*.parquet"))) == 1
    assert Store.open(home).trials.load(record["trial_id"]).n_samples == 2000


def test_kill_inside_publish_transaction(tmp_path, subprocess_env):
    home = tmp_path / "home"
    store = Store.open(home)
    store.versions.add("AUV-01", document(), status="published")
    run_and_kill(home, "publish_before_commit", ["publish", "AUV-01"], subprocess_env)
    assert [v["version"] for v in store.versions.list("AUV-01")] == [1]
    assert store.versions.read_published("AUV-01")["version"] == 1
    doc = run(home, ["publish", "AUV-01"], subprocess_env)
    assert doc["version"] == 2  # no gap left by the killed publish
    assert Store.open(home).versions.read_published("AUV-01")["version"] == 2


def test_kill_between_commit_and_document_file(tmp_path, subprocess_env):
    home = tmp_path / "home"
    store = Store.open(home)
    store.versions.add("AUV-01", document(), status="published")
    run_and_kill(home, "publish_after_commit", ["publish", "AUV-01"], subprocess_env)
    assert store.versions.latest_published("AUV-01")["version"] == 2
    assert store.versions.read_published("AUV-01")["version"] == 1  # behind the catalog until recovery
    assert Store.open(home).versions.read_published("AUV-01")["version"] == 2


def test_kill_during_rollback(tmp_path, subprocess_env):
    home = tmp_path / "home"
    store = Store.open(home)
    store.versions.add("AUV-01", document(), status="published")
    store.versions.add("AUV-01", document(), status="published")
    run_and_kill(home, "publish_before_commit", ["rollback", "AUV-01", "1"], subprocess_env)
    assert store.versions.latest_published("AUV-01")["version"] == 2 and store.versions.audit_log("AUV-01")[-1]["action"] == "publish"
    assert run(home, ["rollback", "AUV-01", "1"], subprocess_env)["status"] == "published"
