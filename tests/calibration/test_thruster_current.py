"""Thruster-current compensation in the numerics (issue 16): simulator, channel selection, the
full model's joint estimate, the axis-aligned option and the compensation's refusals."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from calibration.coefficients import CoefficientSet
from calibration.current import (CurrentChannel, MissingCurrentError, compassmot_fit, compensated_raw,
                                 select_current_channels)
from calibration.full import FullFitSettings
from calibration.method import CalibrationSettings, calibrate, run_full_step
from calibration.simulate import THRUSTER_STEPS_A, simulate_fleet_vehicle


def _true_heading_rms_deg(sim, coefficients) -> float:
    uw = sim.underway
    t = sim.trial
    cur = {k: v[uw] for k, v in t.currents.items()}
    psi = coefficients.heading_deg(t.mag[uw], t.roll_deg[uw], t.pitch_deg[uw], cur)
    e = (psi - sim.true_heading_deg[uw] + 180.0) % 360.0 - 180.0
    return float(np.sqrt(np.mean(e ** 2)))


@pytest.fixture(scope="module")
def vehicle():
    return simulate_fleet_vehicle("AUV-T", preset="thruster", rate_hz=5.0)


@pytest.fixture(scope="module")
def full_steps(vehicle):
    spin, oab, val = (v.trial for v in vehicle)
    return {est: run_full_step(spin, oab, val, fit_settings=FullFitSettings(estimate_currents=est))
            for est in (False, True)}


def test_simulator_logs_the_current_and_adds_its_field(vehicle):
    spin, oab, val = vehicle
    truth = spin.truth
    assert set(spin.trial.currents) == set(oab.trial.currents) == {"current_a"}
    # The spin test's thruster phase steps through the levels at 4 headings; at rest otherwise.
    levels = np.unique(np.round(spin.true_currents_a["current_a"], 6))
    assert set(levels) == set(THRUSTER_STEPS_A)
    assert [p[0] for p in spin.trial.extra["phases"]][-1] == "thruster"
    assert len(spin.trial.extra["thruster_still"]) == 4
    # Under way I = 1 + 3 v²: the 2 m/s outbound leg and the 1.2 m/s return leg.
    (_, a0, a1, _), (_, b0, b1, _) = oab.trial.extra["legs"]
    t = oab.trial.time_s
    out = (t > a0 + 100) & (t < a1 - 100)
    back = (t > b0 + 100) & (t < b1 - 100)
    assert np.median(oab.true_currents_a["current_a"][out]) == pytest.approx(1 + 3 * 2.0 ** 2, abs=1e-6)
    assert np.median(oab.true_currents_a["current_a"][back]) == pytest.approx(1 + 3 * 1.2 ** 2, abs=1e-6)
    # The raw reading is K (H + Σ m I) + b: removing K m I and the model leaves only the noise.
    k = truth.sensor_matrix()
    m = np.asarray(truth.thrusters[0].field_nT_per_A)
    i = oab.true_currents_a["current_a"]
    h = np.linalg.solve(k, (oab.trial.mag - np.asarray(truth.bias)).T).T - i[:, None] * m
    assert np.sqrt(np.mean((h - oab.true_field_b_nT) ** 2)) < 10.0
    assert np.max(np.abs(i[:, None] * m)) > 1000.0  # the term is large enough to matter
    np.testing.assert_allclose(truth.current_comp_raw_per_A()["current_a"], k @ m)


def test_csv_has_the_current_column(tmp_path, vehicle):
    from calibration.simulate import write_trial_csv
    path = tmp_path / "t.csv"
    write_trial_csv(path, vehicle.calibration.trial)
    header = path.read_text().splitlines()[0].split(",")
    assert header[-1] == "current_a"


def test_channel_selection_leaves_out_flat_and_collinear_channels():
    rng = np.random.default_rng(1)
    i1 = rng.uniform(0, 10, 2000)
    sel = select_current_channels({"current_a": i1, "current_aux_a": np.full(2000, 2.0) + 0.01 * rng.standard_normal(2000),
                                   "current_copy_a": 0.5 * i1 + 0.001 * rng.standard_normal(2000),
                                   "current_stbd_a": rng.uniform(0, 5, 2000)})
    assert sel.estimated == ("current_a", "current_stbd_a")
    why = dict(sel.left_out)
    assert "below the 0.5 A" in why["current_aux_a"]
    assert "follows current_a" in why["current_copy_a"]
    # One constant per trial is regressed out: 0 A at rest and 9 A under way is no excitation.
    groups = np.repeat([0, 1], 1000)
    step = np.where(groups == 1, 9.0, 0.0)
    assert select_current_channels({"current_a": step}, groups=groups).estimated == ()
    assert select_current_channels({"current_a": step}).estimated == ("current_a",)


def test_full_model_estimates_the_compensation_jointly(vehicle, full_steps):
    fit = full_steps[True].fit
    truth = vehicle.calibration.truth.current_comp_raw_per_A()["current_a"]
    (c,) = fit.current_comp
    assert c.name == "current_a"
    err = np.asarray(c.raw_per_A) - truth
    assert np.all(np.abs(err) < 0.02 * np.abs(truth).max())
    assert np.all(np.abs(err) < 5 * np.asarray(c.sd_raw_per_A) + 0.05)
    assert 3.0 < c.nominal_a < 10.0
    # The covariance has the 3 extra parameters, by name.
    assert fit.covariance.shape == (23, 23) and "c_current_a_z" in fit.parameter_sd
    assert fit.current_selection.estimated == ("current_a",)
    doc = fit.coefficients().to_document_fields()
    assert set(doc["current_comp"]) == {"current_a"}


def test_compensation_is_what_fixes_the_heading_and_the_field(vehicle, full_steps):
    val = vehicle.validation
    with_term, without = full_steps[True], full_steps[False]
    assert without.fit.current_comp == ()
    rms_with = _true_heading_rms_deg(val, with_term.coefficients)
    rms_without = _true_heading_rms_deg(val, without.coefficients)
    assert rms_with < 0.2
    assert rms_without > max(2.0 * rms_with, 0.8)
    assert with_term.validation.total_rms_error_nT < 30.0 < 200.0 < without.validation.total_rms_error_nT


def test_axis_aligned_option_measures_the_step_after_compensation(vehicle):
    spin, oab, val = (v.trial for v in vehicle)
    plain = calibrate(spin, oab, val)
    comp = calibrate(spin, oab, val, CalibrationSettings(estimate_currents=True))
    assert plain.current is None and comp.current["estimated"] == ["current_a"]
    truth = vehicle.calibration.truth.current_comp_raw_per_A()["current_a"]
    np.testing.assert_allclose(comp.coefficients.current_comp[0].raw_per_A, truth, atol=0.02 * np.abs(truth).max())
    # The validation pair has a speed change; after compensation its |H| step is gone.
    assert abs(comp.validation.step_nT) < 30.0 < 200.0 < abs(plain.validation.step_nT)
    assert comp.passed and not plain.passed
    assert comp.to_record()["current_comp"]["channels"][0]["name"] == "current_a"
    assert comp.quality()["current_channels_estimated"] == ["current_a"]


def test_a_channel_the_spin_test_lacks_is_left_out_by_the_axis_aligned_option(vehicle):
    spin, oab, val = (v.trial for v in vehicle)
    r = calibrate(replace(spin, currents={}), oab, val, CalibrationSettings(estimate_currents=True))
    assert r.coefficients.current_comp == ()
    assert any("spin test does not log it" in n for n in r.current["notes"])


def test_full_model_without_variation_notes_the_channel_and_still_fits(vehicle):
    spin, oab, val = (v.trial for v in vehicle)
    flat = {"current_a": np.full(oab.n_samples, 4.0)}
    step = run_full_step(replace(spin, currents={}), replace(oab, currents=flat), val)
    assert step.fit.current_comp == ()
    assert step.fit.current_selection.left_out[0][0] == "current_a"
    assert "current_comp" not in step.coefficients.to_document_fields()


def test_applying_compensation_needs_the_channel():
    cs = CoefficientSet((0.0, 0.0, 0.0), (1.0, 1.0, 1.0),
                        current_comp=(CurrentChannel("current_port_a", (2.0, 0.0, -1.0), 1.0),))
    raw = np.array([[100.0, 0.0, 50.0]])
    np.testing.assert_allclose(cs.field_nT(raw, {"current_port_a": np.array([3.0])}), [[96.0, 0.0, 52.0]])
    with pytest.raises(MissingCurrentError, match="current_port_a.*the log has current_a"):
        cs.field_nT(raw, {"current_a": np.array([3.0])})
    with pytest.raises(MissingCurrentError):
        cs.heading_deg(raw, [0.0], [0.0])
    # A document round trip keeps it; one without it is still valid (no compensation).
    back = CoefficientSet.from_document(cs.to_document_fields())
    assert back.current_comp == (CurrentChannel("current_port_a", (2.0, 0.0, -1.0), 1.0),)
    assert CoefficientSet.from_document({"bias": [0, 0, 0], "scale": [1, 1, 1]}).current_comp == ()
    # One sample and a batch agree.
    one = compensated_raw(raw[0], {"current_port_a": 3.0}, cs.current_comp)
    assert one.shape == (3,) and np.allclose(one, [96.0, 0.0, 52.0])


def test_compassmot_style_estimate_recovers_the_still_steps(vehicle):
    spin = vehicle.calibration
    t = spin.trial.time_s
    groups = np.full(t.size, -1)
    for g, (a, b, _) in enumerate(spin.trial.extra["thruster_still"]):
        groups[(t >= a) & (t <= b)] = g
    (c,) = compassmot_fit(spin.trial.mag, spin.trial.currents, groups, ["current_a"])
    truth = spin.truth.current_comp_raw_per_A()["current_a"]
    np.testing.assert_allclose(c.raw_per_A, truth, atol=0.05 * np.abs(truth).max())


def test_document_quality_lists_the_channels(full_steps):
    q = full_steps[True].quality()
    assert q["current_channels_estimated"] == ["current_a"] and q["current_notes"] == []
    assert full_steps[False].quality()["current_channels_estimated"] == []


def test_current_columns_of_the_jacobian_match_finite_differences():
    from calibration.full import PARAMETERS, _Attitude, _Data, _Problem
    rng = np.random.default_rng(3)
    n = 40
    att = _Attitude.from_deg(rng.uniform(-40, 40, n), rng.uniform(-10, 10, n))
    t = np.arange(n) * 1.0
    gps_t = np.arange(-20.0, n + 20.0, 0.5)
    cur = rng.uniform(-5, 10, (n, 2))  # two channels, currents minus nominal [A]
    data = _Data(spin_raw=rng.normal(0, 3000, (n, 3)), spin_att=att, spin_t=t, uw_raw=rng.normal(0, 3000, (n, 3)),
                 uw_att=att, uw_t=t, uw_total=np.full(n, 48000.0), uw_down=np.full(n, 40000.0),
                 hd_raw=rng.normal(0, 3000, (n, 3)), hd_att=att, hd_t=t, hd_decl=np.full(n, 0.09), gps_t=gps_t,
                 gps_vn=2 * np.cos(0.1 * gps_t), gps_ve=2 * np.sin(0.1 * gps_t), gps_valid_t=np.ones(n), run_t=t,
                 spin_cur=cur, uw_cur=cur[::-1].copy(), hd_cur=cur * 0.5)
    prob = _Problem(data, np.ones(5), FullFitSettings())
    assert prob.n_par == len(PARAMETERS) + 6
    p = np.concatenate([np.diag([5.0, 11.0, 4.0]).ravel() + rng.normal(0, 0.1, 9), rng.normal(0, 100, 6),
                        [48000.0, 40000.0, 2.3, 0.05, -0.04], rng.normal(0, 20, 6)])
    _, jac = prob.raw_residuals(p)
    for i in range(len(PARAMETERS) - 5, prob.n_par):
        h = 1e-6 * max(abs(p[i]), 1.0)
        dp = np.zeros_like(p)
        dp[i] = h
        num = (prob.raw_residuals(p + dp)[0] - prob.raw_residuals(p - dp)[0]) / (2 * h)
        np.testing.assert_allclose(jac[:, i], num, rtol=1e-4, atol=1e-6 * np.abs(num).max() + 1e-12, err_msg=str(i))


def test_a_channel_only_the_spin_test_logs_is_noted(vehicle):
    spin, oab, val = (v.trial for v in vehicle)
    step = run_full_step(spin, replace(oab, currents={}), replace(val, currents={}))
    assert step.fit.current_comp == ()
    (name, why), = step.fit.current_selection.left_out
    assert name == "current_a" and "spin test only" in why
