"""Issue 24, items 5 and 6 in the store: logs without position (``--site``) or UTC clock
(``--start``), and windows of one log as trials of their own (``--since``/``--until``).

Real DuckDB (and PostgreSQL) catalogs; the logs are written here: CSVs in the trial-log contract
without lat/lon or with a boot clock, and a DataFlash log by storage/dataflash_writer.py without GPS.
"""

from __future__ import annotations

import numpy as np
import pytest

from calibration.reference import reference_for_trial, reference_field
from storage.errors import IngestError, StoreError
from storage.formats import ingest_path
from storage.log_options import distance_km, log_options, parse_site, Site

from storage_helpers import assert_nothing_stored, trial_columns, write_csv

T0 = 1_622_541_600.0  # 2021-06-01T10:00:00Z
SITE = "36.57,49.74"


def without_positions(n=200, t0=T0):
    cols = trial_columns(n, t0=t0)
    del cols["lat_deg"], cols["lon_deg"]
    return cols


def test_a_log_without_positions_needs_the_site_and_stores_it(store, tmp_path):
    path = write_csv(tmp_path / "rov.csv", without_positions())
    with pytest.raises(IngestError, match=r"column 'lat_deg'.*--site LAT,LON"):
        ingest_path(store, path, vehicle_id="ROV-1", kind="calibration")
    assert_nothing_stored(store)
    record = ingest_path(store, path, vehicle_id="ROV-1", kind="calibration", options=log_options(site="-33.85,151.2"))
    assert (record.site_lat_deg, record.site_lon_deg) == (-33.85, 151.2)
    assert record.metadata["given"]["site"] == {"lat_deg": -33.85, "lon_deg": 151.2}
    trial = store.trials.load(record.trial_id)
    assert np.isnan(trial.lat_deg).all() and trial.site_deg == (-33.85, 151.2)
    # The reference field is the site's: Sydney's, not the default site's.
    assert reference_for_trial(trial).total_nT == pytest.approx(reference_field(-33.85, 151.2, T0).total_nT, abs=0.1)


def test_a_site_far_from_the_logs_own_positions_is_refused_naming_the_distance(store, tmp_path):
    path = write_csv(tmp_path / "gps.csv", trial_columns(200))  # positions around 36.57, 49.74
    far = Site(37.57, 49.74)
    km = distance_km(Site(36.57, 49.74), far)
    assert 110 < km < 112
    with pytest.raises(IngestError, match=r"are 11\d\.\d km from --site 37.57000,49.74000, more than 50 km") as refused:
        ingest_path(store, path, vehicle_id="AUV-1", kind="calibration", options=log_options(site="37.57,49.74"))
    assert "\n" not in str(refused.value)
    assert_nothing_stored(store)
    near = ingest_path(store, path, vehicle_id="AUV-1", kind="calibration", options=log_options(site="36.6,49.7"))
    # The log's own positions stand; the given site was only checked against them.
    assert near.site_lat_deg == pytest.approx(36.57, abs=1e-3)


def test_a_boot_clock_is_refused_without_start_and_moved_onto_utc_with_it(store, tmp_path):
    path = write_csv(tmp_path / "boot.csv", trial_columns(100, t0=42.5))  # seconds since boot
    with pytest.raises(IngestError, match=r"time counts from boot \(first sample at 42.5 s\).*--start"):
        ingest_path(store, path, vehicle_id="ROV-1", kind="calibration")
    assert_nothing_stored(store)
    record = ingest_path(store, path, vehicle_id="ROV-1", kind="calibration",
                         options=log_options(start="2026-03-01T10:00:00Z"))
    assert record.start_time.startswith("2026-03-01T10:00:00.000")
    assert record.end_time.startswith("2026-03-01T10:00:09.900")
    again = ingest_path(store, path, vehicle_id="ROV-1", kind="calibration",
                        options=log_options(start="2026-03-01T10:00:00Z"))
    assert again.trial_id == record.trial_id and not again.created
    utc = write_csv(tmp_path / "utc.csv", trial_columns(10))
    with pytest.raises(IngestError, match="--start is for a log whose clock counts from boot"):
        ingest_path(store, utc, vehicle_id="ROV-1", kind="calibration", options=log_options(start="2026-03-01T10:00:00"))


