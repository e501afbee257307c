"""``store.session()``: a block of catalog work on one connection (storage/catalog.py).

On both backends a session changes nothing but the cost: what is written in it is there after
it, a failed write in it is undone alone, and a second Store of the same home used inside it
(the CLI's and a flow task's) does not wait for the first. On the DuckDB file it is one
connection for the whole block, under the writers' lock, so another process waits for it.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

from storage_helpers import Store, trial_columns, write_csv
from storage.errors import ConflictError


def _ingest(store, tmp_path, seed: int):
    path = write_csv(tmp_path / f"spin{seed}.csv", trial_columns(seed=seed))
    return store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration", source_name=path.name)


def test_what_a_session_writes_is_there_after_it(store, tmp_path):
    with store.session():
        record = _ingest(store, tmp_path, 1)
        run_id = store.runs.create("AUV-01", inputs={"trials": {"calibration": record.trial_id}}, parameters={})
        assert store.trials.get(record.trial_id).n_rows == 200  # read back inside, on the same connection
        assert store.runs.get(run_id)["status"] == "running"
    other = Store.open(store.home)
    assert other.trials.get(record.trial_id).n_rows == 200
    assert other.runs.get(run_id)["inputs"] == {"trials": {"calibration": record.trial_id}}


def test_a_failed_write_in_a_session_is_undone_alone(store, tmp_path):
    with store.session():
        first = store.runs.create("AUV-01", inputs={}, parameters={})
        store.runs.finish(first, "succeeded", metrics={}, gates=[])
        with pytest.raises(ConflictError):
            store.runs.finish(first, "succeeded", metrics={}, gates=[])  # a finished run cannot finish again
        second = store.runs.create("AUV-01", inputs={}, parameters={})
    assert store.runs.get(first)["status"] == "succeeded"
    assert store.runs.get(second)["status"] == "running"


def test_a_second_store_of_the_home_inside_a_session_does_not_wait(store, tmp_path):
    """The CLI's Store and a flow task's Store of one home, one thread: the second must use the
    session's connection, not wait for the session's own lock (which would be for ever)."""
    record = _ingest(store, tmp_path, 2)
    result = {}

    def inside():
        with store.session():
            second = Store.open(store.home)  # opening checks migrations and recovers: catalog work too
            result["n_rows"] = second.trials.get(record.trial_id).n_rows
            with second.session():  # nested: the outer session's
                result["listed"] = len(second.trials.list("AUV-01")[0])

    worker = threading.Thread(target=inside, daemon=True)  # a deadlocked one must not hold pytest
    worker.start()
    worker.join(timeout=60)
    assert not worker.is_alive(), "a second Store inside a session waited for the session's lock"
    assert result == {"n_rows": 200, "listed": 1}


def test_a_duckdb_session_is_one_connection(store, tmp_path, monkeypatch):
    from storage import catalog

    record = _ingest(store, tmp_path, 3)
    opened = []
    real_connect = catalog.Catalog._connect
    here = threading.get_ident()  # a session is this thread's: the run's lease renewer has its own connections

    def counted_connect(self, read_only):
        if threading.get_ident() == here:
            opened.append(read_only)
        return real_connect(self, read_only)

    monkeypatch.setattr(catalog.Catalog, "_connect", counted_connect)
    with store.session():
        for _ in range(5):
            store.trials.get(record.trial_id)
        store.runs.create("AUV-01", inputs={}, parameters={})
        store.trials.records({"calibration": record.trial_id})
    assert opened == [False]  # one read-write connection for seven accesses
    opened.clear()
    store.trials.get(record.trial_id)
    store.trials.get(record.trial_id)
    assert opened == [True, True]  # outside a session: one read-only connection each


def test_another_process_waits_for_a_duckdb_session(store, tmp_path, subprocess_env):
    record = _ingest(store, tmp_path, 4)
    code = ("import sys, time; sys.path.insert(0, 'tests/storage'); from storage_helpers import Store; "
            "s = Store.open(sys.argv[1]); t = time.monotonic(); s.trials.get(sys.argv[2]); "
            "print(f'{time.monotonic() - t:.2f}')")
    from storage_helpers import REPO

    with store.session():
        reader = subprocess.Popen([sys.executable, "-c", code, str(store.home), record.trial_id], cwd=REPO,
                                  env=subprocess_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(3.0)
        assert reader.poll() is None, reader.communicate()  # still waiting for the lock
    out, err = reader.communicate(timeout=120)
    assert reader.returncode == 0, err
