"""Out-and-back legs found from the data alone (no hand-picked windows)."""

import numpy as np
import pytest

from calibration.errors import LegDetectionError
from calibration.legs import contiguous_runs, find_legs
from calibration.simulate import TrialSettings, axis_aligned_truth, simulate_out_and_back, simulate_spin_test


@pytest.fixture(scope="module")
def run():
    return simulate_out_and_back(axis_aligned_truth(), TrialSettings(seed=7), leg_length_m=3000, dive_s=400,
                                 surface_s=40, heading_deg=62.0)


def test_finds_reciprocal_legs_in_order(run):
    heading = np.radians(run.true_heading_deg)
    legs = find_legs(run.trial, heading)
    assert legs.outbound_heading_deg == pytest.approx(62.0, abs=2.0)
    assert legs.return_heading_deg == pytest.approx(242.0, abs=2.0)
    assert np.median(run.trial.time_s[legs.outbound]) < np.median(run.trial.time_s[legs.return_])
    # Steady parts are submerged, not turning, and away from the swing.
    for mask in (legs.outbound, legs.return_):
        assert np.all(run.trial.depth_m[mask] > 1.0)
        assert np.all(np.abs(np.angle(np.exp(1j * (heading[mask] - np.median(heading[mask]))))) < np.radians(15))
    assert not (legs.outbound & legs.return_).any()


def test_transients_are_trimmed(run):
    legs = find_legs(run.trial, np.radians(run.true_heading_deg), trim_s=20.0)
    t = run.trial.time_s
    submerged = run.trial.depth_m > 1.0
    for start, stop in contiguous_runs(legs.outbound):
        # 20 s before each steady part the vehicle was still submerged and on the leg, or diving.
        assert t[start] - t[0] >= 20.0
    assert all(seg[2] - seg[1] >= 30.0 for seg in legs.segments)
    assert submerged[legs.outbound].all()


def test_a_spin_test_has_no_legs():
    spin = simulate_spin_test(axis_aligned_truth(), TrialSettings(seed=8))
    with pytest.raises(LegDetectionError):
        find_legs(spin.trial, np.radians(spin.true_heading_deg))


def test_contiguous_runs():
    assert contiguous_runs(np.array([0, 1, 1, 0, 1], dtype=bool)) == [(1, 3), (4, 5)]
    assert contiguous_runs(np.zeros(3, dtype=bool)) == []
