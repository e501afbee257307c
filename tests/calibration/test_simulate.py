"""Tests of the trial simulator: the contract, the truth it claims, and its frame conventions."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest

from calibration.errors import ParameterError
from calibration.frames import heading_mag_rad, level_field
from calibration.reference import igrf_ned_nT, reference_field
from calibration.simulate import (
    SimulatedTrial,
    TrialSettings,
    VehicleTruth,
    axis_aligned_truth,
    iter_trial_csv,
    simulate_fleet_vehicle,
    simulate_mission,
    simulate_out_and_back,
    simulate_spin_test,
    simulate_validation_survey,
    steel_hull_environment,
    steel_hull_truth,
    vary_truth,
    write_trial_csv,
)
from calibration.trial import TRIAL_COLUMNS, TrialData

#: No noise anywhere, so identities hold to rounding.
QUIET = TrialSettings(ahrs_roll_noise_deg=0.0, ahrs_pitch_noise_deg=0.0, ahrs_yaw_noise_deg=0.0,
                      gps_course_noise_deg=0.0, gps_speed_noise_mps=0.0)


def _noiseless(truth: VehicleTruth) -> VehicleTruth:
    return dataclasses.replace(truth, noise_sensor_units=0.0)


def _wrap180(deg):
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module")
def fleet():
    return simulate_fleet_vehicle("AUV-07", preset="steel_hull", seed=3)


@pytest.fixture(scope="module")
def spin():
    return simulate_spin_test(steel_hull_truth(), steel_hull_environment(seed=1), duration_s=300.0)


@pytest.fixture(scope="module")
def oab_current():
    """A short out-and-back in a cross current, noiseless sensors, 1 s GPS delay."""
    settings = dataclasses.replace(QUIET, current_speed_mps=0.1, current_direction_deg=150.0, gps_delay_s=1.0)
    return simulate_out_and_back(_noiseless(steel_hull_truth()), settings, leg_length_m=2000.0, dive_s=300.0,
                                 surface_s=40.0, swing_headings=6, swing_run_s=(40.0, 60.0))


ALL_KINDS = ["calibration", "out_and_back", "validation"]


# ---------------------------------------------------------------- contract and shapes

def test_fleet_vehicle_kinds_sizes_and_order(fleet):
    assert [s.trial.kind for s in fleet] == ALL_KINDS
    total = sum(s.trial.n_samples for s in fleet)
    assert 50_000 <= total <= 150_000
    for a, b in zip(fleet[:-1], fleet[1:]):
        assert a.trial.time_s[-1] < b.trial.time_s[0]
    assert all(s.trial.extra["vehicle_id"] == "AUV-07" for s in fleet)
    assert fleet.calibration.truth.vehicle_id == "AUV-07"


@pytest.mark.parametrize("which", [0, 1, 2])
def test_columns_shapes_and_types(fleet, which):
    sim: SimulatedTrial = fleet[which]
    tr = sim.trial
    n = tr.n_samples
    cols = tr.to_columns()
    assert tuple(cols) == TRIAL_COLUMNS
    assert all(np.shape(v) == (n,) for v in cols.values())
    assert tr.mag.shape == (n, 3) and tr.gps_valid.dtype == bool
    assert np.all(np.diff(tr.time_s) > 0)
    assert np.all(np.isfinite(tr.mag)) and np.all(np.isfinite(tr.lat_deg)) and np.all(np.isfinite(tr.lon_deg))
    assert np.all(np.abs(tr.roll_deg) < 90) and np.all(np.abs(tr.pitch_deg) < 90)
    # Course only with a fix; speed only with a fix.
    assert not np.any(np.isfinite(tr.gps_course_deg) & ~tr.gps_valid)
    assert not np.any(np.isfinite(tr.gps_speed_mps) & ~tr.gps_valid)
    for arr in (sim.true_heading_deg, sim.true_roll_deg, sim.true_pitch_deg, sim.underway, sim.true_course_deg):
        assert arr.shape == (n,)
    assert sim.true_field_b_nT.shape == (n, 3) and sim.reference_ned_nT.shape == (n, 3)
    assert sim.underway.dtype == bool
    # Round trip through the column dict.
    back = TrialData.from_columns(cols, kind=tr.kind)
    np.testing.assert_array_equal(back.mag, tr.mag)
    np.testing.assert_array_equal(back.gps_valid, tr.gps_valid)


def test_time_starts_at_requested_epoch():
    settings = TrialSettings(start_date="2021-06-01")
    sim = simulate_spin_test(axis_aligned_truth(), settings, duration_s=30.0)
    assert sim.trial.time_s[0] == 1622505600.0  # 2021-06-01T00:00:00Z
    sim = simulate_spin_test(axis_aligned_truth(), settings, duration_s=30.0, t0_s=1.7e9)
    assert sim.trial.time_s[0] == 1.7e9
    assert sim.trial.time_s[1] - sim.trial.time_s[0] == pytest.approx(1.0 / settings.rate_hz)


def test_csv_writer_contract(tmp_path, fleet):
    tr = fleet.out_and_back.trial.select(np.arange(0, fleet.out_and_back.trial.n_samples, 7))
    path = tmp_path / "oab.csv"
    assert write_trial_csv(path, tr, chunk_rows=1000) == tr.n_samples
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == TRIAL_COLUMNS
    body = rows[1:]
    assert len(body) == tr.n_samples
    by_name = {c: [r[i] for r in body] for i, c in enumerate(TRIAL_COLUMNS)}
    assert set(by_name["gps_valid"]) == {"true", "false"}
    np.testing.assert_array_equal(np.array(by_name["gps_valid"]) == "true", tr.gps_valid)
    assert not any("nan" in r for row in body for r in row)
    course = np.array([float(v) if v else np.nan for v in by_name["gps_course_deg"]])
    np.testing.assert_array_equal(np.isnan(course), np.isnan(tr.gps_course_deg))
    np.testing.assert_allclose(course, tr.gps_course_deg, atol=1e-4, equal_nan=True)
    np.testing.assert_allclose(np.array(by_name["time"], dtype=float), tr.time_s, atol=1e-6, rtol=0)
    np.testing.assert_allclose(np.array(by_name["mag_z"], dtype=float), tr.mag[:, 2], atol=1e-3)
    np.testing.assert_allclose(np.array(by_name["lat_deg"], dtype=float), tr.lat_deg, atol=1e-8)
    # The block size does not change the text.
    assert "".join(iter_trial_csv(tr, chunk_rows=333)) == path.read_text()


# ---------------------------------------------------------------- the truth it claims

@pytest.mark.parametrize("which", [0, 1, 2])
def test_true_field_magnitude_is_igrf_plus_anomaly(fleet, which):
    sim = fleet[which]
    np.testing.assert_allclose(np.linalg.norm(sim.true_field_b_nT, axis=1),
                               np.linalg.norm(sim.reference_ned_nT + sim.anomaly_ned_nT, axis=1), rtol=1e-12)
    # The reference is the IGRF at the true position: check a few samples directly.
    # Surface rows log the true position (submerged ones log dead reckoning).
    surf = np.flatnonzero(sim.trial.gps_valid)
    pick = surf[np.linspace(0, surf.size - 1, 5).astype(int)]
    lat, lon = sim.trial.lat_deg[pick], sim.trial.lon_deg[pick]
    n, e, d = igrf_ned_nT(lat, lon, float(np.mean(sim.trial.time_s)))
    np.testing.assert_allclose(sim.reference_ned_nT[pick], np.column_stack([n, e, d]), atol=1.0)


def test_spin_field_includes_site_anomaly(spin):
    anomaly = np.array(steel_hull_environment().site_anomaly_ned_nT)
    ref = reference_field(spin.settings.site_lat_deg, spin.settings.site_lon_deg, float(spin.trial.time_s[0]))
    np.testing.assert_allclose(spin.reference_ned_nT[0], ref.ned_nT, atol=0.5)
    np.testing.assert_array_equal(spin.anomaly_ned_nT, anomaly)
    total = np.linalg.norm(spin.true_field_b_nT, axis=1)
    np.testing.assert_allclose(total, np.linalg.norm(ref.ned_nT + anomaly), atol=0.5)
    assert abs(total.mean() - ref.total_nT) > 100.0  # the anomaly is really there


def test_paper_site_reference_values(fleet):
    # docs/method.md §4 eq. 25: Hh 27473, Hz 40247, H0 48730 nT at the spin site in 2021.
    ref = fleet.calibration.reference_ned_nT[0]
    assert np.hypot(ref[0], ref[1]) == pytest.approx(27473, abs=5)
    assert ref[2] == pytest.approx(40247, abs=5)
    assert np.linalg.norm(ref) == pytest.approx(48730, abs=5)


@pytest.mark.parametrize("which", [0, 1, 2])
def test_calibrated_field_recovers_true_body_field(fleet, which):
    sim = fleet[which]
    est = sim.truth.calibrated_field(sim.trial.mag, sim.underway)
    err = est - sim.true_field_b_nT
    # Noise mapped through K⁻¹: about noise / s per axis [nT].
    expected = np.asarray(sim.truth.noise_sensor_units) / np.asarray(sim.truth.scale)
    assert np.all(np.abs(err.mean(axis=0)) < 0.2 * expected + 0.5)
    np.testing.assert_allclose(err.std(axis=0), expected, rtol=0.25)


def test_calibrated_field_is_exact_inverse_and_batch_matches_single():
    truth = steel_hull_truth()
    rng = np.random.default_rng(5)
    h = rng.normal(0, 30_000, (50, 3))
    uw = rng.random(50) > 0.5
    raw = truth.raw_reading(h, uw)
    np.testing.assert_allclose(truth.calibrated_field(raw, uw), h, atol=1e-7)
    single = truth.calibrated_field(raw[3], bool(uw[3]))
    assert single.shape == (3,)
    np.testing.assert_allclose(single, truth.calibrated_field(raw, uw)[3], atol=1e-9)
    np.testing.assert_allclose(truth.raw_reading(h[3], bool(uw[3])), raw[3], atol=1e-9)


def test_sensor_matrix_composition():
    k = axis_aligned_truth().sensor_matrix()
    np.testing.assert_allclose(k, np.diag([0.19947, 0.09181, 0.26142]), atol=1e-15)
    t = steel_hull_truth()
    r = t.misalignment_matrix()
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    si = t.soft_iron_matrix()
    np.testing.assert_allclose(si, si.T)
    assert si[0, 1] == 0.04 and si[0, 2] == -0.06 and si[1, 2] == 0.03
    np.testing.assert_allclose(t.sensor_matrix(), np.diag(t.scale) @ r @ si)
    # A small yaw misalignment rotates the x axis towards y by that angle.
    yaw = VehicleTruth(misalignment_deg=(0, 0, 2.0)).misalignment_matrix()
    assert np.degrees(np.arctan2(yaw[0, 1], yaw[0, 0])) == pytest.approx(2.0)


def test_underway_field_only_while_moving(fleet):
    oab = fleet.out_and_back
    assert not fleet.calibration.underway.any()
    assert oab.underway.mean() > 0.99 and not oab.underway[0]  # spin-up from rest
    truth = oab.truth
    est_wrong = truth.calibrated_field(oab.trial.mag, False)
    shift = (est_wrong - oab.true_field_b_nT)[oab.underway].mean(axis=0)
    np.testing.assert_allclose(shift, truth.underway_field_nT, atol=1.0)


# ---------------------------------------------------------------- frame conventions agree with frames.py

@pytest.mark.parametrize("which", [0, 1])
def test_level_field_of_true_body_field_gives_reference(fleet, which):
    sim = fleet[which]
    lev = level_field(sim.true_field_b_nT, np.radians(sim.true_roll_deg), np.radians(sim.true_pitch_deg))
    ned = sim.true_field_ned_nT
    np.testing.assert_allclose(lev[:, 2], ned[:, 2], atol=1e-6)
    np.testing.assert_allclose(np.hypot(lev[:, 0], lev[:, 1]), np.hypot(ned[:, 0], ned[:, 1]), atol=1e-6)


@pytest.mark.parametrize("which", [0, 1, 2])
def test_heading_mag_plus_declination_is_true_heading(fleet, which):
    sim = fleet[which]
    psi_mag = np.degrees(heading_mag_rad(sim.true_field_b_nT, np.radians(sim.true_roll_deg),
                                         np.radians(sim.true_pitch_deg)))
    ned = sim.true_field_ned_nT
    declination = np.degrees(np.arctan2(ned[:, 1], ned[:, 0]))
    assert np.max(np.abs(_wrap180(psi_mag + declination - sim.true_heading_deg))) < 1e-8
    if which > 0:  # no anomaly: the IGRF declination of the trial itself
        assert np.max(np.abs(_wrap180(psi_mag + sim.declination_deg - sim.true_heading_deg))) < 1e-8


def test_ahrs_bias_and_noise(fleet):
    sim = fleet.out_and_back
    s = sim.settings
    d_roll = sim.trial.roll_deg - sim.true_roll_deg
    d_pitch = sim.trial.pitch_deg - sim.true_pitch_deg
    assert d_roll.mean() == pytest.approx(s.ahrs_roll_bias_deg, abs=0.01)
    assert d_pitch.mean() == pytest.approx(s.ahrs_pitch_bias_deg, abs=0.01)
    assert d_roll.std() == pytest.approx(s.ahrs_roll_noise_deg, rel=0.05)
    assert np.std(_wrap180(sim.trial.yaw_deg - sim.true_heading_deg)) == pytest.approx(s.ahrs_yaw_noise_deg,
                                                                                       rel=0.05)


# ---------------------------------------------------------------- spin test

def test_spin_phases_and_motion(spin):
    tr = spin.trial
    assert tr.kind == "calibration"
    phases = tr.extra["phases"]
    assert [p[0] for p in phases] == ["roll", "roll_pitch", "roll_pitch_yaw"]
    assert phases[0][1] == tr.time_s[0] and phases[-1][2] == tr.time_s[-1]
    assert all(len(p) == 3 for p in phases)
    inner = 15.0  # away from the smoothed boundaries [s]

    def window(i):
        return (tr.time_s >= phases[i][1] + inner) & (tr.time_s <= phases[i][2] - inner)

    roll, pitch = spin.true_roll_deg, spin.true_pitch_deg
    heading = np.degrees(np.unwrap(np.radians(spin.true_heading_deg)))
    for i in range(3):
        w = window(i)
        assert 45.0 < np.max(np.abs(roll[w])) <= 55.5
        assert np.ptp(heading[w]) > 300.0 if i == 2 else np.ptp(heading[w]) < 10.0
    assert np.max(np.abs(pitch[window(0)])) < 1.0
    assert 6.0 < np.max(np.abs(pitch[window(1)])) <= 10.5
    assert np.max(np.abs(pitch)) <= 10.5
    assert not spin.underway.any() and tr.gps_valid.all()
    assert np.all(np.isnan(tr.gps_course_deg)) and np.all(np.isnan(tr.gps_speed_mps))
    assert np.ptp(tr.lat_deg) == 0 and np.ptp(tr.lon_deg) == 0
    assert tr.lat_deg[0] == 36.57 and tr.lon_deg[0] == 49.74
    np.testing.assert_allclose(tr.depth_m, 0.5)


def test_yaw_only_spin_leaves_z_unexcited():
    sim = simulate_spin_test(axis_aligned_truth(), TrialSettings(seed=2), duration_s=200.0, yaw_only=True)
    tr = sim.trial
    assert [p[0] for p in tr.extra["phases"]] == ["yaw"]
    assert np.max(np.abs(sim.true_roll_deg)) < 1.0 and np.max(np.abs(sim.true_pitch_deg)) < 1.0
    h = sim.true_field_b_nT
    assert np.ptp(h[:, 2]) < 0.02 * np.ptp(h[:, 0])
    assert np.ptp(h[:, 0]) > 1.8 * 27_000 and np.ptp(h[:, 1]) > 1.8 * 27_000
    assert np.ptp(tr.mag[:, 2]) < 0.03 * np.ptp(tr.mag[:, 0])


def test_spin_rejects_bad_phase_label():
    with pytest.raises(ParameterError, match="phase label"):
        simulate_spin_test(axis_aligned_truth(), phases=("roll", "twist"))


# ---------------------------------------------------------------- out-and-back

def test_out_and_back_has_two_reciprocal_submerged_legs(oab_current):
    sim = oab_current
    tr = sim.trial
    assert tr.kind == "out_and_back"
    (l1, a1, b1, h1), (l2, a2, b2, h2) = tr.extra["legs"]
    assert (l1, l2) == ("outbound", "return") and h1 == 62.0 and h2 == 242.0
    assert b1 - a1 == pytest.approx(1000.0) and b2 - a2 == pytest.approx(1000.0)  # 2 km at 2 m/s
    for a, b, h in ((a1, b1, h1), (a2, b2, h2)):
        w = (tr.time_s >= a) & (tr.time_s < b)
        assert np.max(np.abs(_wrap180(sim.true_heading_deg[w] - h))) < 1e-9
        deep = tr.depth_m[w] > 1.0
        assert deep.mean() > 0.6  # mostly submerged ...
        assert np.all(~tr.gps_valid[w][deep]) and np.all(np.isnan(tr.gps_course_deg[w][deep]))
    # ... surfacing once on the way (dive 300 s, surface 40 s)
    w = (tr.time_s >= a1) & (tr.time_s < b1)
    assert tr.gps_valid[w].any()
    # Swing first: surface runs spread over 360°.
    runs = tr.extra["swing_runs"]
    assert len(runs) == 6
    assert sorted(r[3] for r in runs) == pytest.approx(sorted((62.0 + 60.0 * k) % 360 for k in range(6)))
    assert tr.time_s[0] <= runs[0][1] and runs[-1][2] < a1
    # Pitch trim under way, nose up, the same on both legs.
    for a, b in ((a1, b1), (a2, b2)):
        w = (tr.time_s >= a) & (tr.time_s < b) & (tr.depth_m > 9.5)
        assert np.mean(sim.true_pitch_deg[w]) == pytest.approx(3.0, abs=0.2)


def test_out_and_back_field_steps_between_legs_with_wrong_z_scale(oab_current):
    sim = oab_current
    tr = sim.trial
    # With a z scale 20 % off, the level horizontal field leaks into z with opposite signs on
    # reciprocal legs: the reason the out-and-back run measures sz (docs/method.md §6).
    k = sim.truth.sensor_matrix().copy()
    k[2] *= 1.2
    est = (tr.mag - np.asarray(sim.truth.bias)) @ np.linalg.inv(k).T
    means = []
    for _, a, b, _h in tr.extra["legs"]:
        w = (tr.time_s >= a) & (tr.time_s < b) & (tr.depth_m > 9.5)
        means.append(np.linalg.norm(est[w], axis=1).mean())
    assert abs(means[0] - means[1]) > 50.0


def test_gps_course_is_delayed_course_over_ground_with_current(oab_current):
    sim = oab_current
    tr = sim.trial
    s = sim.settings
    psi = np.radians(sim.true_heading_deg)
    speed = 2.0
    cn = s.current_speed_mps * np.cos(np.radians(s.current_direction_deg))
    ce = s.current_speed_mps * np.sin(np.radians(s.current_direction_deg))
    expected = np.degrees(np.arctan2(speed * np.sin(psi) + ce, speed * np.cos(psi) + cn)) % 360.0
    ok = np.isfinite(tr.gps_course_deg)
    assert ok.sum() > 1000
    # Steady runs: course = heading + crab angle of the current; the delay does not matter.
    steady = np.zeros_like(ok)
    for _lab, a, b, _h in tr.extra["swing_runs"] + tr.extra["legs"]:
        steady |= (tr.time_s >= a + 5.0) & (tr.time_s < b)
    sel = ok & steady & (tr.time_s > tr.time_s[0] + 12.0)  # after the spin-up from rest
    np.testing.assert_allclose(_wrap180(tr.gps_course_deg[sel] - expected[sel]), 0.0, atol=1e-6)
    crab = _wrap180(tr.gps_course_deg[sel] - sim.true_heading_deg[sel])
    assert np.max(np.abs(crab)) > 1.5  # 0.1 m/s across 2 m/s ≈ 2.9°
    # Everywhere (turns included) the logged course is the true course one delay earlier.
    lag = int(round(s.gps_delay_s * s.rate_hz))
    idx = np.flatnonzero(ok)
    idx = idx[idx >= lag]
    np.testing.assert_allclose(_wrap180(tr.gps_course_deg[idx] - sim.true_course_deg[idx - lag]), 0.0, atol=1e-6)
    turning = np.abs(_wrap180(sim.true_course_deg[idx] - sim.true_course_deg[idx - lag])) > 1.0
    assert turning.sum() > 50  # the delay was visible in the turns
    speed_ok = np.isfinite(tr.gps_speed_mps[idx])
    assert np.all(speed_ok)


def test_dead_reckoning_drifts_with_current_submerged(oab_current):
    sim = oab_current
    tr = sim.trial
    s = sim.settings
    from calibration.reference import EARTH_RADIUS_M

    first_dive = np.flatnonzero(~tr.gps_valid)[0]  # the swing is all at the surface
    resurface = first_dive + np.argmax(tr.gps_valid[first_dive:])
    last_sub = resurface - 1
    # Positions as metres from the site.
    north = np.radians(tr.lat_deg - s.site_lat_deg) * EARTH_RADIUS_M
    elapsed = tr.time_s[last_sub] - tr.time_s[first_dive - 1]
    # DR ignores the current: at the last submerged sample it lags the fix taken at the surface.
    true_north_next = north[resurface]
    drift = true_north_next - north[last_sub]
    cn = s.current_speed_mps * np.cos(np.radians(s.current_direction_deg))
    step_north = 2.0 * np.cos(np.radians(62.0)) / s.rate_hz + cn / s.rate_hz
    assert drift - step_north == pytest.approx(cn * elapsed, rel=0.02)


def test_out_and_back_duration_scaling():
    sim = simulate_out_and_back(axis_aligned_truth(), TrialSettings(rate_hz=1.0), duration_s=7200.0, swing=False)
    assert sim.trial.n_samples == 7200
    (_, a1, b1, _), (_, a2, b2, _) = sim.trial.extra["legs"]
    assert b1 - a1 == pytest.approx(b2 - a2)
    with pytest.raises(ParameterError, match="duration_s"):
        simulate_out_and_back(axis_aligned_truth(), duration_s=100.0)


# ---------------------------------------------------------------- validation and mission

def test_validation_survey_headings_and_pair(fleet):
    sim = fleet.validation
    tr = sim.trial
    assert tr.kind == "validation"
    runs = tr.extra["runs"]
    assert [r[3] for r in runs] == pytest.approx([30.0 * k for k in range(12)])
    for label, a, b, h in runs:
        w = (tr.time_s >= a + 15.0) & (tr.time_s < b - 15.0)
        if label == "surface":
            assert tr.gps_valid[w].all() and np.isfinite(tr.gps_course_deg[w]).all()
        else:
            assert (tr.depth_m[w] > 1.0).mean() > 0.5 and not tr.gps_valid[w & (tr.depth_m > 1.0)].any()
    assert sum(r[0] == "submerged" for r in runs) == 3
    (_, _, _, h1), (_, _, _, h2) = tr.extra["legs"]
    assert _wrap180(h2 - h1) == pytest.approx(180.0) or _wrap180(h2 - h1) == pytest.approx(-180.0)


def test_mission_lawnmower():
    sim = simulate_mission(axis_aligned_truth(), TrialSettings(rate_hz=2.0), n_lanes=4, lane_length_m=600.0,
                           dive_s=200.0, surface_s=30.0)
    tr = sim.trial
    assert tr.kind == "mission"
    lanes = tr.extra["lanes"]
    assert [lane[3] for lane in lanes] == [0.0, 180.0, 0.0, 180.0]
    # Surfacings along the way, with fixes, for drift checks.
    starts = np.flatnonzero(np.diff(tr.gps_valid.astype(int)) == 1)
    assert starts.size >= 2
    # Lanes step east by the spacing.
    east = np.radians(tr.lon_deg - 49.74) * 6_371_000.0 * np.cos(np.radians(36.57))
    for k, (_lab, a, b, _h) in enumerate(lanes):
        w = (tr.time_s >= a) & (tr.time_s < b)
        np.testing.assert_allclose(east[w], 100.0 * k, atol=1.0)


# ---------------------------------------------------------------- presets, seeds, parameter limits

def test_presets_numbers():
    a = axis_aligned_truth()
    assert a.bias == (-1865.0, 1385.0, -5171.0) and a.scale == (0.19947, 0.09181, 0.26142)
    assert a.underway_field_nT == (0.0, 0.0, 0.0) and a.misalignment_deg == (0.0, 0.0, 0.0)
    s = steel_hull_truth()
    assert 0.02 <= max(abs(s.soft_iron[0][1]), abs(s.soft_iron[0][2]), abs(s.soft_iron[1][2])) <= 0.08
    assert 1.0 <= max(abs(v) for v in s.misalignment_deg) <= 2.0
    assert 100.0 <= np.linalg.norm(s.underway_field_nT) <= 1000.0
    e = steel_hull_environment()
    assert 0.3 <= max(abs(e.ahrs_roll_bias_deg), abs(e.ahrs_pitch_bias_deg)) <= 0.5
    assert 0.05 <= e.current_speed_mps <= 0.1
    assert TrialSettings().site_lat_deg == 36.57 and TrialSettings().start_date == "2021-06-01"
    v = vary_truth(a, 4, vehicle_id="AUV-09")
    assert v.vehicle_id == "AUV-09" and v.bias != a.bias and all(x > 0 for x in v.scale)


def test_seed_reproducible():
    kw = dict(duration_s=60.0)
    a = simulate_spin_test(steel_hull_truth(), TrialSettings(seed=11), **kw)
    b = simulate_spin_test(steel_hull_truth(), TrialSettings(seed=11), **kw)
    c = simulate_spin_test(steel_hull_truth(), TrialSettings(seed=12), **kw)
    np.testing.assert_array_equal(a.trial.mag, b.trial.mag)
    np.testing.assert_array_equal(a.trial.roll_deg, b.trial.roll_deg)
    assert not np.array_equal(a.trial.mag, c.trial.mag)


@pytest.mark.parametrize("make, match", [
    (lambda: VehicleTruth(scale=(0.2, -0.1, 0.3)), "scale y must be > 0"),
    (lambda: VehicleTruth(soft_iron=[[0, 0.1, 0], [0.2, 0, 0], [0, 0, 0]]), "symmetric"),
    (lambda: VehicleTruth(bias=(1.0, 2.0)), "bias must be three"),
    (lambda: TrialSettings(rate_hz=0.0), "rate_hz must be > 0"),
    (lambda: TrialSettings(start_date="June"), "start_date"),
    (lambda: TrialSettings(gps_delay_s=-1.0), "gps_delay_s"),
    (lambda: simulate_validation_survey(axis_aligned_truth(), leg_s=-5.0), "leg_s must be > 0, got -5.0"),
    (lambda: simulate_fleet_vehicle(preset="wooden"), "preset"),
])
def test_parameter_limits(make, match):
    with pytest.raises(ParameterError, match=match):
        make()
