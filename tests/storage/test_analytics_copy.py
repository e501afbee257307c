"""The analytics copy of a DuckDB catalog (issue 29, storage/analytics.py): published after every
commit but a token's or a lease's, atomically, never blocking the writer, never holding a secret.

Readers here are real processes holding the copy open (DuckDB's file lock is per process), as
an engineer's notebook does.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import duckdb

from storage_helpers import REPO, Store, document, trial_columns, write_csv

#: A process that opens the copy read-only, says "ready", and answers each line on stdin with
#: the query's count, on the same connection, until stdin closes.
_HOLDER = r"""
import sys, duckdb
con = duckdb.connect(sys.argv[1], read_only=True)
print("ready", flush=True)
for line in sys.stdin:
    print(con.execute(line).fetchone()[0], flush=True)
"""


def _count(path, sql: str) -> int:
    con = duckdb.connect(str(path), read_only=True)
    try:
        return con.execute(sql).fetchone()[0]
    finally:
        con.close()


def _ingest(store, tmp_path, seed: int, vehicle: str = "AUV-01"):
    path = write_csv(tmp_path / f"spin{seed}.csv", trial_columns(100, seed=seed))
    return store.trials.ingest_file(path, vehicle_id=vehicle, kind="calibration")


def test_every_commit_but_a_tokens_or_a_leases_publishes_a_new_copy(store, tmp_path):
    path = store.analytics_path
    assert path == store.home / "analytics.duckdb" and path.exists()  # a new store has its (empty) copy
    assert _count(path, "SELECT count(*) FROM trials") == 0
    inode = path.stat().st_ino
    _ingest(store, tmp_path, 1)
    assert path.stat().st_ino != inode and _count(path, "SELECT count(*) FROM trials") == 1
    store.versions.add("AUV-01", document(), status="published")
    assert _count(path, "SELECT max(version) FROM published WHERE vehicle_id = 'AUV-01'") == 1
    run_id = store.runs.create("AUV-01", inputs={}, parameters={})
    assert _count(path, "SELECT count(*) FROM runs WHERE status = 'running'") == 1

    inode = path.stat().st_ino
    token_id, secret = store.tokens.create("engineer", label="notebook")
    store.tokens.revoke(token_id)
    assert store.runs.renew_leases([run_id]) == [run_id]
    assert path.stat().st_ino == inode  # no new copy: nothing it shows changed


def test_the_copy_holds_no_token_in_any_form(store, tmp_path):
    _ingest(store, tmp_path, 2)
    token_id, secret = store.tokens.create("vehicle", vehicle_id="AUV-01", label="auv")
    store.versions.add("AUV-01", document(), status="published")  # a commit after the token: a new copy
    from storage.repositories.tokens import hash_secret

    data = store.analytics_path.read_bytes()
    assert hash_secret(secret).encode() not in data and secret.encode() not in data and token_id.encode() not in data
    con = duckdb.connect(str(store.analytics_path), read_only=True)
    try:
        names = {r[0] for r in con.execute("SELECT table_name FROM information_schema.tables").fetchall()}
    finally:
        con.close()
    assert "tokens" not in names and "coefficient_versions" in names


def test_a_reader_holding_the_copy_keeps_its_snapshot_and_the_writer_never_waits(store, tmp_path):
    _ingest(store, tmp_path, 3)
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(store.analytics_path)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert holder.stdout.readline().strip() == "ready"
        holder.stdin.write("SELECT count(*) FROM trials\n")
        holder.stdin.flush()
        assert holder.stdout.readline().strip() == "1"
        times = []
        for seed in range(4, 9):  # while the holder has the copy open
            started = time.monotonic()
            _ingest(store, tmp_path, seed)
            store.versions.add("AUV-01", document(bias=(seed, 0, 0)), status="published")
            times.append(time.monotonic() - started)
        assert _count(store.analytics_path, "SELECT count(*) FROM trials") == 6  # a new reader: every commit
        assert _count(store.analytics_path, "SELECT max(version) FROM published") == 5
        holder.stdin.write("SELECT count(*) FROM trials\n")
        holder.stdin.write("SELECT count(*) FROM samples\n")
        holder.stdin.flush()
        assert holder.stdout.readline().strip() == "1"  # its snapshot, whole: the file it opened
        assert holder.stdout.readline().strip() == "100"
    finally:
        holder.stdin.close()
        holder.wait(timeout=60)
    assert holder.returncode == 0
    assert max(times) < 30.0, times  # a writer waiting for the reader would never have finished


def test_a_publication_killed_before_its_rename_leaves_the_old_copy_and_the_next_open_redoes_it(
        store, tmp_path, subprocess_env):
    _ingest(store, tmp_path, 10)
    before = store.analytics_path.read_bytes()
    csv = write_csv(tmp_path / "late.csv", trial_columns(100, seed=11))
    code = ("import sys; sys.path.insert(0, 'tests/storage'); from storage_helpers import Store; "
            "s = Store.open(sys.argv[1]); s.trials.ingest_file(sys.argv[2], vehicle_id='AUV-02', kind='calibration')")
    env = dict(subprocess_env, MAGCAL_TEST_HOOK="analytics_before_rename")
    writer = subprocess.Popen([sys.executable, "-c", code, str(store.home), str(csv)], cwd=REPO, env=env)
    marker = store.home / ".hook-analytics_before_rename"
    deadline = time.monotonic() + 120
    while not marker.exists():
        assert writer.poll() is None and time.monotonic() < deadline, "the writer never reached the rename"
        time.sleep(0.05)
    os.kill(writer.pid, signal.SIGKILL)  # the commit is made; the new copy is written aside, not renamed
    writer.wait(timeout=30)
    marker.unlink()
    assert store.analytics_path.read_bytes() == before  # the old copy, whole
    staged = [p.name for p in (store.home / "tmp").iterdir()]
    assert len(staged) == 1 and staged[0].startswith("analytics-")
    assert _count(store.analytics_path, "SELECT count(*) FROM trials") == 1
    Store.open(store.home)  # the next open removes the dead writer's staging and publishes
    assert list((store.home / "tmp").iterdir()) == []
    assert _count(store.analytics_path, "SELECT count(*) FROM trials WHERE vehicle_id = 'AUV-02'") == 1


def test_a_store_made_before_the_copy_gets_one_when_opened(store, tmp_path):
    _ingest(store, tmp_path, 12)
    store.analytics_path.unlink()
    Store.open(store.home)
    assert _count(store.analytics_path, "SELECT count(*) FROM samples") == 100


def test_a_session_publishes_once_on_its_one_connection(store, tmp_path, monkeypatch):
    from storage import catalog

    published = []
    real = store._publish_analytics
    monkeypatch.setattr(store._catalog, "after_commit", lambda con: (published.append(con), real(con)))
    with store.session():
        _ingest(store, tmp_path, 13)
        store.versions.add("AUV-01", document(), status="published")
        store.drift.record("AUV-01", store.trials.list("AUV-01")[0][0].trial_id, 1, {}, False, [])
        assert published == []  # not before the session's connection closes
    assert len(published) == 1
    assert _count(store.analytics_path, "SELECT count(*) FROM drift_checks") == 1
    assert catalog._CHANGED == set()


def test_the_copy_is_incremental_and_whole_again_every_so_often(store, tmp_path, monkeypatch):
    from storage import analytics

    monkeypatch.setattr(analytics, "FULL_REBUILD_EVERY", 3)
    _ingest(store, tmp_path, 14)
    counts = []
    for i in range(4):
        store.versions.add("AUV-01", document(bias=(i, 0, 0)), status="published")
        counts.append(_count(store.analytics_path, "SELECT incremental FROM raw.copy_info"))
    assert counts == [2, 0, 1, 2]  # the third publication after a whole copy is whole again
    assert _count(store.analytics_path, "SELECT max(version) FROM published") == 4
    assert _count(store.analytics_path, "SELECT count(*) FROM samples") == 100


def test_a_damaged_copy_is_built_whole_again_at_the_next_commit(store, tmp_path):
    _ingest(store, tmp_path, 15)
    store.analytics_path.write_bytes(b"not a database" * 100)  # what a disk fault or a stray tool could leave
    store.versions.add("AUV-01", document(), status="published")
    assert _count(store.analytics_path, "SELECT count(*) FROM trials") == 1
    assert _count(store.analytics_path, "SELECT incremental FROM raw.copy_info") == 0
