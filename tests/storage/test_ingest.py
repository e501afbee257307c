"""Ingest that succeeds: CSV and Parquet, missing values, dedup, layout, loading back."""

from __future__ import annotations

import hashlib
import uuid

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from storage_helpers import trial_columns, write_csv, write_lines
from storage import ConflictError
from storage.schema import TRIAL_SCHEMA
from storage.store import Store
from storage import ingest as ingest_module
from storage.errors import InvalidUnitsError, StoreError


def test_csv_round_trip(store, tmp_path):
    cols = trial_columns(300)
    rec = store.trials.ingest_file(write_csv(tmp_path / "spin.csv", cols), vehicle_id="AUV-01", kind="calibration",
                            units="mG")
    assert rec.created and rec.n_rows == 300 and rec.units == "mG" and rec.kind == "calibration"
    assert rec.trial_id.startswith("t_") and rec.trial_id[2:] == rec.content_sha256[:16]
    assert rec.start_time == "2021-06-01T10:00:00.000Z" and rec.end_time == "2021-06-01T10:00:29.900Z"
    assert rec.site_lat_deg == pytest.approx(np.mean(cols["lat_deg"]))
    trial = store.trials.load(rec.trial_id)
    # Stored as logged (mG), handed to the numerics in nT (1 mG = 100 nT).
    assert trial.n_samples == 300 and trial.units == "nT" and trial.trial_id == rec.trial_id
    np.testing.assert_allclose(trial.time_s, cols["time"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(trial.mag[:, 1], cols["mag_y"] * 100)
    # gps_valid was absent: derived as "a course is present", like TrialData.from_columns.
    np.testing.assert_array_equal(trial.gps_valid, np.isfinite(cols["gps_course_deg"]))
    assert np.isnan(trial.depth_m).all()


def test_empty_fields_and_nan_are_both_missing(store, tmp_path):
    header = "time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg,gps_valid"
    lines = [header, "1622541600,1,2,3,0,0,36.5,49.7,true", "1622541601,NaN,2,3,0,0,,,", "1622541602,,2,3,0,0,nan,49.7,0"]
    rec = store.trials.ingest_file(write_lines(tmp_path / "gaps.csv", lines), vehicle_id="AUV-01", kind="mission")
    table = store.trials.table(rec.trial_id)
    assert table.schema.equals(TRIAL_SCHEMA)
    assert table.column("mag_x").to_pylist() == [1.0, None, None]
    assert table.column("lat_deg").null_count == 2
    assert table.column("gps_valid").to_pylist() == [True, None, False]
    assert store.trials.load(rec.trial_id).gps_valid.tolist() == [True, False, False]


def test_iso_times(store, tmp_path):
    header = "time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg"
    lines = [header] + [f"2021-06-01T10:00:0{i}.250Z,1,2,3,0,0,36.5,49.7" for i in range(5)]
    rec = store.trials.ingest_file(write_lines(tmp_path / "iso.csv", lines), vehicle_id="AUV-01", kind="validation")
    assert rec.start_time == "2021-06-01T10:00:00.250Z"
    assert store.trials.load(rec.trial_id).time_s[0] == pytest.approx(1622541600.25)


def test_parquet_with_nan_and_other_types(store, tmp_path):
    cols = trial_columns(100)
    cols["mag_x"][5] = np.nan
    table = pa.table(cols).set_column(0, "time", pa.array((cols["time"] * 1e9).astype("int64"), pa.timestamp("ns")))
    table = table.set_column(1, "mag_x", table.column("mag_x").cast(pa.float32()))
    path = tmp_path / "log.parquet"
    pq.write_table(table, path, compression="snappy")
    rec = store.trials.ingest_file(path, vehicle_id="AUV-02", kind="out_and_back")
    stored = store.trials.table(rec.trial_id)
    assert stored.column("mag_x").null_count == 1 and stored.num_rows == 100


def test_canonical_parquet_keeps_its_data_and_its_hash(store, tmp_path):
    # Rewritten, not copied: the stored file's footer carries the catalog's facts (issue 13).
    batch = ingest_module.conform_batch(pa.table(trial_columns(100)), "x", 0)
    table = pa.Table.from_batches([batch]).cast(TRIAL_SCHEMA)
    path = tmp_path / "canonical.parquet"
    pq.write_table(table, path, compression="zstd")
    rec = store.trials.ingest_file(path, vehicle_id="AUV-02", kind="calibration")
    assert store.trials.table(rec.trial_id).equals(table)
    assert rec.content_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert ingest_module.read_trial_file_facts(store.trials.path(rec.trial_id))["content_sha256"] == rec.content_sha256


def test_same_file_twice_is_one_trial(store, tmp_path):
    path = write_csv(tmp_path / "a.csv", trial_columns(50))
    first = store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration")
    copy = tmp_path / "renamed.csv"
    copy.write_bytes(path.read_bytes())
    again = store.trials.ingest_file(copy, vehicle_id="AUV-01", kind="calibration")
    assert first.created and not again.created and again.trial_id == first.trial_id
    assert store.trials.list()[1] == 1
    assert len(list((store.home / "trials").rglob("*.parquet"))) == 1
    assert list((store.home / "tmp").iterdir()) == []


def test_same_file_for_another_vehicle_is_refused(store, tmp_path):
    path = write_csv(tmp_path / "a.csv", trial_columns(50))
    store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration")
    with pytest.raises(ConflictError, match="already stored as trial t_.* of vehicle AUV-01"):
        store.trials.ingest_file(path, vehicle_id="AUV-02", kind="calibration")
    with pytest.raises(ConflictError, match="of kind 'calibration', not 'mission'"):
        store.trials.ingest_file(path, vehicle_id="AUV-01", kind="mission")


def test_layout_is_partitioned_by_vehicle_and_trial(store, tmp_path):
    rec = store.trials.ingest_file(write_csv(tmp_path / "a.csv", trial_columns(50)), vehicle_id="AUV-01",
                            kind="calibration")
    path = store.home / "trials" / "vehicle=AUV-01" / f"trial={rec.trial_id}" / "part-0.parquet"
    assert path.is_file() and rec.data_path == f"trials/vehicle=AUV-01/trial={rec.trial_id}"
    meta = pq.ParquetFile(path).metadata
    assert meta.row_group(0).column(0).compression == "ZSTD"
    dataset = pq.ParquetDataset(store.home / "trials", partitioning="hive")
    assert dataset.read().column("trial").to_pylist()[0] == rec.trial_id


def test_multi_chunk_csv_matches_single_chunk(tmp_path, monkeypatch):
    cols = trial_columns(2000)
    path = write_csv(tmp_path / "long.csv", cols)
    one = Store.open(tmp_path / "one").trials.ingest_file(path, vehicle_id="V1", kind="mission")
    monkeypatch.setattr(ingest_module, "CSV_CHUNK_BYTES", 4096)
    many_store = Store.open(tmp_path / "many")
    many = many_store.trials.ingest_file(path, vehicle_id="V1", kind="mission")
    assert one.content_sha256 == many.content_sha256 and many.n_rows == 2000
    assert len(pq.ParquetFile(many_store.trials.path(many.trial_id)).metadata.to_dict()["row_groups"]) > 1
    assert Store.open(tmp_path / "one").trials.table(one.trial_id).equals(many_store.trials.table(many.trial_id))


def test_ingest_table_with_metadata_and_hash(store):
    cols = trial_columns(40)
    table = pa.table(cols)
    rec = store.trials.ingest_table(table, vehicle_id="AUV-03", kind="mission", source_name="../../flight 7.BIN",
                             content_hash="ab" * 32, metadata={"compass_offsets": [1, 2, 3], "gain": np.float64(1.5)})
    assert rec.trial_id == "t_" + "ab" * 8 and rec.source_name == "flight 7.BIN"
    assert {k: rec.metadata[k] for k in ("compass_offsets", "gain")} == {"compass_offsets": [1, 2, 3], "gain": 1.5}
    assert rec.metadata["field_check"]["status"].startswith("not checked: counts")  # issue 24: units checks
    assert store.trials.load(rec.trial_id).extra == rec.metadata
    again = store.trials.ingest_table(table, vehicle_id="AUV-03", kind="mission", content_hash="ab" * 32)
    assert not again.created
    no_hash = store.trials.ingest_table(table.slice(0, 30), vehicle_id="AUV-03", kind="mission")
    assert no_hash.created and no_hash.n_rows == 30


def test_units_default_and_refusal(store, tmp_path):
    path = write_csv(tmp_path / "a.csv", trial_columns(20))
    assert store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration").units == "counts"
    with pytest.raises(InvalidUnitsError, match="units .. are not one of"):
        store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration", units="")
    with pytest.raises(StoreError, match="trial kind must be one of"):
        store.trials.ingest_file(path, vehicle_id="AUV-01", kind="spin")
    assert store.trials.list()[1] == 1  # only the first, accepted ingest was stored


from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

finite = st.floats(-1e6, 1e6, allow_nan=False, width=64)
maybe_missing = st.one_of(finite, st.just(float("nan")))


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 40), data=st.data())
def test_csv_round_trip_property(tmp_path_factory, n, data):
    """Whatever finite values (and NaN) a valid log holds, CSV ingest gives them back exactly."""
    store = Store.open(tmp_path_factory.mktemp("home"))
    steps = data.draw(arrays(np.float64, n, elements=st.floats(0.001, 100.0)))
    cols = {"time": 1_600_000_000.0 + np.round(np.cumsum(steps), 3)}
    for name in ("mag_x", "mag_y", "mag_z", "depth_m"):
        cols[name] = data.draw(arrays(np.float64, n, elements=maybe_missing))
    for k, name in enumerate(("mag_x", "mag_y", "mag_z")):  # a working sensor (issue 24's health checks)
        cols[name] = cols[name] + np.arange(n) * (k + 1)
        cols[name][k % n] = 1.0 + k
    for name, limit in (("roll_deg", 90.0), ("pitch_deg", 90.0), ("lat_deg", 90.0), ("lon_deg", 180.0)):
        cols[name] = data.draw(arrays(np.float64, n, elements=st.floats(-limit, limit)))
    path = write_csv(tmp_path_factory.mktemp("in") / "p.csv", cols)
    # A vehicle of its own per example: on the PostgreSQL catalog the examples share one catalog,
    # and one vehicle's trials in counts must share one scale (issue 24's counts check).
    vehicle = "P-" + uuid.uuid4().hex[:12]
    trial = store.trials.load(store.trials.ingest_file(path, vehicle_id=vehicle, kind="mission").trial_id)
    np.testing.assert_array_equal(trial.mag[:, 0], cols["mag_x"])  # NaN stays missing (NaN)
    np.testing.assert_array_equal(trial.depth_m, cols["depth_m"])
    np.testing.assert_allclose(trial.time_s, cols["time"], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(trial.lon_deg, cols["lon_deg"])
