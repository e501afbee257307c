"""The paper's method end to end on simulated trials with a known truth.

Bounds are set from the simulated noise: magnetometer noise 0.5 sensor units (2-5 nT per axis),
AHRS roll/pitch noise 0.05°, GPS course noise 0.5°. With an axis-aligned truth the residual
heading error against the *true* heading comes from the AHRS noise (≈0.05° × tan(dip) ≈ 0.07°
RMS) and the swing fit's estimation error from the noisy GPS course (0.5°/√n, small): a bound
of 0.25° RMS and 1° max is a fraction of a degree with margin for the random draws.
"""

from dataclasses import replace

import numpy as np
import pytest

from calibration.errors import InsufficientExcitationError
from calibration.frames import wrap_pi
from calibration.method import CalibrationSettings, calibrate, run_sphere_step
from calibration.simulate import TrialSettings, axis_aligned_truth, simulate_fleet_vehicle, simulate_spin_test


def heading_error_deg(result, sim):
    heading = result.coefficients.heading_deg(sim.trial.mag, sim.trial.roll_deg, sim.trial.pitch_deg)
    return np.degrees(wrap_pi(np.radians(heading - sim.true_heading_deg)))


@pytest.fixture(scope="module")
def anomaly_case():
    """Axis-aligned truth; the spin site has a pier anomaly, so the sphere fit's scales are off."""
    settings = TrialSettings(seed=3, site_anomaly_ned_nT=(150.0, -100.0, 300.0))
    sims = simulate_fleet_vehicle("AUV-T1", settings=settings, seed=3)
    return sims, calibrate(sims.calibration.trial, sims.out_and_back.trial, sims.validation.trial)


def test_backstepping_recovers_truth_after_site_anomaly(anomaly_case):
    sims, result = anomaly_case
    truth = sims.calibration.truth
    sphere_scale = np.array(result.sphere.fit.scale)
    # The anomaly (≈ +300 nT) biases the spin fit's scales by ~0.6 %; back-stepping removes it.
    assert np.max(np.abs(sphere_scale / truth.scale - 1)) > 3e-3
    assert result.backstep.result.converged and result.backstep.result.plausible
    assert abs(result.backstep.result.final_step_nT) <= 20.0
    assert np.allclose(result.coefficients.scale, truth.scale, rtol=1e-3)
    assert np.allclose(result.coefficients.bias, truth.bias, atol=5.0)  # ≈ 20-50 nT
    assert len(result.backstep.result.passes) >= 2  # pass 0 + at least one correction


def test_calibrated_heading_within_a_fraction_of_a_degree(anomaly_case):
    sims, result = anomaly_case
    err = heading_error_deg(result, sims.validation)
    assert np.sqrt(np.mean(err**2)) < 0.25
    assert np.abs(err).max() < 1.0
    assert result.passed, result.failed_reasons


def test_swing_a_absorbs_declination(anomaly_case):
    sims, result = anomaly_case
    declination = np.radians(np.mean(sims.validation.declination_deg))
    assert result.swing.terms["A"] == pytest.approx(declination, abs=np.radians(0.2))
    assert result.swing.a_alone_rad == pytest.approx(result.swing.terms["A"], abs=np.radians(0.3))
    assert result.swing.fitted_terms == ("A", "B", "C", "D", "E")


def test_underway_vertical_field_is_removed_by_backstepping():
    truth = replace(axis_aligned_truth(), underway_field_nT=(0.0, 0.0, 400.0))
    sims = simulate_fleet_vehicle("AUV-T2", truth=truth, seed=4)
    result = calibrate(sims.calibration.trial, sims.out_and_back.trial, sims.validation.trial)
    spin_only_step = result.backstep.result.passes[0]
    assert abs(spin_only_step.total_error_nT) > 300  # the spin test's bz misses the motors' field
    final = result.backstep.result.passes[-1]
    assert abs(final.step_nT) <= 20 and abs(final.total_error_nT) <= 20
    assert abs(result.validation.total_mean_error_nT) < 40
    err = heading_error_deg(result, sims.validation)
    assert np.sqrt(np.mean(err**2)) < 0.3


def test_every_pass_is_recorded_with_leg_means(anomaly_case):
    _, result = anomaly_case
    passes = result.backstep.result.passes
    assert [p.index for p in passes] == list(range(len(passes)))
    for p in passes:
        assert p.outbound.n_samples > 1000 and p.return_.n_samples > 1000
        assert 40_000 < p.outbound.total_nT < 60_000
    record = result.to_record()
    assert len(record["backstep"]["result"]["passes"]) == len(passes)
    assert record["backstep"]["result"]["passes"][-1]["step_nT"] == pytest.approx(passes[-1].step_nT)


def test_document_has_spec_fields(anomaly_case):
    _, result = anomaly_case
    doc = result.document(vehicle_id="AUV-T1", trials={"calibration": "a", "out_and_back": "b"})
    for key in ("vehicle_id", "model", "bias", "scale", "swing_rad", "gps_delay_s", "reference_field", "quality", "trials"):
        assert key in doc
    assert doc["model"] == "axis-aligned"
    assert set(doc["swing_rad"]) == {"A", "B", "C", "D", "E"}
    assert doc["quality"]["gates_passed"] is True


def test_yaw_only_spin_refused_naming_z():
    truth = axis_aligned_truth()
    spin = simulate_spin_test(truth, TrialSettings(seed=5), yaw_only=True)
    with pytest.raises(InsufficientExcitationError) as info:
        run_sphere_step(spin.trial)
    assert info.value.axis == "z"


def test_non_convergence_is_reported():
    settings = TrialSettings(seed=6, site_anomaly_ned_nT=(150.0, -100.0, 300.0))
    sims = simulate_fleet_vehicle("AUV-T3", settings=settings, seed=6)
    result = calibrate(sims.calibration.trial, sims.out_and_back.trial, sims.validation.trial,
                       CalibrationSettings(tolerance_nT=1e-6, max_passes=1))
    assert not result.backstep.result.converged
    assert any(r.code == "backstep_not_converged" and "did not converge" in r.message
               for r in result.backstep.result.reasons)
    assert not result.passed
    assert "backstep_not_converged" in {r.code for r in result.failed_reasons}


def test_settings_limits_name_the_parameter():
    with pytest.raises(ValueError, match="tolerance_nT must be > 0, got -5"):
        CalibrationSettings(tolerance_nT=-5)
