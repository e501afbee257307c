"""Issue 13: SIGKILL at the new fault points (after an ingest's commit, after a publish's commit
before its records, inside `magcal store repair` before its swap) loses nothing and the next
process finds catalog and files in agreement."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from storage_helpers import document, trial_columns, write_csv
from storage.store import Store
from storage.repair import check_store
from storage.atomic import PENDING_PREFIX

WORKER = str(Path(__file__).with_name("_worker.py"))


def kill_at(home: Path, hook: str, cmd: list[str], env: dict) -> None:
    """Run ``cmd`` until it stops at ``hook`` (storage._faults), then SIGKILL it."""
    proc = subprocess.Popen(cmd, env=dict(env, MAGCAL_TEST_HOOK=hook), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    marker = home / f".hook-{hook}"
    deadline = time.monotonic() + 120
    while not marker.exists():
        if proc.poll() is not None:
            raise AssertionError(f"ended before the hook: {proc.communicate()[1]}")
        assert time.monotonic() < deadline, "never reached the hook"
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    marker.unlink()


def test_kill_after_the_ingest_commit_keeps_the_trial(tmp_path, subprocess_env):
    home = tmp_path / "home"
    Store.open(home)
    path = write_csv(tmp_path / "spin.csv", trial_columns(800))
    kill_at(home, "ingest_after_commit", [sys.executable, WORKER, "ingest", str(home), str(path), "AUV-01"],
            subprocess_env)
    assert list((home / "trials").rglob(PENDING_PREFIX + "*"))  # committed, marker not yet removed
    store = Store.open(home)
    assert store.trials.list()[1] == 1 and list((home / "trials").rglob(PENDING_PREFIX + "*")) == []
    assert store.trials.load(store.trials.list()[0][0].trial_id).n_samples == 800
    assert check_store(home).ok


def test_kill_after_the_publish_commit_writes_the_records_at_the_next_open(tmp_path, subprocess_env):
    home = tmp_path / "home"
    store = Store.open(home)
    store.versions.add("AUV-01", document(), status="published")
    kill_at(home, "publish_after_commit", [sys.executable, WORKER, "publish", str(home), "AUV-01"], subprocess_env)
    assert not (home / "versions" / "AUV-01" / "v000002.json").exists()
    assert {f.code for f in check_store(home).findings} == {"version_record_missing", "audit_record_mismatch",
                                                             "published_mismatch"}
    Store.open(home)
    assert check_store(home).ok
    assert json.loads((home / "versions" / "AUV-01" / "audit.json").read_text())["entries"][-1]["version"] == 2


def test_kill_inside_repair_before_the_swap_loses_nothing_and_repair_runs_again(tmp_path, subprocess_env):
    home = tmp_path / "home"
    store = Store.open(home)
    store.trials.ingest_file(write_csv(tmp_path / "spin.csv", trial_columns(300)), vehicle_id="AUV-01", kind="calibration")
    store.versions.add("AUV-01", document(), status="published")
    damaged = b"not a database" * 100
    (home / "catalog.duckdb").write_bytes(damaged)
    repair = [sys.executable, "-m", "services.cli", "store", "repair", "--home", str(home)]
    kill_at(home, "repair_before_swap", repair, subprocess_env)
    assert (home / "catalog.duckdb").read_bytes() == damaged  # not swapped, not deleted
    assert [p.name.startswith("repair-") for p in (home / "tmp").iterdir()] == [True]  # its half-built catalog
    out = subprocess.run(repair, env=subprocess_env, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stdout + out.stderr
    assert [p.name for p in (home / "tmp").iterdir()] == []  # the killed repair's leftover is gone
    aside = [p for p in home.iterdir() if p.name.startswith("catalog.duckdb.damaged-")]
    assert len(aside) == 1 and aside[0].read_bytes() == damaged
    store = Store.open(home)
    assert store.trials.list()[1] == 1 and store.versions.latest_published("AUV-01")["version"] == 1
    assert check_store(home).ok
