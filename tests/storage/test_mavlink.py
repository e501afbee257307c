"""ArduPilot DataFlash (.BIN) and MAVLink telemetry (.tlog) import (issue 9).

The fixtures are written by the tests themselves from the simulator, so the truth is known:
a DataFlash file from FMT messages (the format of docs/ardupilot-logs.md) and packed records,
a telemetry log from pymavlink's MAVLink 2 encoders with 8-byte big-endian µs timestamps. The
logged compass is what ArduPilot would log: ``M · (raw + ofs) + mot`` (AP_Compass correct_field).
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from storage_helpers import assert_nothing_stored, trial_columns, write_csv
from calibration.errors import InsufficientExcitationError
from calibration.reference import reference_for_trial
from calibration.simulate import TrialSettings, VehicleTruth, simulate_spin_test
from calibration.sphere import sphere_fit
from storage import IngestError
from storage.formats import ingest_path, read_log_table
from storage.schema import TRIAL_SCHEMA

GPS_EPOCH_S = 315_964_800
LEAP_S = 18
BOOT_S = 30.0  # the vehicle had been up 30 s when the trial started

#: Sensor truth in mG: raw = K·H + b with K ≈ 0.01 mG/nT (1 mG = 100 nT).
TRUTH = VehicleTruth(bias=(120.0, -80.0, 40.0), scale=(0.0101, 0.0099, 0.0100), noise_sensor_units=0.0, units="mG")
OFS = {0: np.array([-115.0, 78.0, -42.0]), 1: np.array([-60.0, 30.0, 25.0])}
MATRIX = {0: np.eye(3), 1: np.array([[1.02, 0.01, -0.02], [0.01, 0.98, 0.005], [-0.02, 0.005, 1.01]])}
RAW_SHIFT = {0: np.zeros(3), 1: np.array([5.0, -5.0, 10.0])}  # compass 1 reads a little differently
MOT = {0: np.zeros(3), 1: np.array([3.0, -2.0, 1.0])}

# ---- DataFlash writer -----------------------------------------------------------------------

_DF_STRUCT = {"b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d", "n": "4s",
              "N": "16s", "Z": "64s", "c": "h", "C": "H", "e": "i", "E": "I", "L": "i", "M": "b", "q": "q", "Q": "Q"}
_DF_SCALE = {"c": 100, "C": 100, "e": 100, "E": 100, "L": 1e7}


class DataFlashWriter:
    """Minimal DataFlash writer: [A3 95 type][fields, little-endian] with FMT self-description."""

    FMT_TYPE = 0x80

    def __init__(self):
        self.out = bytearray()
        self.formats = {}
        self.define(self.FMT_TYPE, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns")

    def define(self, mtype, name, fmt, columns):
        st = struct.Struct("<" + "".join(_DF_STRUCT[c] for c in fmt))
        self.formats[name] = (mtype, fmt, st)
        body = struct.pack("<BB4s16s64s", mtype, st.size + 3, name.encode(), fmt.encode(), columns.encode())
        self.out += bytes([0xA3, 0x95, self.FMT_TYPE]) + body

    def record(self, name, *values) -> bytes:
        mtype, fmt, st = self.formats[name]
        packed = []
        for c, v in zip(fmt, values):
            if c in _DF_SCALE:
                v = int(round(v * _DF_SCALE[c]))
            elif c in "bBhHiIqQM":
                v = int(round(v))
            elif c in "nNZ":
                v = v.encode() if isinstance(v, str) else v
            packed.append(v)
        return bytes([0xA3, 0x95, mtype]) + st.pack(*packed)


def onboard_logged(raw, instance):
    """What ArduPilot logs for a raw body-frame reading (int16 mG)."""
    return np.round((raw + OFS[instance]) @ MATRIX[instance].T + MOT[instance])


def simulate(*, duration_s=300.0, yaw_only=False, yaw_revolutions=2.0, seed=0):
    """A spin test at 20 Hz: even rows feed MAG, odd rows ATT, every 4th GPS (as logged at 10/10/5 Hz)."""
    return simulate_spin_test(TRUTH, TrialSettings(rate_hz=20.0, seed=seed), duration_s=duration_s,
                              yaw_only=yaw_only, yaw_revolutions=yaw_revolutions)


def mag_rows(sim):
    n = sim.trial.n_samples
    return np.arange(2, n - 3, 2)  # inside the ATT and GPS spans: nothing to extrapolate


def write_bin(path, sim, *, gps=True, params=True, two_compasses=True, depth=True, duplicate_mag=False):
    tr = sim.trial
    w = DataFlashWriter()
    w.define(64, "PARM", "QNff", "TimeUS,Name,Value,Default")
    w.define(65, "MAG", "QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S")
    w.define(66, "ATT", "QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF")
    w.define(67, "GPS", "QBBIHBcLLeffffB", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U")
    w.define(68, "CTUN", "Qffffffeccf", "TimeUS,ThI,ABst,ThO,ThH,DAlt,Alt,BAlt,DSAlt,SAlt,TAlt")
    w.define(69, "MSG", "QZ", "TimeUS,Message")
    t0 = tr.time_s[0]

    def us(i):
        return (tr.time_s[i] - t0 + BOOT_S) * 1e6

    events = [(0.0, w.record("MSG", 0, "ArduSub V4.1.2 (synthetic)"))]
    if params:
        for inst in (0, 1):
            sfx = "" if inst == 0 else "2"
            for k, a in enumerate("XYZ"):
                events.append((0.0, w.record("PARM", 0, f"COMPASS_OFS{sfx}_{a}", OFS[inst][k], 0.0)))
                events.append((0.0, w.record("PARM", 0, f"COMPASS_DIA{sfx}_{a}", MATRIX[inst][k, k], 1.0)))
            odi = (MATRIX[inst][0, 1], MATRIX[inst][0, 2], MATRIX[inst][1, 2])
            for k, a in enumerate("XYZ"):
                events.append((0.0, w.record("PARM", 0, f"COMPASS_ODI{sfx}_{a}", odi[k], 0.0)))
    rows = mag_rows(sim)
    for inst in ((0, 1) if two_compasses else (0,)):
        logged = onboard_logged(tr.mag[rows] + RAW_SHIFT[inst], inst)
        for i, m in zip(rows, logged):
            rec = w.record("MAG", us(i), inst, *m, *OFS[inst], *MOT[inst], 1, 0)
            events.append((us(i), rec))
            if duplicate_mag and inst == 0 and i == rows[10]:
                events.append((us(i), rec))
    for i in range(1, tr.n_samples, 2):
        events.append((us(i), w.record("ATT", us(i), 0, tr.roll_deg[i], 0, tr.pitch_deg[i], 0,
                                       tr.yaw_deg[i] % 360.0, 0, 0, 0)))
    if gps:
        for i in range(1, tr.n_samples, 4):
            gps_s = tr.time_s[i] + LEAP_S - GPS_EPOCH_S
            week, ms = divmod(gps_s, 604_800.0)
            events.append((us(i), w.record("GPS", us(i), 0, 3, round(ms * 1000), week, 12, 0.8, tr.lat_deg[i],
                                           tr.lon_deg[i], 0.0, 0.0, 0.0, 0.0, 0.0, 0)))
    if depth:
        for i in range(1, tr.n_samples, 4):
            events.append((us(i), w.record("CTUN", us(i), 0, 0, 0, 0, 0, -tr.depth_m[i], 0, 0, 0, 0)))
    events.sort(key=lambda e: e[0])
    path.write_bytes(bytes(w.out) + b"".join(e[1] for e in events))
    return path


# ---- telemetry writer -----------------------------------------------------------------------

def write_tlog(path, sim, *, with_offsets=True, seed=1):
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    tr = sim.trial
    rng = np.random.default_rng(seed)
    t0 = tr.time_s[0]
    events = []

    class Sink:
        def write(self, b):
            pass

    mav = mavlink2.MAVLink(Sink(), srcSystem=1, srcComponent=1)

    def add(utc_s, msg):
        latency = rng.uniform(0.01, 0.05)  # radio and ground-station delay
        events.append((utc_s + latency, msg.pack(mav)))

    def boot(i):
        return tr.time_s[i] - t0 + BOOT_S

    add(t0, mav.heartbeat_encode(12, 3, 0, 0, 4))
    if with_offsets:
        add(t0, mav.sensor_offsets_encode(*[int(v) for v in OFS[0]], 0.0, 0, 0, 0, 0, 0, 0, 0, 0))
        for k, a in enumerate("XYZ"):
            add(t0, mav.param_value_encode(f"COMPASS_OFS2_{a}".encode(), OFS[1][k], 9, 100, k))
            add(t0, mav.param_value_encode(f"COMPASS_DIA2_{a}".encode(), MATRIX[1][k, k], 9, 100, 3 + k))
        odi = (MATRIX[1][0, 1], MATRIX[1][0, 2], MATRIX[1][1, 2])
        for k, a in enumerate("XYZ"):
            add(t0, mav.param_value_encode(f"COMPASS_ODI2_{a}".encode(), odi[k], 9, 100, 6 + k))
    rows = mag_rows(sim)
    raw0 = tr.mag[rows] + RAW_SHIFT[0]
    log0 = np.round(raw0 + OFS[0])
    log1 = np.round((tr.mag[rows] + RAW_SHIFT[1] + OFS[1]) @ MATRIX[1].T)  # no motor compensation in telemetry
    for j, i in enumerate(rows):
        add(tr.time_s[i], mav.raw_imu_encode(int(round(boot(i) * 1e6)), 0, 0, 1000, 0, 0, 0, *map(int, log0[j])))
        add(tr.time_s[i], mav.scaled_imu2_encode(int(round(boot(i) * 1e3)), 0, 0, 1000, 0, 0, 0, *map(int, log1[j])))
    for i in range(1, tr.n_samples, 2):
        add(tr.time_s[i], mav.attitude_encode(int(round(boot(i) * 1e3)), np.radians(tr.roll_deg[i]),
                                              np.radians(tr.pitch_deg[i]), np.radians(_wrap(tr.yaw_deg[i])), 0, 0, 0))
    for i in range(1, tr.n_samples, 4):
        add(tr.time_s[i], mav.gps_raw_int_encode(int(tr.time_s[i] * 1e6), 3, int(round(tr.lat_deg[i] * 1e7)),
                                                 int(round(tr.lon_deg[i] * 1e7)), 0, 80, 120, 0, 65535, 12))
        add(tr.time_s[i], mav.global_position_int_encode(int(round(boot(i) * 1e3)), int(round(tr.lat_deg[i] * 1e7)),
                                                         int(round(tr.lon_deg[i] * 1e7)), 0,
                                                         int(round(-tr.depth_m[i] * 1000)), 0, 0, 0, 0))
        add(tr.time_s[i], mav.system_time_encode(int(round(tr.time_s[i] * 1e6)), int(round(boot(i) * 1e3))))
    events.sort(key=lambda e: e[0])
    with open(path, "wb") as f:
        for t, packet in events:
            f.write(struct.pack(">Q", int(round(t * 1e6))) + packet)
    return path


def _wrap(a):
    return (a + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module")
def spin():
    return simulate()


# ---- DataFlash ------------------------------------------------------------------------------

def test_bin_ingests_to_the_contract_columns_units_and_rows(store, tmp_path, spin):
    path = write_bin(tmp_path / "00000042.BIN", spin)
    rec = ingest_path(store, path, vehicle_id="ROV-01", kind="calibration")
    rows = mag_rows(spin)
    assert rec.created and rec.units == "mG" and rec.n_rows == rows.size
    table = store.trials.table(rec.trial_id)
    assert table.schema.equals(TRIAL_SCHEMA)
    trial = store.trials.load(rec.trial_id)
    # Sensor output recovered: logged - offsets, within the int16 rounding of the log (stored in
    # mG, handed to the numerics in nT: 1 mG = 100 nT).
    assert trial.units == "nT"
    np.testing.assert_allclose(trial.mag / 100, spin.trial.mag[rows], atol=0.51)
    # Time from GPS week/ms, to the µs the writer rounded to.
    np.testing.assert_allclose(trial.time_s, spin.trial.time_s[rows], atol=1e-5)
    # Attitude interpolated from ATT half a sample away: within the motion over 50 ms.
    assert np.nanmax(np.abs(trial.roll_deg - spin.trial.roll_deg[rows])) < 0.5
    assert np.nanmax(np.abs(trial.pitch_deg - spin.trial.pitch_deg[rows])) < 0.5
    assert trial.gps_valid.all()
    np.testing.assert_allclose(trial.lat_deg, spin.trial.lat_deg[rows], atol=1e-7)
    np.testing.assert_allclose(trial.depth_m, spin.trial.depth_m[rows], atol=0.01)
    md = rec.metadata
    assert md["source_format"] == "ardupilot-dataflash" and md["compass_instance"] == 0
    assert md["available_instances"] == [0, 1]
    assert md["onboard_offsets_mG"] == pytest.approx(list(OFS[0]))
    assert md["onboard_bias_equivalent_mG"] == pytest.approx(list(-OFS[0]))
    assert "before ArduPilot's onboard offsets" in md["mag_meaning"]
    assert md["time_source"] == "gps_week_ms" and md["field_check"]["status"] == "plausible"
    assert md["depth_source"].startswith("CTUN.Alt") and md["firmware"].startswith("ArduSub")
    assert md["missing"] == [] and md["warnings"] == []
    assert rec.content_sha256 == md["source_file_sha256"]


def test_bin_fitted_bias_matches_the_truth_and_the_onboard_offsets(store, tmp_path, spin):
    rec = ingest_path(store, write_bin(tmp_path / "spin.bin", spin), vehicle_id="ROV-01", kind="calibration")
    trial = store.trials.load(rec.trial_id)
    fit = sphere_fit(trial.mag, reference_for_trial(trial).total_nT)  # in nT: 100 per mG
    np.testing.assert_allclose(np.asarray(fit.bias) / 100, TRUTH.bias, atol=2.0)
    np.testing.assert_allclose(np.asarray(fit.bias) / 100, rec.metadata["onboard_bias_equivalent_mG"], atol=10.0)


def test_compass_option_picks_the_instance_and_undoes_matrix_and_motor(tmp_path, spin):
    path = write_bin(tmp_path / "two.BIN", spin)
    table, md = read_log_table(path, compass=1)
    rows = mag_rows(spin)
    mag = np.column_stack([table.column(c).to_numpy() for c in ("mag_x", "mag_y", "mag_z")])
    np.testing.assert_allclose(mag, spin.trial.mag[rows] + RAW_SHIFT[1], atol=0.6)
    assert md["compass_instance"] == 1 and md["onboard_offsets_mG"] == pytest.approx(list(OFS[1]))
    assert len(md["mag_reconstruction"]["steps"]) == 3


def test_absent_compass_instance_lists_the_available_ones(store, tmp_path, spin):
    path = write_bin(tmp_path / "two.BIN", spin)
    with pytest.raises(IngestError, match=r"no compass instance 2; the log has instance\(s\) 0, 1"):
        ingest_path(store, path, vehicle_id="ROV-01", kind="calibration", compass=2)
    assert_nothing_stored(store)


def test_same_log_twice_is_one_trial(store, tmp_path, spin):
    path = write_bin(tmp_path / "a.BIN", spin, two_compasses=False)
    first = ingest_path(store, path, vehicle_id="ROV-01", kind="calibration")
    again = ingest_path(store, path, vehicle_id="ROV-01", kind="calibration", source_name="copy.BIN")
    assert first.created and not again.created and again.trial_id == first.trial_id


def test_upload_with_a_temporary_name_is_recognised_by_content(store, tmp_path, spin):
    path = write_bin(tmp_path / "upload-3f2a", spin, two_compasses=False)
    rec = ingest_path(store, path, vehicle_id="ROV-01", kind="calibration", source_name="dive 7.BIN")
    assert rec.metadata["source_format"] == "ardupilot-dataflash" and rec.source_name


def test_no_gps_is_reported_not_guessed(store, tmp_path, spin):
    path = write_bin(tmp_path / "nogps.BIN", spin, gps=False, two_compasses=False)
    start = spin.trial.time_s[mag_rows(spin)[0]]
    rec = ingest_path(store, path, vehicle_id="ROV-01", kind="out_and_back", start_time=start)
    trial = store.trials.load(rec.trial_id)
    assert not trial.gps_valid.any() and np.isnan(trial.lat_deg).all()
    assert "gps" in rec.metadata["missing"] and rec.metadata["time_source"] == "caller_start_time"
    assert {w["code"] for w in rec.metadata["warnings"]} >= {"no_gps"}
    assert rec.metadata["field_check"]["status"].startswith("not checked")
    np.testing.assert_allclose(trial.time_s[0], start, atol=1e-5)


def test_no_gps_time_falls_back_to_the_file_time_with_a_warning(tmp_path, spin):
    path = write_bin(tmp_path / "nogps.BIN", spin, gps=False, two_compasses=False, depth=False)
    table, md = read_log_table(path)
    end = table.column("time").cast("int64").to_numpy()[-1] / 1e6
    assert md["time_source"] == "file_mtime_as_log_end" and abs(end - path.stat().st_mtime) < 1e-3
    assert {"absolute_time", "depth", "gps"} <= set(md["missing"])


def test_duplicate_mag_timestamps_are_dropped_and_counted(tmp_path, spin):
    table, md = read_log_table(write_bin(tmp_path / "dup.BIN", spin, duplicate_mag=True))
    assert table.num_rows == mag_rows(spin).size and md["dropped_mag_samples"] == 1
    assert "mag_time_not_increasing" in {w["code"] for w in md["warnings"]}


def test_without_offsets_the_stored_field_is_the_logged_one(tmp_path, spin):
    _, md = read_log_table(write_bin(tmp_path / "old.BIN", spin, params=False, two_compasses=False))
    assert md["onboard_offsets_mG"] == pytest.approx(list(OFS[0]))  # MAG.OfsX/Y/Z is always there
    assert "onboard_params_missing" not in md


def test_narrow_yaw_log_is_refused_by_the_sphere_fit(store, tmp_path):
    narrow = simulate(duration_s=200.0, yaw_only=True, yaw_revolutions=0.15, seed=3)
    rec = ingest_path(store, write_bin(tmp_path / "narrow.BIN", narrow, two_compasses=False),
                      vehicle_id="ROV-01", kind="calibration")
    assert "yaw_range_narrow" in {w["code"] for w in rec.metadata["warnings"]}
    assert rec.metadata["yaw_span_deg"] < 90
    trial = store.trials.load(rec.trial_id)
    with pytest.raises(InsufficientExcitationError):
        sphere_fit(trial.mag, reference_for_trial(trial).total_nT)


def test_implausible_field_is_refused(store, tmp_path, spin):
    weak = simulate_spin_test(VehicleTruth(scale=(0.001, 0.001, 0.001), units="mG"),
                              TrialSettings(rate_hz=20.0, seed=0), duration_s=60.0)
    path = write_bin(tmp_path / "weak.BIN", weak, two_compasses=False)
    e = refuse(store, path, r"\|H\| 4\d mG where IGRF gives 4\d,\d{3} nT here: are these uT\?")
    assert e.code == "field_units_implausible"


# ---- refusals: nothing stored ---------------------------------------------------------------

def refuse(store, path, match, **kw):
    with pytest.raises(IngestError, match=match) as info:
        ingest_path(store, path, vehicle_id="ROV-01", kind="calibration", **kw)
    assert path.name in str(info.value)
    assert_nothing_stored(store)
    return info.value


def test_bin_cut_inside_its_header_is_refused(store, tmp_path, spin):
    path = write_bin(tmp_path / "cut.BIN", spin, two_compasses=False)
    path.write_bytes(path.read_bytes()[:150])  # inside the second FMT message
    assert refuse(store, path, r"is truncated inside its header").code == "log_truncated"


def test_corrupt_bin_is_refused(store, tmp_path, spin):
    path = write_bin(tmp_path / "bad.BIN", spin, two_compasses=False)
    data = bytearray(path.read_bytes())
    start = data.find(b"\xa3\x95", len(data) // 2)
    data[start:start + 40] = np.random.default_rng(0).integers(0, 256, 40, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))
    refuse(store, path, r"is corrupt")


def test_random_bytes_and_empty_files_are_refused(store, tmp_path):
    junk = tmp_path / "junk.BIN"
    junk.write_bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    refuse(store, junk, r"is not an ArduPilot DataFlash log")
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    refuse(store, empty, r"is empty")


def test_log_without_mag_or_att_is_refused(store, tmp_path):
    w = DataFlashWriter()
    w.define(66, "ATT", "QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF")
    path = tmp_path / "nomag.BIN"
    path.write_bytes(bytes(w.out) + w.record("ATT", 1e6, 0, 1, 0, 2, 0, 3, 0, 0, 0))
    refuse(store, path, r"has no magnetometer messages")
    w = DataFlashWriter()
    w.define(65, "MAG", "QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S")
    path = tmp_path / "noatt.BIN"
    path.write_bytes(bytes(w.out) + w.record("MAG", 1e6, 0, 100, 0, 400, 0, 0, 0, 0, 0, 0, 1, 0))
    refuse(store, path, r"has no attitude messages \(ATT\)")


def test_compass_option_with_a_csv_is_refused_and_csv_still_ingests(store, tmp_path):
    path = write_csv(tmp_path / "spin.csv", trial_columns())
    with pytest.raises(IngestError, match="--compass applies only"):
        ingest_path(store, path, vehicle_id="AUV-01", kind="calibration", compass=1)
    rec = ingest_path(store, path, vehicle_id="AUV-01", kind="calibration", units="mG")
    assert rec.created and rec.n_rows == 200


# ---- telemetry ------------------------------------------------------------------------------

def test_tlog_ingests_to_the_contract_columns_units_and_rows(store, tmp_path, spin):
    path = write_tlog(tmp_path / "dive.tlog", spin)
    rec = ingest_path(store, path, vehicle_id="ROV-01", kind="calibration")
    rows = mag_rows(spin)
    assert rec.created and rec.units == "mG" and rec.n_rows == rows.size
    trial = store.trials.load(rec.trial_id)
    np.testing.assert_allclose(trial.mag / 100, spin.trial.mag[rows], atol=0.51)  # mG stored, nT loaded
    np.testing.assert_allclose(trial.time_s, spin.trial.time_s[rows], atol=2e-3)  # SYSTEM_TIME is in ms
    assert np.nanmax(np.abs(trial.roll_deg - spin.trial.roll_deg[rows])) < 0.5
    assert trial.gps_valid.mean() > 0.95 and np.isnan(trial.gps_course_deg).all()  # cog 65535 = unknown
    np.testing.assert_allclose(trial.depth_m, spin.trial.depth_m[rows], atol=0.01)
    md = rec.metadata
    assert md["source_format"] == "mavlink-tlog" and md["mag_message"] == "RAW_IMU"
    assert md["offsets_source"].startswith("SENSOR_OFFSETS") and md["time_source"] == "SYSTEM_TIME"
    assert md["available_instances"] == [0, 1] and md["mav_type"] == 12


def test_tlog_second_compass_uses_its_parameters(tmp_path, spin):
    table, md = read_log_table(write_tlog(tmp_path / "dive.tlog", spin), compass=1)
    mag = np.column_stack([table.column(c).to_numpy() for c in ("mag_x", "mag_y", "mag_z")])
    np.testing.assert_allclose(mag, spin.trial.mag[mag_rows(spin)] + RAW_SHIFT[1], atol=0.6)
    assert md["mag_message"] == "SCALED_IMU2" and md["offsets_source"].startswith("PARAM_VALUE COMPASS_OFS2_X")


def test_tlog_without_offsets_stores_the_logged_field_and_says_so(tmp_path, spin):
    table, md = read_log_table(write_tlog(tmp_path / "nooffs.tlog", spin, with_offsets=False))
    assert md["onboard_offsets_mG"] is None and "AFTER its onboard corrections" in md["mag_meaning"]
    assert "onboard_offsets_unknown" in {w["code"] for w in md["warnings"]}


def test_truncated_and_corrupt_tlogs_are_refused(store, tmp_path, spin):
    path = write_tlog(tmp_path / "cut.tlog", spin)
    data = path.read_bytes()
    path.write_bytes(data[:20])  # inside its first packet (a cut last packet is dropped: test_log_endings.py)
    refuse(store, path, r"is truncated")
    bad = tmp_path / "bad.tlog"
    flipped = bytearray(data)
    flipped[data.find(b"\xfd", len(data) // 2) + 12] ^= 0xFF  # inside a packet: its CRC fails
    bad.write_bytes(bytes(flipped))
    refuse(store, bad, r"is corrupt")


# ---- size -----------------------------------------------------------------------------------

def test_an_hour_long_log_imports_completely(tmp_path):
    # Speed is a benchmark's business, not a test's: this checks an hour at 10 Hz imports whole.
    long = simulate(duration_s=3600.0, seed=5)
    path = write_bin(tmp_path / "hour.BIN", long)
    table, _ = read_log_table(path)
    assert table.num_rows == mag_rows(long).size
