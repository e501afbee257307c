"""Spherical fit (eq. 12-17): exact on clean data, refuses what the data do not determine."""

import numpy as np
import pytest

from calibration.errors import CalibrationError, InsufficientExcitationError, NonRealFitError
from calibration.frames import nav_to_body
from calibration.sphere import SphereFitter, axis_excitation, detect_spin_phases, sphere_fit

H_N = np.array([27337.7, 2503.5, 40288.6])
H0 = float(np.linalg.norm(H_N))
BIAS = np.array([-1865.0, 1385.0, -5171.0])
SCALE = np.array([0.19947, 0.09181, 0.26142])


def spin(n=6000, roll_deg=55.0, pitch_deg=10.0, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1800, n)
    yaw = np.radians(np.mod(t * 0.6, 360))
    roll = np.radians(roll_deg * np.sin(2 * np.pi * t / 37))
    pitch = np.radians(pitch_deg * np.sin(2 * np.pi * t / 53))
    h_b = nav_to_body(np.tile(H_N, (n, 1)), yaw, pitch, roll)
    return h_b * SCALE + BIAS + rng.normal(0, noise, (n, 3)) if noise else h_b * SCALE + BIAS


def test_exact_on_noise_free_limited_spin():
    fit = sphere_fit(spin(), H0)
    assert np.allclose(fit.bias, BIAS, atol=1e-4)
    assert np.allclose(fit.scale, SCALE, rtol=1e-8)
    assert fit.residual_rms_nT < 1e-3


def test_close_with_sensor_noise_and_reports_excitation():
    fit = sphere_fit(spin(noise=3.0), H0)  # 3 sensor units ≈ 15-30 nT per axis
    assert np.allclose(fit.bias[:2], BIAS[:2], atol=5)
    assert abs(fit.bias[2] - BIAS[2]) < 30
    assert np.allclose(fit.scale, SCALE, rtol=5e-3)
    assert 10 < fit.residual_rms_nT < 40
    ex = dict(zip("xyz", fit.excitation))
    assert ex["y"] > 1.8 and ex["x"] > 1.2 and 0.5 < ex["z"] < 1.5


def test_estimator_recovers_the_simulated_sensor():
    raw = spin(noise=1.0)
    est = SphereFitter()
    assert est.fit(raw, H0) is est
    # Against the simulated truth, not against the function the estimator wraps.
    assert np.allclose(est.bias_, BIAS, atol=2) and np.allclose(est.scale_, SCALE, rtol=5e-4)
    # The residual it reports is the RMS of |H| − H0 of its own coefficients, recomputed here.
    magnitude = np.linalg.norm((raw - est.bias_) / est.scale_, axis=1)
    assert est.residual_rms_nT_ == pytest.approx(np.sqrt(np.mean((magnitude - H0) ** 2)), rel=1e-9)
    assert 2 < est.residual_rms_nT_ < 15  # 1 sensor unit of noise ≈ 4-11 nT per axis
    assert est.excitation_.shape == (3,) and est.excitation_.min() > 0.5


def test_estimator_uses_its_own_excitation_setting():
    raw = spin(roll_deg=20.0, pitch_deg=5.0, noise=0.5)
    z = SphereFitter().fit(raw, H0).excitation_[2]
    with pytest.raises(InsufficientExcitationError) as info:
        SphereFitter(min_excitation=z + 0.05).fit(raw, H0)
    assert info.value.axis == "z" and info.value.excitation == pytest.approx(z)


def test_yaw_only_spin_is_refused_naming_z():
    with pytest.raises(InsufficientExcitationError) as info:
        sphere_fit(spin(roll_deg=0.0, pitch_deg=0.0, noise=1.0), H0)
    assert info.value.axis == "z"
    assert "z axis" in str(info.value) and "roll and pitch" in str(info.value)


def test_excitation_threshold_is_configurable():
    # A modest spin (±20° roll, ±5° pitch): z is excited, but less than x and y.
    raw = spin(roll_deg=20.0, pitch_deg=5.0, noise=0.5)
    fit = sphere_fit(raw, H0)  # accepted at the default threshold
    z = fit.excitation[2]
    assert 0.15 < z < 0.6 and z == min(fit.excitation)
    assert sphere_fit(raw, H0, min_excitation=z - 0.01).excitation == fit.excitation
    # The same data refused once the threshold is set above what they show.
    with pytest.raises(InsufficientExcitationError) as info:
        sphere_fit(raw, H0, min_excitation=z + 0.01)
    assert info.value.axis == "z" and info.value.excitation == pytest.approx(z)
    assert f"< {z + 0.01:g}" in str(info.value)


def test_too_few_samples():
    with pytest.raises(CalibrationError, match="at least 20") as info:
        sphere_fit(spin()[:5], H0)
    # The data refusal, not an excitation or fit verdict on five samples.
    assert not isinstance(info.value, (InsufficientExcitationError, NonRealFitError))


def _flat_cloud():
    # A flat cloud: x and y vary, z does not and the quadratic terms are fitted to noise.
    rng = np.random.default_rng(3)
    return np.column_stack([rng.normal(0, 1000, 500), rng.normal(0, 1000, 500), rng.normal(0, 0.1, 500)])


def test_non_real_fit_is_refused():
    # With the excitation check off, the fit itself must find its coefficients non-real.
    with pytest.raises(NonRealFitError, match="non-real"):
        sphere_fit(_flat_cloud(), H0, min_excitation=0.0)


def test_flat_cloud_is_refused_first_for_its_unexcited_axis():
    # At the default threshold the excitation check speaks first and names the flat axis.
    with pytest.raises(InsufficientExcitationError) as info:
        sphere_fit(_flat_cloud(), H0)
    assert info.value.axis == "z" and info.value.excitation < 0.01


def test_axis_excitation_full_turn_is_about_two():
    n = 3600
    yaw = np.radians(np.arange(n) * 0.1)
    h_b = nav_to_body(np.tile([H0, 0, 0], (n, 1)), yaw, 0.0, 0.0)
    ex = axis_excitation(h_b, np.zeros(3), np.ones(3), H0)
    assert ex[0] == pytest.approx(2.0, abs=0.02) and ex[1] == pytest.approx(2.0, abs=0.02)
    assert ex[2] < 1e-9


def test_detect_spin_phases():
    t = np.arange(0, 900, 0.5)
    roll = 40 * np.sin(2 * np.pi * t / 30)
    pitch = np.where(t >= 300, 8 * np.sin(2 * np.pi * t / 40), 0.0)
    yaw = np.where(t >= 600, (t - 600) * 1.0, 0.0)
    phases = detect_spin_phases(t, roll, pitch, yaw)
    labels = [p[0] for p in phases]
    assert labels == ["roll", "roll_pitch", "roll_pitch_yaw"]
    assert phases[1][1] == pytest.approx(300, abs=20) and phases[2][1] == pytest.approx(600, abs=20)
