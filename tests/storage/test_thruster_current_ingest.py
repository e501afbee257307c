"""Current channels in the trial contract (issue 16): ingest refuses bad currents with the
usual one-line message, and the ArduPilot import maps the battery current onto ``current_a``."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from storage_helpers import assert_nothing_stored, trial_columns, write_csv
from storage import IngestError
from storage.formats import read_log_table
from test_mavlink import BOOT_S, DataFlashWriter, mag_rows, simulate, write_bin, write_tlog


def _current_of_time(t_rel_s):
    """The synthetic battery current [A]: a slow ramp and a wave, never negative."""
    return 5.0 + 4.0 * np.sin(2 * np.pi * t_rel_s / 40.0) + 0.01 * t_rel_s


@pytest.fixture(scope="module")
def spin():
    return simulate(duration_s=120.0)


def _columns(n=300, **currents):
    cols = trial_columns(n)
    cols.update(currents)
    return cols


@pytest.mark.parametrize("name", ["current_a", "current_port_a", "current_bus_12v_a"])
def test_current_channels_are_accepted(store, tmp_path, name):
    cols = _columns()
    cols[name] = np.linspace(0.0, 30.0, 300)
    cols[name][0] = -0.3  # a current sensor's offset at rest: tolerated
    rec = store.trials.ingest_file(write_csv(tmp_path / "t.csv", cols), vehicle_id="AUV-01", kind="calibration")
    assert rec.created and rec.n_rows == 300


@pytest.mark.parametrize("value, row_value, problem", [
    (np.nan, "'NaN'", "is missing on a row with a magnetometer sample"),
    (-2.0, "-2.0", "is negative beyond the 0.5 A tolerance"),
    (1500.0, "1500.0", "exceeds 1000 A"),
])
def test_bad_current_is_refused_with_row_and_value(store, tmp_path, value, row_value, problem):
    cols = _columns()
    cols["current_stbd_a"] = np.full(300, 4.0)
    cols["current_stbd_a"][123] = value
    path = write_csv(tmp_path / "bad.csv", cols)
    with pytest.raises(IngestError) as info:
        store.trials.ingest_file(path, vehicle_id="AUV-01", kind="calibration")
    msg = str(info.value)
    assert msg.startswith(f"{path}: column 'current_stbd_a', data row 124, value {row_value}: {problem}")
    assert "\n" not in msg
    assert_nothing_stored(store)


def test_missing_current_where_there_is_no_magnetometer_sample_is_allowed(store, tmp_path):
    cols = _columns()
    cols["mag_x"][10] = cols["mag_y"][10] = cols["mag_z"][10] = np.nan
    cols["current_a"] = np.full(300, 3.0)
    cols["current_a"][10] = np.nan
    assert store.trials.ingest_file(write_csv(tmp_path / "t.csv", cols), vehicle_id="AUV-01", kind="calibration").created


def test_text_in_a_current_column_is_refused(store, tmp_path):
    lines = (tmp_path / "ok.csv")
    write_csv(lines, _columns(n=20, current_a=np.full(20, 2.0)))
    text = lines.read_text().splitlines()
    header = text[0].split(",")
    k = header.index('"current_a"') if '"current_a"' in header else header.index("current_a")
    row = text[6].split(",")
    row[k] = "lots"
    text[6] = ",".join(row)
    bad = tmp_path / "text.csv"
    bad.write_text("\n".join(text) + "\n")
    with pytest.raises(IngestError, match=r"column 'current_a', data row 6, value 'lots': is not a number"):
        store.trials.ingest_file(bad, vehicle_id="AUV-01", kind="calibration")


def _append_bat(path, sim, *, name="BAT", every=4, stop_at=None):
    """Append BAT (or CURR) messages to a DataFlash file written by test_mavlink.write_bin."""
    tr = sim.trial
    w = DataFlashWriter()
    w.define(70, name, "QBfffcf", "TimeUS,I,Volt,VoltR,Curr,Temp,CurrTot")
    out = bytes(w.out[w.out.index(b"\xa3\x95\x80", 3):])  # our FMT (not a second FMT-of-FMT)
    t0 = tr.time_s[0]
    for i in range(0, tr.n_samples if stop_at is None else stop_at, every):
        t_us = (tr.time_s[i] - t0 + BOOT_S) * 1e6
        for inst, scale in ((0, 1.0), (1, 0.25)):  # two battery monitors: the first is taken
            out += w.record(name, t_us, inst, 15.5, 15.6, scale * _current_of_time(tr.time_s[i] - t0), 20.0, 0.0)
    with open(path, "ab") as f:
        f.write(out)
    return path


@pytest.mark.parametrize("message", ["BAT", "CURR"])
def test_dataflash_battery_current_becomes_current_a(tmp_path, spin, message):
    path = _append_bat(write_bin(tmp_path / "00000001.BIN", spin), spin, name=message)
    table, md = read_log_table(path)
    assert table.schema.names[-1] == "current_a"
    rows = mag_rows(spin)
    want = _current_of_time(spin.trial.time_s[rows] - spin.trial.time_s[0])
    got = table.column("current_a").to_numpy()
    # Interpolated from 5 Hz onto the magnetometer times: within the float32 log and the curvature.
    np.testing.assert_allclose(got, want, atol=0.02)
    assert md["current_source"].startswith(f"{message}.Curr")
    assert "current_gaps" not in [w["code"] for w in md["warnings"]]


def test_dataflash_current_with_a_gap_is_left_out_with_a_warning(tmp_path, spin):
    path = _append_bat(write_bin(tmp_path / "00000002.BIN", spin), spin, stop_at=spin.trial.n_samples // 2)
    table, md = read_log_table(path)
    assert "current_a" not in table.schema.names
    (w,) = [w for w in md["warnings"] if w["code"] == "current_gaps"]
    assert "left out" in w["message"]


def test_tlog_battery_status_becomes_current_a(tmp_path, spin):
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    path = write_tlog(tmp_path / "flight.tlog", spin)

    class Sink:
        def write(self, b):
            pass

    mav = mavlink2.MAVLink(Sink(), srcSystem=1, srcComponent=1)
    tr = spin.trial
    t0 = tr.time_s[0]
    with open(path, "ab") as f:
        for i in range(0, tr.n_samples, 4):
            cur = int(round(_current_of_time(tr.time_s[i] - t0) * 100))
            msg = mav.battery_status_encode(0, 0, 0, 2000, [15500] + [65535] * 9, cur, -1, -1, 80)
            # The ground station received it 30 ms late, like the other packets (latency 10-50 ms).
            f.write(struct.pack(">Q", int(round((tr.time_s[i] + 0.03) * 1e6))) + msg.pack(mav))
    table, md = read_log_table(path)
    rows = mag_rows(spin)
    want = _current_of_time(tr.time_s[rows] - t0)
    got = table.column("current_a").to_numpy()
    # The receive-time clock is off by the link latency (±20 ms) and the cA rounding.
    np.testing.assert_allclose(got, want, atol=0.05)
    assert md["current_source"].startswith("BATTERY_STATUS.current_battery")


def test_stored_current_reaches_the_numerics(store, tmp_path):
    """Ingest → Parquet → load_trial → TrialData.currents: the current column is kept in the
    stored trial (a column beyond the contract) and reaches the numerics."""
    cols = _columns()
    cols["current_a"] = np.linspace(0.0, 12.0, 300)
    rec = store.trials.ingest_file(write_csv(tmp_path / "t.csv", cols), vehicle_id="AUV-01", kind="calibration")
    import pyarrow.parquet as pq
    assert "current_a" in pq.read_schema(store.trials.path(rec.trial_id)).names
    trial = store.trials.load(rec.trial_id)
    np.testing.assert_allclose(trial.currents["current_a"], cols["current_a"])


def test_current_arrays_of_a_table_turn_nulls_into_nan():
    import pyarrow as pa
    from storage.currents import current_arrays
    table = pa.table({"time": [1.0, 2.0], "current_a": pa.array([3, None], type=pa.int64()),
                      "current_port_a": [1.5, 2.5], "mag_x": [0.0, 0.0]})
    out = current_arrays(table)
    assert set(out) == {"current_a", "current_port_a"}
    assert out["current_a"][0] == 3.0 and np.isnan(out["current_a"][1])
