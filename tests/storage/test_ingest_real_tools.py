"""Issue 15 item 6: trial logs as real tools write them are ingested, not refused.

Every file here is written by the tool itself (pyarrow.csv.write_csv, DuckDB's COPY … TO,
pandas, pyarrow's gzip/zstd streams) and then ingested; the stored rows are compared with
the values written. Extra columns are kept, listed in the trial's metadata and queryable
through the samples view.
"""

from __future__ import annotations

import datetime as dt

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest

from storage_helpers import Store, trial_columns, write_lines
from storage import IngestError
from storage import ingest as ingest_module

T0_US = 1_622_556_000_000_000  # 2021-06-01T14:00:00Z [µs]


def _table(n: int = 50, *, extra: bool = False, seed: int = 0) -> pa.Table:
    """A trial with times as timestamp[ns, UTC] 0.25 s apart (what a logger's Arrow table holds)."""
    cols = trial_columns(n, seed=seed)
    times = pa.array((T0_US + np.arange(n) * 250_000) * 1000, pa.timestamp("ns", tz="UTC"))
    table = pa.table(cols).set_column(0, "time", times)
    if extra:
        table = table.append_column("water_temp_c", pa.array(np.round(12 + np.arange(n) * 0.01, 3)))
        table = table.append_column("note", pa.array([f"leg {i // 10}" for i in range(n)]))
    return table


def _stored_times_us(store: Store, trial_id: str) -> np.ndarray:
    return store.trials.table(trial_id).column("time").cast(pa.int64()).to_numpy()


def _expected_us(n: int) -> np.ndarray:
    return T0_US + np.arange(n) * 250_000


def test_pyarrow_write_csv_with_nanosecond_utc_times(store, tmp_path):
    path = tmp_path / "pyarrow.csv"
    pcsv.write_csv(_table(), path)
    assert "2021-06-01 14:00:00.000000000Z" in path.read_text().splitlines()[1]  # what pyarrow writes
    rec = store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration", units="counts")
    assert rec.n_rows == 50 and rec.start_time == "2021-06-01T14:00:00.000Z"
    np.testing.assert_array_equal(_stored_times_us(store, rec.trial_id), _expected_us(50))
    np.testing.assert_array_equal(store.trials.table(rec.trial_id).column("mag_x").to_numpy(),
                                  _table().column("mag_x").to_numpy())


def test_duckdb_copy_to_csv(store, tmp_path):
    path = tmp_path / "duckdb.csv"
    con = duckdb.connect()
    con.execute("SET TimeZone = 'UTC'")
    src = _table()  # noqa: F841  (read by DuckDB's replacement scan)
    con.execute(f"COPY (SELECT * FROM src ORDER BY time) TO '{path}' (HEADER, DELIMITER ',')")
    con.close()
    assert path.read_text().splitlines()[1].startswith("2021-06-01 14:00:00+00,")  # what DuckDB writes
    rec = store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration")
    np.testing.assert_array_equal(_stored_times_us(store, rec.trial_id), _expected_us(50))


@pytest.mark.parametrize("form, offset_us", [
    ("2021-06-01T14:00:{s:02d}Z", 0),
    ("2021-06-01 14:00:{s:02d}+00", 0),
    ("2021-06-01T14:00:{s:02d}+00:00", 0),
    ("2021-06-01 14:00:{s:02d}+0000", 0),
    ("2021-06-01 14:00:{s:02d}.5Z", 500_000),
    ("2021-06-01T14:00:{s:02d}.250000+00:00", 250_000),
    ("2021-06-01 14:00:{s:02d}.123456789Z", 123_456),
    ("2021-06-01T14:00:{s:02d}.123456789012Z", 123_456),       # more digits than nanoseconds
    ("2021-06-01 16:00:{s:02d}.75+02:00", 750_000),             # another zone: converted to UTC
    ("2021-06-01T14:00:{s:02d}.75", 750_000),                   # no zone: UTC
    ("2021-06-01 14:00:{s:02d}.000000000", 0),
])
def test_iso_time_forms(store, tmp_path, form, offset_us):
    lines = ["time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg"]
    lines += [form.format(s=s) + ",1,2,3,0,0,36.5,49.7" for s in range(6)]
    rec = store.trials.ingest_file(write_lines(tmp_path / "t.csv", lines), vehicle_id="AUV-01", kind="validation")
    np.testing.assert_array_equal(_stored_times_us(store, rec.trial_id), T0_US + offset_us + np.arange(6) * 1_000_000)


