"""The engineer's queries: history, fleet summary, plain SQL over the samples, latest trial set."""

from __future__ import annotations

import datetime as dt
import subprocess
import sys

import duckdb
import pytest

from storage_helpers import document, trial_columns, write_csv
from storage import NotFoundError, StoreError


@pytest.fixture
def filled(store, tmp_path):
    ids = {}
    for i, kind in enumerate(["calibration", "out_and_back", "validation", "calibration"]):
        path = write_csv(tmp_path / f"{kind}{i}.csv", trial_columns(100, seed=i, t0=1_622_541_600.0 + 3600 * i))
        ids[(kind, i)] = store.ingest_file(path, vehicle_id="AUV-01", kind=kind).trial_id
    store.ingest_file(write_csv(tmp_path / "b.csv", trial_columns(50, seed=9)), vehicle_id="AUV-02",
                      kind="calibration")
    store.versions.add("AUV-01", document(quality={"validation": {"heading_rms_deg": 0.8}}), status="published")
    store.versions.add("AUV-01", document(), status="rejected", reasons=[{"code": "sphere_residual", "message": "gate"}])
    store.record_drift_check("AUV-01", ids[("validation", 2)], 1, {"heading_rms_deg": 4.2}, True, [{"code": "drift_total_rms", "message": "field step"}])
    return ids


def test_latest_trial_set(store, filled):
    assert store.latest_trial_set("AUV-01") == {"calibration": filled[("calibration", 3)],
                                               "out_and_back": filled[("out_and_back", 1)],
                                               "validation": filled[("validation", 2)]}
    with pytest.raises(NotFoundError, match="no out_and_back trial"):
        store.latest_trial_set("AUV-02")


def test_fleet_summary(store, filled):
    rows = {r["vehicle_id"]: r for r in store.fleet_summary()}
    a = rows["AUV-01"]
    assert a["current_version"] == 1 and a["latest_version"] == 2 and a["n_versions"] == 2 and a["n_trials"] == 4
    assert a["validation_heading_rms_deg"] == 0.8 and 0 <= a["age_days"] < 1
    assert a["last_drift_flagged"] is True and [r["message"] for r in a["last_drift_reasons"]] == ["field step"]
    assert a["last_drift_version"] == 1 and a["last_drift_metrics"] == {"heading_rms_deg": 4.2}
    b = rows["AUV-02"]
    assert b["current_version"] is None and b["age_days"] is None and b["n_trials"] == 1


def test_history_in_a_time_range(store, filled):
    events = store.history("AUV-01")
    assert [e["event"] for e in events].count("trial_ingested") == 4
    assert {"version_created", "publish", "drift_check"} <= {e["event"] for e in events}
    assert events == sorted(events, key=lambda e: e["at"])
    assert store.history("AUV-01", since=dt.datetime(2100, 1, 1)) == []
    assert len(store.history("AUV-01", until="2000-01-01T00:00:00Z")) == 0
    with pytest.raises(StoreError, match="since must be an ISO-8601 time"):
        store.history("AUV-01", since="yesterday")


def test_sql_over_samples_and_catalog(store, filled):
    table = store.sql("SELECT vehicle_id, count(*) AS n, max(abs(roll_deg)) AS roll FROM samples "
                      "GROUP BY vehicle_id ORDER BY vehicle_id")
    assert table.column("n").to_pylist() == [400, 50]
    one = store.sql("SELECT count(*) AS n FROM samples WHERE trial_id = ? AND time >= ?",
                    [filled[("validation", 2)], dt.datetime(2021, 6, 1, 12, 0, tzinfo=dt.timezone.utc)])
    assert one.column("n")[0].as_py() == 100
    joined = store.sql("SELECT t.kind, count(*) AS n FROM samples s JOIN trials t USING (trial_id) "
                       "GROUP BY t.kind ORDER BY t.kind")
    assert dict(zip(joined.column("kind").to_pylist(), joined.column("n").to_pylist()))["calibration"] == 250
    with pytest.raises(StoreError, match="query failed"):
        store.sql("DELETE FROM trials")  # read-only
    with pytest.raises(StoreError, match="query failed"):
        store.sql("SELECT nope FROM samples")


def test_sql_on_an_empty_store(store):
    assert store.sql("SELECT count(*) AS n FROM samples").column("n")[0].as_py() == 0


def test_read_only_duckdb_and_snapshot(store, filled, tmp_path):
    con = duckdb.connect(str(store.catalog_path), read_only=True)
    try:
        assert con.execute("SELECT count(*) FROM trials").fetchone()[0] == 5
        n = con.execute(f"SELECT count(*) FROM read_parquet('{store.home}/trials/*/*/*.parquet', "
                        "hive_partitioning = true)").fetchone()[0]
        assert n == 450
    finally:
        con.close()
    copy = store.snapshot_catalog(tmp_path / "copy.duckdb")
    con = duckdb.connect(str(copy), read_only=True)
    assert con.execute("SELECT max(version) FROM coefficient_versions").fetchone()[0] == 2
    con.close()


def test_a_foreign_reader_holding_the_catalog_gives_a_clear_error(store, monkeypatch):
    import storage.catalog as catalog
    monkeypatch.setattr(catalog, "CONNECT_RETRIES", 2)
    holder = subprocess.Popen([sys.executable, "-c", "import duckdb, sys, time; "
                               f"c = duckdb.connect({str(store.catalog_path)!r}, read_only=True); "
                               "print('open', flush=True); time.sleep(30)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "open"
        with pytest.raises(StoreError, match="holds the file open"):
            store.versions.add("AUV-09", document(), status="published")
    finally:
        holder.kill()
        holder.wait()
