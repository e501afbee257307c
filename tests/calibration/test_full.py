"""The full model H = W (raw − b) (calibration/full.py, issue 8), scored against the simulator's truth.

The trials are the simulator's small fleet set (about 65 k samples at 10 Hz), fitted once per
module. Heading errors are measured against the TRUE heading on every under-way sample of the
separate validation trial, not against GPS course (which the current biases).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calibration import coefficients as coefficients_module
from calibration.coefficients import FULL, CoefficientSet, UnknownModelError
from calibration.errors import ParameterError
from calibration.full import (
    PARAMETERS, FullFitSettings, _Attitude, _Data, _heading_level, _Problem, compare_models, current_corrected_course,
    full_fit, heading_sigma_by_sector,
)
from calibration.method import calibrate
from calibration.simulate import simulate_fleet_vehicle
from calibration.validation import ValidationMetrics


def true_heading_errors_deg(sim, coefficients) -> tuple[np.ndarray, np.ndarray]:
    """Corrected heading minus true heading on the under-way samples [deg], and the true heading."""
    uw = sim.underway
    t = sim.trial
    psi = coefficients.heading_deg(t.mag[uw], t.roll_deg[uw], t.pitch_deg[uw])
    return (psi - sim.true_heading_deg[uw] + 180.0) % 360.0 - 180.0, sim.true_heading_deg[uw]


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.fixture(scope="module")
def steel():
    v = simulate_fleet_vehicle("AUV-02", preset="steel_hull", seed=0)
    paper = calibrate(v.calibration.trial, v.out_and_back.trial, v.validation.trial)
    fit = full_fit(v.calibration.trial, v.out_and_back.trial)
    return v, paper, fit


@pytest.fixture(scope="module")
def aligned():
    v = simulate_fleet_vehicle("AUV-01", preset="axis_aligned", seed=1)
    paper = calibrate(v.calibration.trial, v.out_and_back.trial, v.validation.trial)
    fit = full_fit(v.calibration.trial, v.out_and_back.trial)
    return v, paper, fit


def test_steel_hull_recovers_the_sensor_matrix_biases_delay_and_current(steel):
    v, _, fit = steel
    truth = v.out_and_back.truth
    k = truth.sensor_matrix()
    # W K = I up to the AHRS roll/pitch bias (+0.4°, −0.3° = 0.007, 0.005 rad): levelling with a
    # biased attitude is the same as a rotated sensor, and no magnetometer data can tell them apart.
    assert np.abs(fit.W_matrix @ k - np.eye(3)).max() < 0.012
    assert np.abs(np.diag(fit.W_matrix @ k) - 1.0).max() < 0.002
    np.testing.assert_allclose(fit.bias, truth.bias, atol=5.0)
    underway_bias = np.asarray(truth.bias) + k @ np.asarray(truth.underway_field_nT)
    np.testing.assert_allclose(fit.underway_bias, underway_bias, atol=5.0)
    assert abs(fit.gps_delay_s - v.out_and_back.settings.gps_delay_s) <= 0.3
    st = v.out_and_back.settings
    c = st.current_speed_mps * np.array([np.cos(np.radians(st.current_direction_deg)),
                                         np.sin(np.radians(st.current_direction_deg))])
    assert abs(fit.current_north_mps - c[0]) <= 0.03
    assert abs(fit.current_east_mps - c[1]) <= 0.03
    # The pier anomaly makes the site's field differ from the IGRF; the fit finds the site's own.
    site = v.calibration.true_field_ned_nT[0]
    assert abs(fit.site_total_nT - np.linalg.norm(site)) < 15.0
    assert abs(fit.site_vertical_nT - site[2]) < 30.0
    assert fit.converged


def test_steel_hull_heading_at_least_twice_as_good_as_the_papers(steel):
    v, paper, fit = steel
    e_full, _ = true_heading_errors_deg(v.validation, fit.coefficients())
    e_paper, _ = true_heading_errors_deg(v.validation, paper.coefficients)
    assert rms(e_full) * 2.0 <= rms(e_paper), (rms(e_full), rms(e_paper))
    assert rms(e_full) < 0.3
    # ...and the field vector is nearer the truth as well (the paper's bends sz, bz to kill the step).
    uw = v.validation.underway
    err_full = fit.coefficients().field_nT(v.validation.trial.mag[uw]) - v.validation.true_field_b_nT[uw]
    err_paper = paper.coefficients.field_nT(v.validation.trial.mag[uw]) - v.validation.true_field_b_nT[uw]
    assert rms(np.linalg.norm(err_full, axis=1)) * 2 < rms(np.linalg.norm(err_paper, axis=1))


def test_axis_aligned_case_at_least_as_good_as_the_papers(aligned):
    v, paper, fit = aligned
    e_full, _ = true_heading_errors_deg(v.validation, fit.coefficients())
    e_paper, _ = true_heading_errors_deg(v.validation, paper.coefficients)
    assert rms(e_full) <= rms(e_paper) + 0.01, (rms(e_full), rms(e_paper))
    np.testing.assert_allclose(fit.W_matrix @ v.out_and_back.truth.sensor_matrix(), np.eye(3), atol=2e-3)
    assert abs(fit.current_north_mps) < 0.02 and abs(fit.current_east_mps) < 0.02


def _with_outliers(trial, seed: int = 5):
    """Magnetometer spikes on 2 % of the samples, 30-60° course outliers on 2 % of the fixes, and
    a 20 s magnetic transient (a pump starting) on every surfacing."""
    rng = np.random.default_rng(seed)
    mag = trial.mag.copy()
    n = trial.n_samples
    spikes = rng.random(n) < 0.02
    mag[spikes] += rng.choice([-1.0, 1.0], (spikes.sum(), 3)) * rng.uniform(500, 3000, (spikes.sum(), 3))
    course = trial.gps_course_deg.copy()
    has = np.flatnonzero(np.isfinite(course))
    bad = has[rng.random(has.size) < 0.02]
    course[bad] = np.mod(course[bad] + rng.choice([-1.0, 1.0], bad.size) * rng.uniform(30, 60, bad.size), 360.0)
    surf = np.nan_to_num(trial.depth_m, nan=0.0) < 1.0
    starts = np.flatnonzero(surf[1:] & ~surf[:-1]) + 1
    for s in starts:
        stop = np.searchsorted(trial.time_s, trial.time_s[s] + 20.0)
        mag[s:stop] += np.array([400.0, -300.0, 600.0])
    return dataclasses.replace(trial, mag=mag, gps_course_deg=course)


def test_outliers_and_transients_do_not_move_the_fit(steel):
    v, _, clean = steel
    dirty = full_fit(v.calibration.trial, _with_outliers(v.out_and_back.trial))
    k = v.out_and_back.truth.sensor_matrix()
    assert np.abs(dirty.W_matrix @ k - clean.W_matrix @ k).max() < 2e-3
    np.testing.assert_allclose(dirty.underway_bias, clean.underway_bias, atol=6.0)
    assert abs(dirty.gps_delay_s - v.out_and_back.settings.gps_delay_s) <= 0.3
    e_clean, _ = true_heading_errors_deg(v.validation, clean.coefficients())
    e_dirty, _ = true_heading_errors_deg(v.validation, dirty.coefficients())
    assert rms(e_dirty) < rms(e_clean) + 0.05
    # A plain least-squares fit is steered by them: the robust loss is what protects it.
    plain = full_fit(v.calibration.trial, _with_outliers(v.out_and_back.trial),
                     settings=FullFitSettings(loss="linear", max_nfev=20))
    e_plain, _ = true_heading_errors_deg(v.validation, plain.coefficients())
    assert rms(e_plain) > rms(e_dirty)


def test_document_carries_the_full_model_and_an_axis_aligned_consumer_refuses(steel, monkeypatch):
    _, _, fit = steel
    co = fit.coefficients()
    doc = co.to_document_fields()
    assert doc["model"] == FULL
    np.testing.assert_allclose(doc["scale"], np.diag(np.linalg.inv(fit.W_matrix)), rtol=1e-12)
    np.testing.assert_allclose(doc["soft_iron"], fit.W_matrix, rtol=1e-12)
    np.testing.assert_allclose(doc["bias"], fit.underway_bias)
    assert doc["gps_delay_s"] == pytest.approx(fit.gps_delay_s)
    back = CoefficientSet.from_document(doc)
    raw = np.array([[-1000.0, 2000.0, -3000.0], [-2500.0, 800.0, -6000.0]])
    np.testing.assert_allclose(back.field_nT(raw), co.field_nT(raw))
    # A vehicle whose code knows only the axis-aligned fields refuses the document by its model.
    monkeypatch.setattr(coefficients_module, "MODELS", ("axis-aligned",))
    with pytest.raises(UnknownModelError, match="'full'.*refusing"):
        CoefficientSet.from_document(doc)


#: Monte-Carlo repeats of the steel-hull fit (seeds 0…15) for the predicted sigma. Measured
#: spread: one repeat's actual/predicted total sigma per sector lies in 0.93–1.14 (10 seeds × 8
#: sectors); the repeats' spread of the calibration part over its prediction, 0.95–1.30 per
#: sector and 1.15 pooled over the sectors (16 repeats: a standard deviation from 16 draws is
#: itself uncertain by ~18 %, by ~8 % pooled over 8 sectors). Both checks hold within 1.5×; a
#: doubled sigma is at 0.5–0.6×.
SIGMA_REPEATS = 16
SIGMA_FACTOR = 1.5
#: The site's field, North-East-Down [nT] (the simulator's fleet site, as in the helper test below).
SITE_NED_NT = (27338.0, 2502.0, 40289.0)


@pytest.fixture(scope="module")
def steel_repeats(steel):
    v0, _, fit0 = steel
    repeats = [(v0, fit0)]
    for seed in range(1, SIGMA_REPEATS):
        v = simulate_fleet_vehicle("AUV-02", preset="steel_hull", seed=seed)
        repeats.append((v, full_fit(v.calibration.trial, v.out_and_back.trial)))
    return repeats


def test_covariance_is_psd_and_predicted_heading_sigma_matches_the_errors(steel, steel_repeats):
    v, _, fit = steel
    cov = fit.covariance
    assert cov.shape == (len(PARAMETERS), len(PARAMETERS))
    np.testing.assert_allclose(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() >= -1e-9 * np.abs(cov).max()
    assert all(sd > 0 for sd in fit.parameter_sd.values())
    errors, headings, predicted = [], [], []
    for v_i, fit_i in steel_repeats:
        e, true_psi = true_heading_errors_deg(v_i.validation, fit_i.coefficients())
        errors.append(e)
        headings.append(true_psi)
        calib, noise = dict(fit_i.heading_sigma_by_sector_deg), dict(fit_i.heading_noise_by_sector_deg)
        assert len(calib) == 8
        predicted.append({start: np.hypot(calib[start], noise[start]) for start in calib})
    e, true_psi = np.concatenate(errors), np.concatenate(headings)
    for start in predicted[0]:
        # Sector by the true heading of the under-way validation samples of every repeat.
        pick = (true_psi >= start) & (true_psi < start + 45.0)
        assert pick.sum() > 5000, start
        expected = float(np.mean([p[start] for p in predicted]))
        actual = rms(e[pick])
        assert actual / SIGMA_FACTOR <= expected <= actual * SIGMA_FACTOR, (start, expected, actual)
    d = fit.to_dict()
    assert len(d["heading_total_sigma_by_sector_deg"]) == 8 and d["model"] == FULL


def test_predicted_calibration_sigma_matches_the_spread_of_the_repeated_fits(steel_repeats):
    # The calibration part (gᵀ Σ g, the parameters' uncertainty alone) is tiny beside the noise
    # part, so the total above cannot see it: it is checked against the spread, over the
    # repeats, of the heading each fitted (W, b) gives for one level reading per sector centre
    # — the reading the repeats' mean (W, b) gives for the site's field at that heading.
    fits = [f for _, f in steel_repeats]
    w_mean = np.mean([f.W_matrix for f in fits], axis=0)
    b_mean = np.mean([f.underway_bias for f in fits], axis=0)
    ref = np.asarray(SITE_NED_NT)
    hh = float(np.hypot(ref[0], ref[1]))
    spread, predicted = [], []
    for k, (start, _) in enumerate(fits[0].heading_sigma_by_sector_deg):
        psi_mag = np.radians(start + 22.5) - np.arctan2(ref[1], ref[0])
        h_body = np.array([np.cos(psi_mag) * hh, -np.sin(psi_mag) * hh, ref[2]])  # level (eq. 2-3)
        raw = np.linalg.inv(w_mean) @ h_body + b_mean
        psi = np.degrees([_heading_level(f.W_matrix, np.asarray(f.underway_bias), raw) for f in fits])
        spread.append(np.std(psi, ddof=1))
        predicted.append(np.mean([f.heading_sigma_by_sector_deg[k][1] for f in fits]))
    ratio = rms(spread) / rms(predicted)
    assert 1 / SIGMA_FACTOR <= ratio <= SIGMA_FACTOR, (ratio, spread, predicted)


def test_heading_sigma_by_sector_axis_aligned_helper():
    w = np.diag([5.0, 11.0, 4.0])
    cov = np.diag([1.0, 1.0, 1.0, 1e-8, 1e-8, 1e-8])  # 1 sensor unit of bias uncertainty
    calib, noise = heading_sigma_by_sector(w, [0.0, 0.0, 0.0], cov, [27338.0, 2502.0, 40289.0], axis_aligned=True)
    assert len(calib) == 8 and all(s > 0 for _, s in calib)
    # 1 sensor unit of bias is 5 nT on x and 11 nT on y, of a 27 452 nT horizontal field: 0.01-0.03°.
    assert all(0.01 < s < 0.05 for _, s in calib)
    assert all(s == 0 for _, s in noise)


def test_analytic_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    n = 40
    att = _Attitude.from_deg(rng.uniform(-40, 40, n), rng.uniform(-10, 10, n))
    t = np.arange(n) * 1.0
    gps_t = np.arange(-20.0, n + 20.0, 0.5)
    data = _Data(spin_raw=rng.normal(0, 3000, (n, 3)), spin_att=att, spin_t=t, uw_raw=rng.normal(0, 3000, (n, 3)),
                 uw_att=att, uw_t=t, uw_total=np.full(n, 48000.0), uw_down=np.full(n, 40000.0),
                 hd_raw=rng.normal(0, 3000, (n, 3)), hd_att=att, hd_t=t, hd_decl=np.full(n, 0.09), gps_t=gps_t,
                 gps_vn=2 * np.cos(0.1 * gps_t), gps_ve=2 * np.sin(0.1 * gps_t), gps_valid_t=np.ones(n), run_t=t)
    prob = _Problem(data, np.ones(5), FullFitSettings())
    p = np.concatenate([np.diag([5.0, 11.0, 4.0]).ravel() + rng.normal(0, 0.1, 9), rng.normal(0, 100, 6),
                        [48000.0, 40000.0, 2.3, 0.05, -0.04]])
    _, jac = prob.raw_residuals(p)
    for i in range(len(PARAMETERS)):
        h = 1e-6 * max(abs(p[i]), 1.0)
        dp = np.zeros_like(p)
        dp[i] = h
        num = (prob.raw_residuals(p + dp)[0] - prob.raw_residuals(p - dp)[0]) / (2 * h)
        np.testing.assert_allclose(jac[:, i], num, rtol=1e-4, atol=1e-6 * np.abs(num).max() + 1e-12,
                                   err_msg=PARAMETERS[i])


def test_current_corrected_course_removes_the_current(steel):
    v, _, _ = steel
    sim = v.out_and_back
    st = sim.settings
    cn = st.current_speed_mps * np.cos(np.radians(st.current_direction_deg))
    ce = st.current_speed_mps * np.sin(np.radians(st.current_direction_deg))
    fixed = current_corrected_course(sim.trial, cn, ce)
    i = np.flatnonzero(np.isfinite(sim.trial.gps_course_deg) & (np.nan_to_num(sim.trial.gps_speed_mps) > 1.5))
    lag = int(round(st.gps_delay_s * st.rate_hz))
    i = i[i >= lag]
    raw_err = (sim.trial.gps_course_deg[i] - sim.true_heading_deg[i - lag] + 180) % 360 - 180
    fixed_err = (fixed.gps_course_deg[i] - sim.true_heading_deg[i - lag] + 180) % 360 - 180
    assert np.abs(np.median(raw_err)) > 0.5 or rms(raw_err) > 1.5
    assert rms(fixed_err) < rms(raw_err)
    assert rms(fixed_err) < 1.5  # the GPS course noise is 1.0°


def _metrics(rms_deg, total_nT, name="v"):
    return ValidationMetrics(trial_id=name, n_samples=10, total_mean_error_nT=0.0, total_rms_error_nT=total_nT,
                             horizontal_mean_error_nT=0.0, vertical_mean_error_nT=0.0, step_nT=float("nan"),
                             heading_rms_deg=rms_deg, heading_max_deg=rms_deg, heading_mean_deg=0.0,
                             n_heading_samples=10, heading_by_sector=())


def test_compare_models_rule():
    assert compare_models({"axis-aligned": _metrics(1.2, 30.0), "full": _metrics(0.4, 40.0)}) == "full"
    assert compare_models({"axis-aligned": _metrics(0.3, 30.0), "full": _metrics(0.4, 4.0)}) == "axis-aligned"
    # Within 0.01° a tie, broken by the |H| RMS...
    assert compare_models({"axis-aligned": _metrics(0.400, 30.0), "full": _metrics(0.405, 4.0)}) == "full"
    # ...then by the simpler model; a NaN heading RMS (no reference) loses.
    assert compare_models({"full": _metrics(0.4, 4.0), "axis-aligned": _metrics(0.4, 4.0)}) == "axis-aligned"
    assert compare_models({"axis-aligned": _metrics(float("nan"), 1.0), "full": _metrics(3.0, 50.0)}) == "full"
    with pytest.raises(ParameterError):
        compare_models({})


@pytest.mark.parametrize("kwargs, match", [
    ({"max_samples_per_block": 10}, "max_samples_per_block must be >= 100, got 10"),
    ({"loss": "l2"}, "loss must be one of"),
    ({"f_scale_sigma": -1.0}, "f_scale_sigma must be > 0, got -1.0"),
    ({"gps_delay_s": 20.0}, r"gps_delay_s must be in \[0.0, 10.0\], got 20.0"),
    ({"sector_width_deg": 50.0}, "sector_width_deg must divide 360, got 50.0"),
])
def test_settings_are_checked(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        FullFitSettings(**kwargs)
