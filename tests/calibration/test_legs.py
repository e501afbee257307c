"""Out-and-back legs found from the data alone (no hand-picked windows)."""

import numpy as np
import pytest

from calibration.errors import LegDetectionError
from calibration.legs import contiguous_runs, find_legs, turn_rate_deg_s
from calibration.simulate import (TrialSettings, axis_aligned_truth, simulate_out_and_back, simulate_spin_test,
                                  surface_vessel_truth)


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
    assert legs.depth_regime == "submerged"


def _window_all(mask, t, t0, t1) -> tuple[bool, int]:
    """Whether ``mask`` holds on every sample in [t0, t1), and how many there are."""
    inside = (t >= t0) & (t < t1)
    return bool(mask[inside].all()), int(inside.sum())


def test_transients_are_trimmed():
    # A run that starts at the trial's start (no swing first): it dives at once, surfaces every
    # 400 s and turns once. Before and after every steady part kept, trim_s of running that was
    # submerged, steady and on the leg's heading was cut (the dive, surfacing and turn
    # transients lie beyond it); without the trimming a kept part starts where that ends.
    run = simulate_out_and_back(axis_aligned_truth(), TrialSettings(seed=7), leg_length_m=3000, dive_s=400,
                                surface_s=40, heading_deg=62.0, swing=False)
    trim_s, t = 20.0, run.trial.time_s
    heading = np.radians(run.true_heading_deg)
    legs = find_legs(run.trial, heading, trim_s=trim_s)
    submerged_steady = (run.trial.depth_m > 1.0) & (np.abs(turn_rate_deg_s(t, heading)) < 0.5)
    assert t[np.argmax(submerged_steady)] - t[0] < 60.0  # the first dive is in the first minute
    for mask, leg_deg in ((legs.outbound, legs.outbound_heading_deg), (legs.return_, legs.return_heading_deg)):
        on_leg = submerged_steady & (np.abs(((run.true_heading_deg - leg_deg) + 180.0) % 360.0 - 180.0) < 15.0)
        parts = contiguous_runs(mask)
        assert len(parts) >= 3
        for start, stop in parts:
            for t0, t1 in ((t[start] - trim_s, t[start]), (t[stop - 1] + 0.05, t[stop - 1] + trim_s)):
                held, n = _window_all(on_leg, t, t0, t1)
                assert held and n >= 199, (t[start] - t[0], t0 - t[0], n)
    assert all(seg[2] - seg[1] >= 30.0 for seg in legs.segments)


def test_surface_legs_are_trimmed_from_the_trial_start():
    # A surface vessel's run steady on its heading from the first sample: the first part kept
    # starts trim_s after it.
    run = simulate_out_and_back(surface_vessel_truth(), TrialSettings(seed=7), leg_length_m=3000, dive_s=0.0,
                                heading_deg=62.0, swing=False)
    t = run.trial.time_s
    legs = find_legs(run.trial, np.radians(run.true_heading_deg), trim_s=20.0)
    assert legs.depth_regime == "surface"
    first = contiguous_runs(legs.outbound)[0][0]
    assert t[first] - t[0] == pytest.approx(20.0, abs=0.2)
    assert legs.outbound.sum() * 0.1 == pytest.approx(1500.0 - 2 * 20.0, abs=5.0)  # the 1500 s leg, trimmed


def test_a_spin_test_has_no_legs():
    spin = simulate_spin_test(axis_aligned_truth(), TrialSettings(seed=8))
    with pytest.raises(LegDetectionError):
        find_legs(spin.trial, np.radians(spin.true_heading_deg))


def test_contiguous_runs():
    assert contiguous_runs(np.array([0, 1, 1, 0, 1], dtype=bool)) == [(1, 3), (4, 5)]
    assert contiguous_runs(np.zeros(3, dtype=bool)) == []
