"""`magcal store check` and `repair` on a PostgreSQL catalog, and two store homes (two hosts)
sharing one PostgreSQL catalog and one trials folder named by MAGCAL_TRIALS_URL.

Runs on the real PostgreSQL of the session (tests/storage/conftest.py), a schema per test.
"""

from __future__ import annotations

import os

import psycopg

from storage_helpers import document, trial_columns, write_csv
from storage.store import Store
from storage.repair import check_store, repair_store


def _codes(report) -> list[str]:
    return sorted(f.code for f in report.findings)


def test_check_on_postgresql_names_rows_without_files_files_without_rows_and_stale_records(store, tmp_path):
    a = store.trials.ingest_file(write_csv(tmp_path / "a.csv", trial_columns(200, seed=1)), vehicle_id="V-1", kind="calibration")
    b = store.trials.ingest_file(write_csv(tmp_path / "b.csv", trial_columns(150, seed=2)), vehicle_id="V-1", kind="mission")
    store.versions.add("V-1", document(), status="published")
    healthy = check_store(store.home)
    assert healthy.ok and healthy.checked["trial rows"] == 2 and healthy.checked["versions"] == 1
    with psycopg.connect(os.environ["MAGCAL_CATALOG_URL"], autocommit=True) as con:
        con.execute("DELETE FROM trials WHERE trial_id = %s", [a.trial_id])
    store.trials.path(b.trial_id).unlink()
    (store.home / "published" / "V-1.json").write_text('{"version": 7}')
    assert _codes(check_store(store.home)) == ["published_mismatch", "trial_file_without_row", "trial_row_without_file"]


def test_repair_on_postgresql_adds_the_lost_rows_from_the_files_in_one_transaction(store, tmp_path):
    a = store.trials.ingest_file(write_csv(tmp_path / "a.csv", trial_columns(200, seed=3)), vehicle_id="V-2", kind="calibration")
    store.versions.add("V-2", document(), status="published")
    store.versions.add("V-2", document(bias=(1.0, 2.0, 3.0)), status="published")
    with psycopg.connect(os.environ["MAGCAL_CATALOG_URL"], autocommit=True) as con:
        con.execute("DELETE FROM trials")
        con.execute("DELETE FROM coefficient_versions WHERE version = 1")
    assert _codes(check_store(store.home)) == ["trial_file_without_row", "version_record_without_row"]
    report = repair_store(store.home)
    assert report.repaired and report.restored["trials from their files"] == 1
    assert report.restored["versions from their records and published documents"] == 1
    assert check_store(store.home).ok
    again = Store.open(store.home)
    assert again.trials.get(a.trial_id).n_rows == 200 and again.trials.load(a.trial_id).mag.shape == (200, 3)
    assert [(v["version"], v["status"]) for v in again.versions.list("V-2")] == [(1, "superseded"), (2, "published")]
    assert not repair_store(store.home).repaired  # nothing left to mend


def test_two_homes_share_one_postgresql_catalog_and_one_trials_folder(tmp_path, monkeypatch):
    shared = tmp_path / "shared-trials"
    monkeypatch.setenv("MAGCAL_TRIALS_URL", str(shared))
    host_a = Store.open(tmp_path / "host-a")
    host_b = Store.open(tmp_path / "host-b")
    rec = host_a.trials.ingest_file(write_csv(tmp_path / "a.csv", trial_columns(300, seed=5)), vehicle_id="V-3",
                             kind="calibration")
    assert (shared / f"vehicle=V-3/trial={rec.trial_id}/part-0.parquet").is_file()
    assert not any((tmp_path / "host-a" / "trials").iterdir()) and not any((tmp_path / "host-b" / "trials").iterdir())
    # The other host reads it through the same URL: the record, the samples and the SQL view.
    assert host_b.trials.load(rec.trial_id).mag.shape == (300, 3)
    assert host_b.sql("SELECT count(*) AS n FROM samples WHERE vehicle_id = 'V-3'").column("n")[0].as_py() == 300
    # The same bytes ingested on host B are the same trial (no second file, no second row).
    again = host_b.trials.ingest_file(write_csv(tmp_path / "a2.csv", trial_columns(300, seed=5)), vehicle_id="V-3",
                               kind="calibration")
    assert not again.created and again.trial_id == rec.trial_id
    assert len(list(shared.glob("vehicle=*/trial=*"))) == 1
    assert check_store(tmp_path / "host-b").ok and check_store(tmp_path / "host-a").ok
