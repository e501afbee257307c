"""Every refusal of issue 3 item 2: the message names file, column, data row and value; nothing stays."""

from __future__ import annotations

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from fleet.messages import safe_error_text
from storage_helpers import assert_nothing_stored, trial_columns, write_lines
from storage import IngestError
from storage import ingest as ingest_module

HEADER = "time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg"


def rows(n=5, t0=1_622_541_600.0):
    return [f"{t0 + i},1,2,3,10,5,36.5,49.7" for i in range(n)]


def refuse(store, path, **kw) -> IngestError:
    with pytest.raises(IngestError) as info:
        store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration", **kw)
    assert_nothing_stored(store)
    assert str(path.name) in str(info.value)
    return info.value


def test_missing_column(store, tmp_path):
    path = write_lines(tmp_path / "nolon.csv", [HEADER.replace(",lon_deg", "")] + [r.rsplit(",", 1)[0] for r in rows()])
    e = refuse(store, path)
    assert e.column == "lon_deg" and "required column is missing" in str(e)


def test_misspelled_column_suggests_the_name(store, tmp_path):
    path = write_lines(tmp_path / "typo.csv", [HEADER.replace("mag_y", "mag_Y")] + rows())
    e = refuse(store, path)
    assert e.column == "mag_Y" and "did you mean 'mag_y'?" in str(e)


def test_duplicate_column(store, tmp_path):
    path = write_lines(tmp_path / "dup.csv", [HEADER + ",mag_x"] + [r + ",1" for r in rows()])
    assert "appears twice" in str(refuse(store, path))


def test_text_in_number_column(store, tmp_path):
    lines = rows(8)
    lines[5] = lines[5].replace(",2,3,", ",abc,3,")
    e = refuse(store, write_lines(tmp_path / "text.csv", [HEADER] + lines))
    assert (e.column, e.row, e.value) == ("mag_y", 6, "abc")
    assert "column 'mag_y', data row 6, value 'abc': is not a number" in str(e)


def test_text_in_number_column_of_a_later_chunk(store, tmp_path, monkeypatch):
    monkeypatch.setattr(ingest_module, "CSV_CHUNK_BYTES", 256)
    lines = rows(100)
    lines[70] = lines[70].replace(",36.5,", ",north,")
    e = refuse(store, write_lines(tmp_path / "late.csv", [HEADER] + lines))
    assert (e.column, e.row, e.value) == ("lat_deg", 71, "north")


def test_time_not_strictly_increasing(store, tmp_path):
    lines = rows(6)
    lines[3] = lines[2]
    e = refuse(store, write_lines(tmp_path / "repeat.csv", [HEADER] + lines))
    assert (e.column, e.row) == ("time", 4) and "not strictly increasing" in str(e)
    assert e.value == "2021-06-01T10:00:02.000000Z"


def test_time_backwards_across_chunks(store, tmp_path, monkeypatch):
    monkeypatch.setattr(ingest_module, "CSV_CHUNK_BYTES", 200)
    lines = rows(60)
    lines[40] = lines[10]
    e = refuse(store, write_lines(tmp_path / "back.csv", [HEADER] + lines))
    assert (e.column, e.row) == ("time", 41)


def test_time_missing(store, tmp_path):
    lines = rows(4)
    lines[2] = "," + lines[2].split(",", 1)[1]
    e = refuse(store, write_lines(tmp_path / "notime.csv", [HEADER] + lines))
    assert (e.column, e.row) == ("time", 3) and "missing" in str(e)


def test_time_in_milliseconds(store, tmp_path):
    e = refuse(store, write_lines(tmp_path / "ms.csv", [HEADER] + rows(3, t0=1_622_541_600_000.0)))
    assert (e.column, e.row) == ("time", 1) and "epoch" in str(e)


@pytest.mark.parametrize("column,value,limits", [("roll_deg", "180.5", "[-180, 180]"),
                                                 ("pitch_deg", "-90.01", "[-90, 90]")])
def test_attitude_out_of_range(store, tmp_path, column, value, limits):
    lines = rows(5)
    fields = lines[3].split(",")
    fields[HEADER.split(",").index(column)] = value
    lines[3] = ",".join(fields)
    e = refuse(store, write_lines(tmp_path / "tilt.csv", [HEADER] + lines))
    assert (e.column, e.row, e.value) == (column, 4, float(value))
    assert f"outside {limits} degrees" in str(e)


