"""Issue 16 follow-up: the full model's predicted heading σ includes the thruster-current
terms' uncertainty, averaged over the currents the vehicle runs at under way."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.full import (FullFitSettings, _current_moments_a, _heading_level, _vehicle_idx, full_fit,
                              heading_sigma_by_sector)
from calibration.simulate import simulate_fleet_vehicle

W = np.array([[1.02, 0.01, -0.02], [0.00, 0.97, 0.01], [0.01, -0.01, 1.01]])
B = np.array([120.0, -80.0, 40.0])
REF = np.array([27338.0, 2502.0, 40289.0])


def _spd(n: int, scale: float, seed: int) -> np.ndarray:
    a = np.random.default_rng(seed).standard_normal((n, n))
    return scale * (a @ a.T / n + np.eye(n))


def _sigmas(*args, **kw) -> np.ndarray:
    return np.array([v for _, v in heading_sigma_by_sector(*args, **kw)[0]])


def test_a_constant_current_offset_acts_like_bias_uncertainty():
    """At a constant ΔI = d the term m·d is a bias: σ with Σ_m equals σ with Σ_b + d² Σ_m."""
    cov12 = np.diag(np.r_[np.full(9, 1e-8), np.full(3, 4.0)])
    sigma_m = _spd(3, 0.5, seed=2)
    d = 3.0
    big = np.zeros((15, 15))
    big[:12, :12], big[12:, 12:] = cov12, sigma_m
    as_bias = cov12.copy()
    as_bias[9:12, 9:12] += d ** 2 * sigma_m
    with_currents = _sigmas(W, B, big, REF, current_moments_a=(np.array([d]), np.array([[d ** 2]])))
    np.testing.assert_allclose(with_currents, _sigmas(W, B, as_bias, REF), rtol=1e-9)
    assert np.all(with_currents > 1.05 * _sigmas(W, B, cov12, REF))
    # At the nominal current (ΔI = 0 throughout) the current terms add nothing.
    at_nominal = _sigmas(W, B, big, REF, current_moments_a=(np.zeros(1), np.zeros((1, 1))))
    np.testing.assert_allclose(at_nominal, _sigmas(W, B, cov12, REF), rtol=1e-12)


def test_the_average_over_currents_matches_an_explicit_per_sample_sum():
    """Two channels, correlated parameters, currents of non-zero mean: σ² equals the mean over
    the samples of gᵀΣg with g differentiated explicitly over [W, b, m₁, m₂] at each ΔI."""
    scale = np.r_[np.full(9, 1e-3), np.full(3, 2.0), np.full(6, 0.3)]
    cov = _spd(18, 1.0, seed=5) * np.outer(scale, scale)
    di = np.random.default_rng(7).normal([1.0, -0.5], [2.0, 1.0], size=(40, 2))
    got = _sigmas(W, B, cov, REF, current_moments_a=(di.mean(axis=0), di.T @ di / di.shape[0]))
    hh, decl = np.hypot(REF[0], REF[1]), np.arctan2(REF[1], REF[0])
    p0 = np.r_[W.ravel(), B, np.zeros(6)]
    steps = np.r_[np.full(12, 1e-6) * np.maximum(np.abs(p0[:12]), 1e-3), np.full(6, 1e-4)]
    expected = []
    for k in range(8):
        psi = np.radians((k + 0.5) * 45.0) - decl
        raw = np.linalg.inv(W) @ np.array([np.cos(psi) * hh, -np.sin(psi) * hh, REF[2]]) + B
        var = []
        for d in di:
            def heading(p):  # the compensated reading raw − b − Σ m ΔI, with m estimated as p[12:]
                return _heading_level(p[:9].reshape(3, 3), p[9:12], raw - p[12:].reshape(2, 3).T @ d)
            g = np.array([(heading(p0 + h * e) - heading(p0 - h * e)) / (2 * h) for h, e in zip(steps, np.eye(18))])
            var.append(g @ cov @ g)
        expected.append(np.degrees(np.sqrt(np.mean(var))))
    np.testing.assert_allclose(got, expected, rtol=1e-4)


def test_wrong_covariance_shape_is_refused():
    with pytest.raises(ValueError, match="15×15 for 1 current channel"):
        heading_sigma_by_sector(W, B, np.eye(12), REF, current_moments_a=(np.zeros(1), np.zeros((1, 1))))


@pytest.fixture(scope="module")
def thruster_fit():
    spin, oab, _ = (v.trial for v in simulate_fleet_vehicle("AUV-T", preset="thruster", rate_hz=5.0))
    return full_fit(spin, oab, settings=FullFitSettings(estimate_currents=True)), oab


def test_the_full_fit_sigma_includes_the_current_terms(thruster_fit):
    fit, oab = thruster_fit
    (channel,) = fit.current_comp
    s = FullFitSettings(estimate_currents=True)
    moments = _current_moments_a(oab, ("current_a",), {"current_a": channel.nominal_a}, s)
    assert moments[1][0, 0] > 1.0  # the legs run at different currents: ΔI matters
    n0 = fit.covariance.shape[0] - 3
    idx = _vehicle_idx() + [n0, n0 + 1, n0 + 2]
    w, b, ref = np.array(fit.W), np.array(fit.underway_bias), np.array(fit.reference_ned_nT)
    stored = np.array([v for _, v in fit.heading_sigma_by_sector_deg])
    with_terms = _sigmas(w, b, fit.covariance[np.ix_(idx, idx)], ref, current_moments_a=moments)
    without = _sigmas(w, b, fit.covariance[np.ix_(_vehicle_idx(), _vehicle_idx())], ref)
    np.testing.assert_allclose(stored, with_terms, rtol=1e-9)
    assert np.max(np.abs(stored / without - 1.0)) > 1e-3  # the current terms change the prediction
