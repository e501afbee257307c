"""Issue 24, item 6: the trial windows of a whole-mission log, found from its yaw rate, attitude
and track (calibration/segments.py), scored against the simulator's true edges
(calibration/mission.py)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.mission import simulate_whole_mission
from calibration.segments import find_segments, yaw_coverage_deg
from calibration.simulate import (TrialSettings, axis_aligned_truth, simulate_spin_test,
                                  simulate_validation_survey)

#: The issue's bar: each window's edges within this of the truth [s].
EDGE_TOLERANCE_S = 30.0


@pytest.fixture(scope="module", params=[0, 5])
def mission(request):
    """The whole mission, two seeds: the swing runs' lengths differ (the first one was missed,
    and the out-and-back's start 85 s late, with seed 0 before MIN_LEG_S allowed for the rate window)."""
    return simulate_whole_mission(axis_aligned_truth(), TrialSettings(seed=request.param))


def test_the_whole_missions_windows_are_found_within_30_s_of_their_true_edges(mission):
    found = find_segments(mission.trial)
    assert [s.kind for s in found.segments] == ["calibration", "out_and_back", "validation"]
    for segment in found.segments:
        truth = mission.window(segment.kind)
        assert abs(segment.start_s - truth.start_s) <= EDGE_TOLERANCE_S, (segment, truth)
        assert abs(segment.end_s - truth.end_s) <= EDGE_TOLERANCE_S, (segment, truth)
    spin, oab, survey = found.segments
    assert spin.yaw_coverage_deg >= 350 and spin.roll_span_deg > 80
    h_out, h_back = oab.headings_deg
    assert h_out == pytest.approx(62.0, abs=2) and h_back == pytest.approx(242.0, abs=2)
    assert len(survey.headings_deg) == 6
    # The transit is a straight leg of its own, proposed as no trial.
    transit = mission.window("transit")
    assert any(abs(leg.start_s - transit.start_s) <= EDGE_TOLERANCE_S for leg in found.legs)
    assert not any(s.start_s <= transit.start_s + 60 <= s.end_s for s in found.segments)


def test_window_edges_are_sample_times_of_the_log(mission):
    times = set(mission.trial.time_s.tolist())
    for segment in find_segments(mission.trial).segments:
        assert segment.start_s in times and segment.end_s in times


def test_a_lone_straight_run_is_no_trial():
    transit = simulate_validation_survey(axis_aligned_truth(), headings_deg=[200.0], leg_s=600.0,
                                         submerged_every=0, pair_leg_s=0.0).trial
    found = find_segments(transit)
    assert found.segments == () and len(found.legs) == 1 and found.legs[0].duration_s > 600


def test_a_level_spin_at_the_pier_is_found_by_staying_put():
    spin = simulate_spin_test(axis_aligned_truth(), duration_s=300.0, yaw_only=True).trial
    [segment] = find_segments(spin).segments
    assert segment.kind == "calibration" and segment.roll_span_deg < 5 and "moved" in segment.why
    # Without a position it cannot tell a level spin from a vehicle circling: nothing is proposed.
    blind = spin.select(np.arange(spin.n_samples))  # a copy
    blind.lat_deg[:] = np.nan
    blind.lon_deg[:] = np.nan
    assert find_segments(blind).segments == ()


def test_a_log_without_heading_is_no_trial(mission):
    blind = mission.trial.select(np.arange(6000))  # a copy: the fixture stays whole
    blind.yaw_deg[:] = np.nan
    blind.gps_course_deg[:] = np.nan
    assert find_segments(blind).heading_source == "none" and find_segments(blind).segments == ()


def test_yaw_coverage_counts_10_degree_sectors():
    assert yaw_coverage_deg(np.arange(0.0, 360.0, 1.0)) == 360.0
    assert yaw_coverage_deg([5.0, 15.0, 725.0, np.nan]) == 20.0