def test_time_forms_changing_within_a_file(store, tmp_path):
    lines = ["time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg",
             "2021-06-01T14:00:00Z,1,2,3,0,0,36.5,49.7",
             "2021-06-01 14:00:01.5+00,1,2,3,0,0,36.5,49.7",
             "2021-06-01T14:00:02.123456789123+0000,1,2,3,0,0,36.5,49.7"]
    rec = store.trials.ingest_file(write_lines(tmp_path / "mixed.csv", lines), vehicle_id="AUV-01", kind="validation")
    np.testing.assert_array_equal(_stored_times_us(store, rec.trial_id), T0_US + np.array([0, 1_500_000, 2_123_456]))


def test_a_time_that_is_no_time_is_still_refused(store, tmp_path):
    lines = ["time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg",
             "2021-06-01 14:00:00+00,1,2,3,0,0,36.5,49.7", "yesterday noon,1,2,3,0,0,36.5,49.7"]
    with pytest.raises(IngestError) as info:
        store.trials.ingest_file(write_lines(tmp_path / "bad.csv", lines), vehicle_id="AUV-01", kind="validation")
    assert info.value.column == "time" and info.value.row == 2 and info.value.value == "yesterday noon"


def test_columns_in_any_order(store, tmp_path):
    table = _table()
    shuffled = table.select(list(reversed(table.column_names)))
    path = tmp_path / "reversed.csv"
    pcsv.write_csv(shuffled, path)
    assert path.read_text().startswith('"gps_course_deg","lon_deg"')
    rec = store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration")
    stored = store.trials.table(rec.trial_id)
    for name in ("mag_x", "mag_y", "mag_z", "lat_deg", "gps_course_deg"):
        np.testing.assert_array_equal(stored.column(name).to_numpy(zero_copy_only=False),
                                      table.column(name).to_numpy(zero_copy_only=False))


def test_extra_columns_are_kept_listed_and_queryable(store, tmp_path):
    path = tmp_path / "with-extras.csv"
    pcsv.write_csv(_table(extra=True), path)
    rec = store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration")
    assert rec.metadata["extra_columns"] == [{"name": "water_temp_c", "type": "double"},
                                             {"name": "note", "type": "string"}]
    stored = pq.read_table(store.trials.path(rec.trial_id))
    assert stored.column_names[-2:] == ["water_temp_c", "note"]
    np.testing.assert_array_equal(stored.column("water_temp_c").to_numpy(), np.round(12 + np.arange(50) * 0.01, 3))
    # Through the samples view, next to a trial without the column.
    other = tmp_path / "plain.csv"
    pcsv.write_csv(_table(seed=1).set_column(0, "time", pa.array((T0_US + 10**9 + np.arange(50) * 250_000) * 1000,
                                                                 pa.timestamp("ns", tz="UTC"))), other)
    plain = store.trials.ingest_file(other, vehicle_id="AUV-02", kind="calibration")
    result = store.sql("SELECT trial_id, count(water_temp_c) AS n, max(water_temp_c) AS hi, "
                       "count(DISTINCT note) AS legs, count(*) AS rows FROM samples GROUP BY ALL ORDER BY trial_id")
    by_trial = {r["trial_id"]: r for r in result.to_pylist()}
    assert by_trial[rec.trial_id] == {"trial_id": rec.trial_id, "n": 50, "hi": pytest.approx(12.49), "legs": 5,
                                      "rows": 50}
    assert by_trial[plain.trial_id]["n"] == 0 and by_trial[plain.trial_id]["rows"] == 50
    # The numerics see the contract only.
    assert store.trials.load(rec.trial_id).n_samples == 50


def test_extra_column_typed_across_chunks(tmp_path, monkeypatch):
    """Whole numbers in the first chunk, decimals later: stored as float64, every value kept."""
    n = 400
    table = _table(n).append_column("water_temp_c", pa.array(np.where(np.arange(n) < 200, 12.0, 12.5)))
    path = tmp_path / "chunks.csv"
    pcsv.write_csv(table, path)
    assert ",12," in path.read_text().splitlines()[1] + ","  # pyarrow writes 12.0 as "12"
    monkeypatch.setattr(ingest_module, "CSV_CHUNK_BYTES", 8192)
    store = Store.open(tmp_path / "home")
    rec = store.trials.ingest_file(path, vehicle_id="AUV-01", kind="mission")
    stored = pq.read_table(store.trials.path(rec.trial_id))
    assert stored.schema.field("water_temp_c").type == pa.float64()
    np.testing.assert_array_equal(stored.column("water_temp_c").to_numpy(), table.column("water_temp_c").to_numpy())


