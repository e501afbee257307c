"""A vehicle has a GPS fix only at the surface (an ArduPilot log has no position under water):
an out-and-back run with dives calibrates as well as one with a position at every sample. The
reference field's positions are filled between the fixes either side
(calibration.reference.filled_positions_deg; docs/method.md, the reference field)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calibration.method import calibrate_both
from calibration.reference import filled_positions_deg
from calibration.simulate import simulate_fleet_vehicle


def _without_fix_under_water(trial):
    """The trial as a DataFlash log gives it: no latitude or longitude where there is no fix."""
    lost = ~trial.gps_valid
    lat, lon = trial.lat_deg.copy(), trial.lon_deg.copy()
    lat[lost], lon[lost] = np.nan, np.nan
    return dataclasses.replace(trial, lat_deg=lat, lon_deg=lon)


@pytest.fixture(scope="module")
def both_ways():
    sim = simulate_fleet_vehicle("AUV-01")
    spin, run, survey = sim.calibration.trial, sim.out_and_back.trial, sim.validation.trial
    dived = _without_fix_under_water(run)
    assert np.isnan(dived.lat_deg).mean() > 0.3  # the run spends a third of its time under water
    return calibrate_both(spin, run, survey), calibrate_both(spin, dived, _without_fix_under_water(survey))


def test_a_run_with_dives_calibrates_like_one_with_positions_throughout(both_ways):
    full_positions, dives = both_ways
    assert dives.passed and dives.chosen == full_positions.chosen
    bias_a = np.asarray(full_positions.coefficients.bias)
    bias_b = np.asarray(dives.coefficients.bias)
    assert np.max(np.abs(bias_a - bias_b)) < 5.0  # nT (0.05 seen), against hard iron of thousands
    rms_a = full_positions.quality()["validation_heading_rms_deg"]
    rms_b = dives.quality()["validation_heading_rms_deg"]
    assert rms_b < 1.0 and abs(rms_a - rms_b) < 0.01  # deg (1e-7 seen)


def test_the_gaps_are_filled_between_the_fixes_either_side():
    t = np.arange(6.0)
    lat = np.array([10.0, np.nan, np.nan, 13.0, np.nan, np.nan])
    lon = np.array([np.nan, 20.0, np.nan, 22.0, np.nan, 24.0])
    filled_lat, filled_lon = filled_positions_deg(t, lat, lon)
    # Only samples with both coordinates are fixes: t=3 alone; held before and after it.
    np.testing.assert_allclose(filled_lat, [13.0] * 6)
    np.testing.assert_allclose(filled_lon, [22.0] * 6)
    lat2 = np.array([10.0, np.nan, np.nan, 13.0, np.nan, 15.0])
    lon2 = np.array([20.0, np.nan, np.nan, 23.0, np.nan, 25.0])
    np.testing.assert_allclose(filled_positions_deg(t, lat2, lon2)[0], [10.0, 11.0, 12.0, 13.0, 14.0, 15.0])