def test_windows_of_one_log_are_trials_of_their_own_and_idempotent(store, tmp_path):
    path = write_csv(tmp_path / "whole.csv", trial_columns(600))  # 60 s at 10 Hz
    first = ingest_path(store, path, vehicle_id="AUV-1", kind="calibration",
                        options=log_options(since="+0", until="+19.95"))
    assert first.n_rows == 200 and first.metadata["given"] == {"since": "+0", "until": "+19.95"}
    # The same window given as UTC times is the same trial.
    same = ingest_path(store, path, vehicle_id="AUV-1", kind="calibration",
                       options=log_options(since="2021-06-01T10:00:00Z", until="2021-06-01T10:00:19.950Z"))
    assert same.trial_id == first.trial_id and not same.created
    second = ingest_path(store, path, vehicle_id="AUV-1", kind="validation",
                         options=log_options(since="+30", until="2021-06-01T10:00:59Z"))
    assert second.trial_id != first.trial_id and second.n_rows == 291
    assert second.start_time.startswith("2021-06-01T10:00:30.000")
    whole = ingest_path(store, path, vehicle_id="AUV-1", kind="mission")
    assert whole.n_rows == 600 and len({first.trial_id, second.trial_id, whole.trial_id}) == 3
    with pytest.raises(IngestError, match=r"the window \+100 – the end holds no samples: the log runs from "
                                          r"2021-06-01T10:00:00.000000Z"):
        ingest_path(store, path, vehicle_id="AUV-1", kind="mission", options=log_options(since="+100"))
    assert store.trials.list()[1] == 3


@pytest.mark.parametrize("text, message", [("36.5", "LAT,LON"), ("north,east", "LAT,LON"), ("95,10", "±90°")])
def test_a_bad_site_is_refused_naming_the_rule(text, message):
    with pytest.raises(StoreError, match=message):
        parse_site(text)


def test_bad_window_bounds_are_refused():
    with pytest.raises(StoreError, match=r"--since must be an ISO-8601 UTC time or \+SECONDS"):
        log_options(since="+ten")
    with pytest.raises(StoreError, match="--until 2021-06-01T09:00:00.000000Z must be after --since"):
        log_options(since="2021-06-01T10:00:00Z", until="2021-06-01T09:00:00Z")


def test_a_dataflash_log_without_gps_with_boot_time_takes_site_and_start(store, tmp_path):
    from calibration.simulate import simulate_spin_test
    from services.cli.simulate import sample_truth
    from storage.dataflash_writer import write_dataflash
    truth, make_settings = sample_truth("axis-aligned", "ROV-2")
    spin = simulate_spin_test(truth, make_settings(3, 5.0), duration_s=120.0).trial
    path = tmp_path / "rov.BIN"
    write_dataflash(path, spin, gps=False, boot_s=12.0)
    options = log_options(site="-33.85,151.2", start="2026-03-01T10:00:00Z")
    record = ingest_path(store, path, vehicle_id="ROV-2", kind="calibration", options=options)
    assert record.metadata["time_source"] == "caller_start_time" and "gps" in record.metadata["missing"]
    assert record.start_time.startswith("2026-03-01T10:00:00.000") and record.n_rows == spin.n_samples
    assert (record.site_lat_deg, record.site_lon_deg) == (-33.85, 151.2)
    window = ingest_path(store, path, vehicle_id="ROV-2", kind="calibration",
                         options=log_options(site="-33.85,151.2", start="2026-03-01T10:00:00Z", since="+60"))
    assert window.trial_id != record.trial_id and window.n_rows == spin.n_samples - 300
    with_gps = tmp_path / "gps.BIN"
    write_dataflash(with_gps, spin)
    with pytest.raises(IngestError, match="--start 2026-03-01T10:00:00.000000Z is for a log without GPS time"):
        ingest_path(store, with_gps, vehicle_id="ROV-2", kind="calibration", options=options)