def test_reserved_and_empty_column_names_are_renamed(store, tmp_path):
    lines = ["time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg,vehicle,"]
    lines += [f"{1_622_541_600 + i},1,2,3,0,0,36.5,49.7,AUV-X," for i in range(3)]
    rec = store.trials.ingest_file(write_lines(tmp_path / "odd.csv", lines), vehicle_id="AUV-01", kind="validation")
    assert [c["name"] for c in rec.metadata["extra_columns"]] == ["vehicle_src", "unnamed_9"]
    assert store.sql("SELECT DISTINCT vehicle_id, vehicle_src FROM samples").to_pylist() == [
        {"vehicle_id": "AUV-01", "vehicle_src": "AUV-X"}]


def test_misspelled_contract_column_is_still_refused(store, tmp_path):
    lines = ["time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg,Depth_M",
             "1622541600,1,2,3,0,0,36.5,49.7,3"]
    with pytest.raises(IngestError, match="did you mean 'depth_m'"):
        store.trials.ingest_file(write_lines(tmp_path / "typo.csv", lines), vehicle_id="AUV-01", kind="validation")


@pytest.mark.parametrize("suffix, codec", [(".csv.gz", "gzip"), (".csv.zst", "zstd")])
def test_compressed_csv(store, tmp_path, suffix, codec):
    table = _table(extra=True)
    plain = tmp_path / "plain.csv"
    pcsv.write_csv(table, plain)
    packed = tmp_path / f"log{suffix}"
    with pa.CompressedOutputStream(str(packed), codec) as out:
        pcsv.write_csv(table, out)
    assert packed.read_bytes()[:2] != b"ti"  # really compressed
    rec = store.trials.ingest_file(packed, vehicle_id="AUV-01", kind="calibration", units="mG")
    assert rec.created and rec.n_rows == 50 and rec.metadata["extra_columns"][0]["name"] == "water_temp_c"
    np.testing.assert_array_equal(_stored_times_us(store, rec.trial_id), _expected_us(50))
    # The trial is its CSV text: the same log uncompressed is the same trial.
    again = store.trials.ingest_file(plain, vehicle_id="AUV-01", kind="calibration", units="mG")
    assert again.trial_id == rec.trial_id and not again.created


def test_compressed_csv_under_a_name_without_extension(store, tmp_path):
    """An upload's temporary file has no extension: the compression is told by the first bytes."""
    packed = tmp_path / "upload-123"
    with pa.CompressedOutputStream(str(packed), "gzip") as out:
        pcsv.write_csv(_table(), out)
    assert store.trials.ingest_file(packed, vehicle_id="AUV-01", kind="calibration", source_name="run.csv.gz").n_rows == 50