def test_roll_beyond_90_and_any_yaw_are_attitudes(store, tmp_path):
    """Issue 24 item 4: Euler roll spans ±180° (a tumbled vehicle); yaw is wrapped into [0, 360)."""
    lines = [f"{1_622_541_600.0 + i},1,2,3,{roll},5,36.5,49.7,{yaw}"
             for i, (roll, yaw) in enumerate([(152.6, -90.0), (-179.5, 450.0), (90.5, 359.0), (0.0, 720.5)])]
    path = write_lines(tmp_path / "tumbled.csv", [HEADER + ",yaw_deg"] + lines)
    trial = store.trials.load(store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration").trial_id)
    assert trial.roll_deg.tolist() == [152.6, -179.5, 90.5, 0.0]
    assert trial.yaw_deg.tolist() == [270.0, 90.0, 359.0, 0.5]


@pytest.mark.parametrize("column,value", [("lat_deg", "91"), ("lon_deg", "-180.5")])
def test_position_out_of_range(store, tmp_path, column, value):
    lines = rows(5)
    fields = lines[1].split(",")
    fields[HEADER.split(",").index(column)] = value
    lines[1] = ",".join(fields)
    e = refuse(store, write_lines(tmp_path / "pos.csv", [HEADER] + lines))
    assert (e.column, e.row, e.value) == (column, 2, float(value))


def test_empty_file(store, tmp_path):
    path = tmp_path / "empty.csv"
    path.write_bytes(b"")
    assert "the file is empty" in str(refuse(store, path))


def test_header_only(store, tmp_path):
    assert "no data rows" in str(refuse(store, write_lines(tmp_path / "header.csv", [HEADER])))


def test_ragged_line(store, tmp_path):
    lines = rows(6)
    lines[4] = lines[4].rsplit(",", 3)[0]
    e = refuse(store, write_lines(tmp_path / "cut.csv", [HEADER] + lines))
    assert e.row == 5 and "has 5 fields, the header has 8" in str(e)


def test_not_csv_binary(store, tmp_path):
    path = tmp_path / "photo.csv"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256)) * 4)
    assert "is not a CSV text file" in str(refuse(store, path))


def test_not_csv_text(store, tmp_path):
    path = write_lines(tmp_path / "notes.csv", ["Dear team,", "the trial went well."])
    e = refuse(store, path)
    # Not a trial log: the file's name and line, none of its words (issue 25 item 6).
    assert "notes.csv: line 1: does not look like a trial log" in str(e)
    assert e.value is None and "Dear" not in str(e)


TOKEN = "mgc_Zq8LrT5vXw2yB9nK4pD7sF1hJ6mC3aE0gUoIiQxx"  # 46 characters, as the attack's token file


@pytest.mark.parametrize("lines", [[TOKEN], [f"token: {TOKEN}"], [f"TOKEN={TOKEN}"], [f"user;{TOKEN}"],
                                   ["user,password", f"admin,{TOKEN}"]])
def test_a_file_that_is_no_trial_log_gives_none_of_its_characters(store, tmp_path, lines):
    path = write_lines(tmp_path / "token.csv", lines)
    e = refuse(store, path)
    for text in (str(e), safe_error_text(e)):
        assert "token.csv: line 1: does not look like a trial log" in text
        assert not any(TOKEN[i:i + 4] in text for i in range(len(TOKEN) - 3)), text


def test_semicolon_separated(store, tmp_path):
    path = write_lines(tmp_path / "semi.csv", [HEADER.replace(",", ";")] + [r.replace(",", ";") for r in rows()])
    assert "separated by ';'" in str(refuse(store, path))


