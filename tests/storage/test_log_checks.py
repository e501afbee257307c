"""Issue 24 items 2-3: a log's units checked against the earth's field, and the sensor's health,
at ingest (storage.log_checks), on logs of every format.

The logs are the simulator's spin tests (a sensor in mG with a known truth), written as CSV and
as DataFlash, then broken the ways real compasses break: declared in the wrong units, dead, an
axis stuck or disconnected, clipped at a full scale.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from storage_helpers import assert_nothing_stored, trial_columns, write_csv
from calibration.simulate import TrialSettings, VehicleTruth, simulate_spin_test
from calibration.reference import reference_field
from storage import IngestError
from storage.dataflash_writer import write_dataflash
from storage.formats import ingest_path
from storage.log_checks import Site, check_counts_scale, field_units_check, likely_units, sensor_health
from storage.units import parse_units

#: raw = K·H + b in mG, K ≈ 0.01 mG/nT (1 mG = 100 nT), as `magcal simulate` writes.
TRUTH = VehicleTruth(bias=(60.0, -40.0, 20.0), scale=(0.0101, 0.0099, 0.0100), noise_sensor_units=0.3, units="mG")


@pytest.fixture(scope="module")
def spin():
    return simulate_spin_test(TRUTH, TrialSettings(rate_hz=10.0, seed=2), duration_s=120.0).trial


def csv_of(tmp_path, trial, mag=None, name="spin.csv"):
    mag = trial.mag if mag is None else mag
    cols = {"time": trial.time_s, "mag_x": mag[:, 0], "mag_y": mag[:, 1], "mag_z": mag[:, 2],
            "roll_deg": trial.roll_deg, "pitch_deg": trial.pitch_deg, "lat_deg": trial.lat_deg,
            "lon_deg": trial.lon_deg}
    return write_csv(tmp_path / name, cols)


def refuse(store, path, **kw) -> IngestError:
    with pytest.raises(IngestError) as info:
        ingest_path(store, path, vehicle_id="AUV-01", kind="calibration", **kw)
    assert_nothing_stored(store)
    assert "\n" not in str(info.value) and path.name in str(info.value)
    return info.value


# ---- units against the earth's field --------------------------------------------------------

@pytest.mark.parametrize("declared, factor, guess", [("nT", 1.0, "mG"), ("mG", 100.0, "nT"), ("uT", 1.0, "mG"),
                                                     ("G", 1.0, "mG")])
def test_a_log_in_the_wrong_units_is_refused_naming_the_likely_ones(store, tmp_path, spin, declared, factor, guess):
    path = csv_of(tmp_path, spin, spin.mag * factor)
    e = refuse(store, path, units=declared)
    median = float(np.median(np.linalg.norm(spin.mag * factor, axis=1)))
    igrf = reference_field(*spin.mean_position_deg(), float(spin.time_s.mean())).total_nT
    assert e.code == "field_units_implausible"
    assert f"|H| {median:,.0f} {declared} where IGRF gives {igrf:,.0f} nT here: are these {guess}?" in str(e)


@pytest.mark.parametrize("units, factor", [("mG", 1.0), ("nT", 100.0), ("uT", 0.1), ("G", 1e-3)])
def test_the_right_units_are_stored_with_their_ratio_to_the_igrf(store, tmp_path, spin, units, factor):
    record = ingest_path(store, csv_of(tmp_path, spin, spin.mag * factor), vehicle_id="AUV-01", kind="calibration",
                         units=units)
    check = record.metadata["field_check"]
    assert check["status"] == "plausible" and check["site_source"] == "log"
    median_nT = float(np.median(np.linalg.norm(spin.mag, axis=1))) * 100.0
    assert check["ratio"] == pytest.approx(median_nT / check["igrf_total_nT"], rel=1e-9)
    assert 0.9 < check["ratio"] < 1.2


def test_a_dataflash_log_is_checked_as_mG(store, tmp_path, spin):
    weak = TrialSettings(rate_hz=10.0, seed=2)
    trial = simulate_spin_test(VehicleTruth(scale=(0.1, 0.1, 0.1), units="mG"), weak, duration_s=60.0).trial
    path = tmp_path / "nT-logged.BIN"  # a compass driver that logged nT/10 as if mG: ten times too strong
    write_dataflash(path, trial)
    e = refuse(store, path)
    assert e.code == "field_units_implausible" and "mG where IGRF gives" in str(e)


def test_without_a_site_the_check_is_skipped_with_a_warning():
    check, warnings = field_units_check(480.0, parse_units("mG"), None, 1.6e9, label="x.csv")
    assert check["status"].startswith("not checked") and [w["code"] for w in warnings] == ["field_check_skipped"]
    given = Site(36.57, 49.74, "given")
    check, warnings = field_units_check(480.0, parse_units("mG"), given, 1.6e9, label="x.csv")
    assert check["site_source"] == "given" and warnings == ()
    with pytest.raises(IngestError, match="are these mG"):
        field_units_check(480.0, parse_units("nT"), given, 1.6e9, label="x.csv")


def test_likely_units():
    assert likely_units(487.0, 48_700.0) == "mG"
    assert likely_units(48.7, 48_700.0) == "uT"
    assert likely_units(0.487, 48_700.0) == "G"
    assert likely_units(48_700.0, 48_700.0) == "nT"
    assert likely_units(3.0, 48_700.0) is None


def test_counts_are_not_checked_but_a_vehicles_counts_must_share_a_scale(store, tmp_path, spin):
    first = ingest_path(store, csv_of(tmp_path, spin, spin.mag * 7.3, "a.csv"), vehicle_id="AUV-01",
                        kind="calibration")
    assert first.metadata["field_check"]["status"].startswith("not checked: counts")
    ingest_path(store, csv_of(tmp_path, spin, spin.mag * 9.0, "b.csv"), vehicle_id="AUV-01", kind="out_and_back")
    path = csv_of(tmp_path, spin, spin.mag * 7.3 * 3.0, "c.csv")
    with pytest.raises(IngestError) as info:
        ingest_path(store, path, vehicle_id="AUV-01", kind="validation")
    assert info.value.code == "counts_mixed" and f"trial {first.trial_id}" in str(info.value)
    assert store.trials.list(vehicle_id="AUV-01")[1] == 2
    # Another vehicle, or another sensor's counts, has its own scale.
    ingest_path(store, path, vehicle_id="AUV-01", kind="validation", units="counts:hmc-2")
    other = csv_of(tmp_path, spin, spin.mag * 7.3 * 3.01, "d.csv")
    ingest_path(store, other, vehicle_id="AUV-02", kind="validation")


def test_check_counts_scale_limits():
    check_counts_scale(100.0, "counts", [("t_a", 199.0), ("t_b", None)], label="x.csv")
    with pytest.raises(IngestError, match="2.01 x that of trial t_a"):
        check_counts_scale(100.0, "counts", [("t_a", 201.0)], label="x.csv")


# ---- sensor health --------------------------------------------------------------------------

def test_a_dead_compass_is_refused(store, tmp_path, spin):
    e = refuse(store, csv_of(tmp_path, spin, np.zeros_like(spin.mag)), units="mG")
    assert e.code == "sensor_dead" and "reads 0 on every axis" in str(e)
    path = tmp_path / "dead.BIN"
    write_dataflash(path, dataclasses.replace(spin, mag=np.zeros_like(spin.mag)))
    assert refuse(store, path).code == "sensor_dead"


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_constant_or_missing_axis_is_refused_naming_it(store, tmp_path, spin, axis):
    mag = spin.mag.copy()
    mag[:, axis] = 412.0
    e = refuse(store, csv_of(tmp_path, spin, mag), units="mG")
    assert e.code == "sensor_axis_constant" and e.column == ("mag_x", "mag_y", "mag_z")[axis]
    assert "reads 412 on every one of the" in str(e)
    mag[:, axis] = np.nan
    e = refuse(store, csv_of(tmp_path, spin, mag, "nan.csv"), units="mG")
    assert e.code == "sensor_axis_missing" and e.column == ("mag_x", "mag_y", "mag_z")[axis]


def test_missing_readings_are_counted_per_axis(store, tmp_path, spin):
    mag = spin.mag.copy()
    mag[100:137, 1] = np.nan
    record = ingest_path(store, csv_of(tmp_path, spin, mag), vehicle_id="AUV-01", kind="calibration", units="mG")
    assert record.n_rows == spin.n_samples  # the contract allows missing values; every fit leaves them out
    messages = [w["message"] for w in record.metadata["warnings"] if w["code"] == "mag_missing_samples"]
    assert messages == [f"mag_y is missing on 37 of {spin.n_samples} samples; every fit leaves those samples out"]


def test_a_stuck_axis_loses_its_stuck_samples(store, tmp_path, spin):
    mag = spin.mag.copy()
    mag[300:380, 2] = mag[300, 2]  # frozen for 8 s while the vehicle turns
    record = ingest_path(store, csv_of(tmp_path, spin, mag), vehicle_id="AUV-01", kind="calibration", units="mG")
    assert record.n_rows == spin.n_samples - 80
    warning = next(w for w in record.metadata["warnings"] if w["code"] == "sensor_axis_stuck")
    assert warning["message"] == "mag_z stayed at one value while the other axes turned: 80 sample(s) were dropped"
    stored = store.trials.load(record.trial_id)
    kept = np.concatenate([spin.time_s[:300], spin.time_s[380:]])
    np.testing.assert_allclose(stored.time_s, kept, atol=1e-6)


def test_saturated_readings_are_dropped_naming_the_axis(tmp_path, spin):
    mag = np.round(spin.mag)  # a quantised sensor (1 mG steps): its true peaks must not count
    assert sensor_health(mag, label="q.csv").n_dropped == 0
    clip = np.percentile(mag[:, 0], 95)
    clipped = mag.copy()
    clipped[:, 0] = np.minimum(mag[:, 0], clip)
    health = sensor_health(clipped, label="clipped.csv")
    expected = int((mag[:, 0] >= clip).sum())
    assert health.n_dropped == expected
    assert [w["code"] for w in health.warnings] == ["sensor_saturated"]
    assert f"mag_x is pinned at {clip:g} on {expected} sample(s)" in health.warnings[0]["message"]


def test_a_vehicle_at_rest_is_healthy():
    rest = np.tile([180.0, 85.0, 304.0], (500, 1))
    rest[::7] += 1.0  # a quantised sensor's last bit
    assert sensor_health(rest, label="rest.csv").n_dropped == 0


def test_tiny_logs_are_too_short_to_judge():
    assert sensor_health(np.array([[1.0, 2.0, 3.0]]), label="one.csv").n_dropped == 0
    cols = trial_columns(5)
    mag = np.column_stack([cols[c] for c in ("mag_x", "mag_y", "mag_z")])
    assert sensor_health(mag, label="five.csv").n_dropped == 0