def test_damaged_gzip_is_refused_in_one_line(store, tmp_path):
    packed = tmp_path / "log.csv.gz"
    with pa.CompressedOutputStream(str(packed), "gzip") as out:
        pcsv.write_csv(_table(2000), out)
    packed.write_bytes(packed.read_bytes()[: packed.stat().st_size // 2])
    with pytest.raises(IngestError) as info:
        store.trials.ingest_file(packed, vehicle_id="AUV-01", kind="calibration")
    assert "\n" not in str(info.value) and "log.csv.gz" in str(info.value)
    assert store.trials.list()[1] == 0


def test_pandas_to_csv_with_and_without_index(store, tmp_path):
    pd = pytest.importorskip("pandas")
    frame = _table(extra=True).to_pandas()
    with_index, without = tmp_path / "pandas-index.csv", tmp_path / "pandas.csv"
    frame.to_csv(with_index)
    frame.to_csv(without, index=False)
    a = store.trials.ingest_file(without, vehicle_id="AUV-01", kind="calibration")
    b = store.trials.ingest_file(with_index, vehicle_id="AUV-01", kind="calibration")
    np.testing.assert_array_equal(_stored_times_us(store, a.trial_id), _expected_us(50))
    np.testing.assert_array_equal(_stored_times_us(store, b.trial_id), _expected_us(50))
    assert [c["name"] for c in b.metadata["extra_columns"]] == ["unnamed_0", "water_temp_c", "note"]
    assert pd.__version__  # pandas itself wrote these files


def test_excel_bom_and_crlf(store, tmp_path):
    path = tmp_path / "excel.csv"
    lines = ["time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg,water_temp_c"]
    lines += [f"2021-06-01 14:00:0{i}Z,1,2,3,0,0,36.5,49.7,11.5" for i in range(4)]
    path.write_bytes(b"\xef\xbb\xbf" + "\r\n".join(lines).encode() + b"\r\n")
    rec = store.trials.ingest_file(path, vehicle_id="AUV-01", kind="validation")
    assert rec.n_rows == 4 and rec.metadata["extra_columns"] == [{"name": "water_temp_c", "type": "double"}]
    np.testing.assert_array_equal(_stored_times_us(store, rec.trial_id), T0_US + np.arange(4) * 1_000_000)


@pytest.mark.parametrize("unit", ["ns", "ms", "epoch"])
def test_parquet_times_and_extra_columns(store, tmp_path, unit):
    table = _table(extra=True)
    if unit == "epoch":
        times = pa.array(_expected_us(50) / 1e6)
    else:
        times = table.column("time").cast(pa.timestamp(unit))  # naive: UTC
    path = tmp_path / f"{unit}.parquet"
    pq.write_table(table.set_column(0, "time", times), path)
    rec = store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration")
    np.testing.assert_array_equal(_stored_times_us(store, rec.trial_id), _expected_us(50))
    assert [c["name"] for c in rec.metadata["extra_columns"]] == ["water_temp_c", "note"]
    assert store.sql("SELECT count(note) AS n FROM samples").column("n").to_pylist() == [50]


def test_ingest_stays_streamed_with_extra_columns(tmp_path, monkeypatch):
    """Many chunks, one schema: the staged file has the extra column in every row group."""
    monkeypatch.setattr(ingest_module, "CSV_CHUNK_BYTES", 4096)
    path = tmp_path / "long.csv"
    pcsv.write_csv(_table(1000, extra=True), path)
    store = Store.open(tmp_path / "home")
    rec = store.trials.ingest_file(path, vehicle_id="AUV-01", kind="mission")
    meta = pq.ParquetFile(store.trials.path(rec.trial_id)).metadata
    assert meta.num_row_groups > 1 and meta.num_rows == 1000
    assert dt.datetime.fromisoformat(rec.end_time.replace("Z", "+00:00")).timestamp() * 1e6 == _expected_us(1000)[-1]


def test_text_in_a_numeric_extra_column_of_a_later_chunk_is_refused_in_one_line(tmp_path, monkeypatch):
    """An extra column keeps the type of its first chunk; a later contradiction names column and row."""
    n = 400
    table = _table(n).append_column("water_temp_c", pa.array([str(12 + i * 0.01) for i in range(n - 1)] + ["n/a?"]))
    path = tmp_path / "late-text.csv"
    pcsv.write_csv(table, path)
    monkeypatch.setattr(ingest_module, "CSV_CHUNK_BYTES", 8192)
    store = Store.open(tmp_path / "home")
    with pytest.raises(IngestError) as info:
        store.trials.ingest_file(path, vehicle_id="AUV-01", kind="mission")
    e = info.value
    assert e.column == "water_temp_c" and e.row == n and e.value == "n/a?" and "\n" not in str(e)
    assert "extra column" in str(e) and store.trials.list()[1] == 0


def test_a_specific_extra_column_check_hooks_in(store, tmp_path, monkeypatch):
    """The seam for channel-specific validation (e.g. thruster currents): it sees every batch."""
    import pyarrow.compute as pc

    def no_negative_current(arr, name, label, row_offset):
        values = pc.cast(arr, pa.float64())
        bad = pc.less(values, 0).to_numpy(zero_copy_only=False)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise IngestError("is a negative current", file=label, column=name, row=row_offset + i + 1,
                              value=values[i].as_py())
        return values

    monkeypatch.setattr(ingest_module, "EXTRA_COLUMN_CHECKS", [])
    ingest_module.register_extra_column_check(lambda n: n.startswith("current_") and n.endswith("_a"),
                                              no_negative_current)
    table = _table().append_column("current_port_a", pa.array([1.5] * 49 + [-0.5]))
    path = tmp_path / "currents.csv"
    pcsv.write_csv(table, path)
    with pytest.raises(IngestError) as info:
        store.trials.ingest_file(path, vehicle_id="AUV-01", kind="mission")
    assert info.value.column == "current_port_a" and info.value.row == 50
    pcsv.write_csv(_table().append_column("current_port_a", pa.array([1.5] * 50)), path)
    assert store.trials.ingest_file(path, vehicle_id="AUV-01", kind="mission").metadata["extra_columns"] == [
        {"name": "current_port_a", "type": "double"}]