def test_truncated_parquet(store, tmp_path):
    good = tmp_path / "good.parquet"
    pq.write_table(pa.table(trial_columns(500)), good)
    data = good.read_bytes()
    path = tmp_path / "truncated.parquet"
    path.write_bytes(data[: len(data) // 2])
    assert "truncated Parquet file" in str(refuse(store, path))


def test_corrupt_parquet(store, tmp_path):
    good = tmp_path / "good.parquet"
    pq.write_table(pa.table(trial_columns(2000)), good, compression="zstd")
    data = bytearray(good.read_bytes())
    for i in range(100, len(data) - 2000, 7):  # damage the column chunks, keep the footer
        data[i] ^= 0x5A
    path = tmp_path / "corrupt.parquet"
    path.write_bytes(bytes(data))
    assert "corrupt Parquet file" in str(refuse(store, path))


def test_parquet_named_file_that_is_csv(store, tmp_path):
    path = write_lines(tmp_path / "really_csv.parquet", [HEADER] + rows())
    assert "is not a Parquet file" in str(refuse(store, path))


def test_parquet_text_in_number_column(store, tmp_path):
    cols = trial_columns(50)
    cols["mag_z"] = [str(v) for v in cols["mag_z"]]
    cols["mag_z"][17] = "n/a?"
    path = tmp_path / "strings.parquet"
    pq.write_table(pa.table(cols), path)
    e = refuse(store, path)
    assert (e.column, e.row, e.value) == ("mag_z", 18, "n/a?")


def test_parquet_attitude_out_of_range(store, tmp_path):
    cols = trial_columns(50)
    cols["pitch_deg"][33] = 120.0
    path = tmp_path / "pitch.parquet"
    pq.write_table(pa.table(cols), path)
    e = refuse(store, path)
    assert (e.column, e.row, e.value) == ("pitch_deg", 34, 120.0)


def test_refusal_of_a_table(store):
    cols = trial_columns(20)
    cols["time"] = cols["time"][::-1].copy()
    with pytest.raises(IngestError) as info:
        store.trials.ingest_table(pa.table(cols), vehicle_id="AUV-01", kind="mission", source_name="flight.BIN")
    assert "flight.BIN" in str(info.value) and info.value.row == 2
    assert_nothing_stored(store)


def test_missing_file(store, tmp_path):
    with pytest.raises(IngestError, match="does not exist"):
        store.trials.ingest_file(tmp_path / "nope.csv", vehicle_id="AUV-01", kind="calibration")
    assert_nothing_stored(store)


@pytest.mark.parametrize("where", ["header", "data row"])
def test_a_field_over_the_csv_modules_limit_is_a_one_line_refusal(store, tmp_path, where):
    """Issue 25 item 7: a field over 131,072 characters raised the csv module's own error (a traceback)."""
    long_field = "x" * 140_000
    header = HEADER + ("," + long_field if where == "header" else ",note")
    lines = [header] + [r + ",ok" for r in rows()]
    if where == "data row":
        lines[3] = lines[3].rsplit(",", 1)[0] + "," + long_field + ",one field too many"
    path = write_lines(tmp_path / "long.csv", lines)
    e = refuse(store, path)
    assert isinstance(e, IngestError)
    expected = "line 1 (the header)" if where == "header" else "data row 3"
    assert f"long.csv: {expected}: a field is longer than 131,072 characters" in str(e)
    assert "xxxx" not in str(e)


def test_time_backwards_exactly_at_a_chunk_boundary(store, tmp_path):
    # The reader's own chunking (storage.ingest.CSV_CHUNK_BYTES, 16 MiB, cut at the line end
    # before it) decides where a chunk ends: the file is made of rows of one width, the first
    # chunk's row count read from the reader, and the backward step put on the next chunk's
    # first row, where only the time carried over from the previous chunk can catch it.
    n = 2 * ingest_module.CSV_CHUNK_BYTES // len(rows(1)[0]) + 1000
    lines = rows(n)
    path = write_lines(tmp_path / "boundary.csv", [HEADER] + lines)
    batches = ingest_module._CsvReader(path, path.name).batches()
    first_chunk_rows = next(batches).num_rows
    second_chunk_first_time = next(batches).column(0)[0].as_py()
    batches.close()
    assert 0 < first_chunk_rows < n - 1000
    assert second_chunk_first_time == float(lines[first_chunk_rows].split(",")[0])
    t_before = lines[first_chunk_rows - 1].split(",")[0]
    lines[first_chunk_rows] = lines[first_chunk_rows].replace(lines[first_chunk_rows].split(",")[0],
                                                              f"{float(t_before) - 1.0}", 1)
    assert len(set(map(len, lines))) == 1  # the step did not move the boundary
    e = refuse(store, write_lines(path, [HEADER] + lines))
    assert (e.column, e.row) == ("time", first_chunk_rows + 1) and "not strictly increasing" in str(e)
