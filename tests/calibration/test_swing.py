"""Swinging fit (eq. 19-20, 31): fits only what the reference headings determine."""

import numpy as np
import pytest

from calibration.errors import SwingReferenceError
from calibration.simulate import TrialSettings, axis_aligned_truth, simulate_out_and_back
from calibration.swing import (
    corrected_heading_rad, estimate_gps_delay_s, reference_heading_rad, swing_correction_rad, swing_fit)

TERMS = {"A": 0.14199, "B": -0.01101, "C": 0.01071, "D": 0.00610, "E": 0.05528}  # Table 7


def error_at(psi):
    return swing_correction_rad(psi, TERMS)


def test_recovers_table_7_terms_from_many_headings():
    psi = np.radians(np.linspace(0, 360, 720, endpoint=False))
    fit = swing_fit(psi, psi + error_at(psi))
    assert fit.fitted_terms == ("A", "B", "C", "D", "E") and fit.undetermined_terms == ()
    for k, v in TERMS.items():
        assert fit.terms[k] == pytest.approx(v, abs=1e-9)
    assert fit.residual_rms_deg < 1e-6


def test_one_heading_fits_a_only_and_says_so():
    psi = np.full(300, np.radians(62.0)) + np.random.default_rng(0).normal(0, 1e-3, 300)
    fit = swing_fit(psi, psi + error_at(psi))
    assert fit.fitted_terms == ("A",)
    assert fit.undetermined_terms == ("B", "C", "D", "E")
    assert all(fit.terms[k] == 0.0 for k in "BCDE")
    assert fit.terms["A"] == pytest.approx(error_at(np.radians([62.0]))[0], abs=1e-3)


def test_two_reciprocal_headings_cannot_separate_b_and_c():
    psi = np.radians(np.r_[np.full(200, 62.0), np.full(200, 242.0)])
    fit = swing_fit(psi, psi + error_at(psi))
    assert fit.fitted_terms == ("A",)


def test_a_alone_cross_check_is_circular_mean():
    psi = np.radians(np.linspace(0, 360, 360, endpoint=False))
    fit = swing_fit(psi, psi + error_at(psi))
    # Over a uniform spread of headings the harmonics average out and A alone equals A.
    assert fit.a_alone_rad == pytest.approx(TERMS["A"], abs=1e-6)


def test_outliers_do_not_steer_the_fit():
    rng = np.random.default_rng(1)
    psi = np.radians(rng.uniform(0, 360, 2000))
    ref = psi + error_at(psi) + rng.normal(0, np.radians(0.3), psi.size)
    ref[:40] += np.radians(25.0)  # a turn's worth of bad reference
    fit = swing_fit(psi, ref)
    assert fit.terms["A"] == pytest.approx(TERMS["A"], abs=np.radians(0.1))


def test_corrected_heading_in_range_and_eq_31():
    psi = np.radians(np.arange(0, 360, 10.0))
    out = corrected_heading_rad(psi, TERMS)
    assert np.all((out >= 0) & (out < 2 * np.pi))
    expected = np.mod(psi + error_at(psi), 2 * np.pi)
    assert np.allclose(out, expected)


def test_too_few_reference_samples():
    with pytest.raises(SwingReferenceError, match="straight, steady surface running"):
        swing_fit(np.zeros(5), np.zeros(5))


def test_gps_delay_is_compensated_and_can_be_estimated():
    sim = simulate_out_and_back(axis_aligned_truth(), TrialSettings(seed=2, gps_delay_s=2.0, gps_course_noise_deg=0.2),
                                leg_length_m=1500, dive_s=300, surface_s=40, swing_headings=8)
    trial = sim.trial
    # With the right delay the advanced course matches the true course over ground at turns too.
    ref = reference_heading_rad(trial, 2.0)
    ref0 = reference_heading_rad(trial, 0.0)
    ok = np.isfinite(ref) & np.isfinite(ref0)
    err_2 = np.degrees(np.abs(np.angle(np.exp(1j * (ref[ok] - np.radians(sim.true_heading_deg[ok]))))))
    err_0 = np.degrees(np.abs(np.angle(np.exp(1j * (ref0[ok] - np.radians(sim.true_heading_deg[ok]))))))
    assert np.percentile(err_2, 99) < np.percentile(err_0, 99)
    psi_true_mag = np.radians(sim.true_heading_deg) - np.radians(sim.declination_deg)
    delay = estimate_gps_delay_s(trial, psi_true_mag)
    assert delay == pytest.approx(2.0, abs=0.3)


def test_single_bad_fixes_do_not_erase_straight_running():
    sim = simulate_out_and_back(axis_aligned_truth(), TrialSettings(seed=9), leg_length_m=1500, dive_s=300,
                                surface_s=40, swing_headings=8)
    from calibration.swing import surface_running_mask

    clean = surface_running_mask(sim.trial)
    course = sim.trial.gps_course_deg.copy()
    has = np.flatnonzero(np.isfinite(course))
    bad = has[::50]  # one fix in fifty: 40° off, or missing
    course[bad[::2]] = np.mod(course[bad[::2]] + 40.0, 360.0)
    course[bad[1::2]] = np.nan
    import dataclasses

    dirty = surface_running_mask(dataclasses.replace(sim.trial, gps_course_deg=course))
    assert not dirty[bad].any()  # the bad fixes themselves are out
    assert dirty.sum() > 0.9 * clean.sum()  # but the runs around them stay
