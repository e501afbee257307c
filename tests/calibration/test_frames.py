"""Frames and heading (eq. 3, 7-8, 23-24), including laws checked with hypothesis."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from calibration.frames import (AttitudeTrig, dcm_nav_to_body, field_intensity, heading_mag_rad, horizontal_vertical,
                               level_field, nav_to_body)
from calibration.reference import ReferenceDateError, ReferenceField, reference_along_track, reference_field

H_N = np.array([27337.7, 2503.5, 40288.6])  # IGRF at the paper's site [nT]

angles = st.floats(min_value=-np.pi, max_value=np.pi, allow_nan=False)
tilts = st.floats(min_value=-1.2, max_value=1.2, allow_nan=False)


def test_dcm_is_a_rotation():
    rng = np.random.default_rng(1)
    c = dcm_nav_to_body(rng.uniform(-3, 3, 50), rng.uniform(-1.5, 1.5, 50), rng.uniform(-3, 3, 50))
    eye = np.einsum("nij,nkj->nik", c, c)
    assert np.allclose(eye, np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(c), 1.0)


def test_dcm_matches_product_of_eq_3():
    psi, theta, phi = 0.7, -0.2, 0.4
    c1 = np.array([[np.cos(psi), np.sin(psi), 0], [-np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
    c2 = np.array([[np.cos(theta), 0, -np.sin(theta)], [0, 1, 0], [np.sin(theta), 0, np.cos(theta)]])
    c3 = np.array([[1, 0, 0], [0, np.cos(phi), np.sin(phi)], [0, -np.sin(phi), np.cos(phi)]])
    assert np.allclose(dcm_nav_to_body(psi, theta, phi), c3 @ c2 @ c1, atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(psi=angles, theta=tilts, phi=tilts)
def test_levelled_field_has_reference_horizontal_and_vertical(psi, theta, phi):
    h_b = nav_to_body(H_N, psi, theta, phi)
    hh, hz = horizontal_vertical(h_b[None, :], np.array([phi]), np.array([theta]))
    assert hh[0] == pytest.approx(np.hypot(H_N[0], H_N[1]), abs=1e-6)
    assert hz[0] == pytest.approx(H_N[2], abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(psi=angles, theta=tilts, phi=tilts)
def test_magnetic_heading_plus_declination_is_true_heading(psi, theta, phi):
    h_b = nav_to_body(H_N, psi, theta, phi)
    mag = heading_mag_rad(h_b[None, :], np.array([phi]), np.array([theta]))[0]
    declination = np.arctan2(H_N[1], H_N[0])
    diff = np.angle(np.exp(1j * (mag + declination - psi)))
    assert abs(diff) < 1e-9


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(angles, tilts, tilts), min_size=2, max_size=40), st.randoms())
def test_heading_unchanged_by_sample_order(states, rnd):
    psi, theta, phi = (np.array(v) for v in zip(*states))
    h_b = nav_to_body(np.tile(H_N, (len(psi), 1)), psi, theta, phi)
    heading = heading_mag_rad(h_b, phi, theta)
    order = list(range(len(psi)))
    rnd.shuffle(order)
    shuffled = heading_mag_rad(h_b[order], phi[order], theta[order])
    assert np.allclose(shuffled, heading[order], atol=1e-12)


def test_single_sample_equals_batch():
    rng = np.random.default_rng(2)
    psi, theta, phi = rng.uniform(-3, 3, 20), rng.uniform(-1, 1, 20), rng.uniform(-1, 1, 20)
    h_b = nav_to_body(np.tile(H_N, (20, 1)), psi, theta, phi)
    batch = heading_mag_rad(h_b, phi, theta)
    singles = [heading_mag_rad(h_b[i], phi[i], theta[i]) for i in range(20)]
    assert np.allclose(batch, singles, atol=1e-14)
    lev = level_field(h_b, phi, theta)
    assert np.allclose(lev[5], level_field(h_b[5], phi[5], theta[5]), atol=1e-9)


def test_heading_in_0_to_2pi():
    h_b = nav_to_body(np.tile(H_N, (360, 1)), np.radians(np.arange(360)), 0.0, 0.0)
    heading = heading_mag_rad(h_b, np.zeros(360), np.zeros(360))
    assert heading.min() >= 0 and heading.max() < 2 * np.pi


@pytest.mark.parametrize("date", ["1899-12-31", "2030-06-01", "2031-01-01"])
def test_reference_refuses_dates_outside_igrf(date):
    with pytest.raises(ReferenceDateError, match="outside the IGRF-14"):
        reference_field(36.6, 49.8, date)


def test_reference_declination_where_the_north_component_is_negative():
    # Between the north dip pole (~86° N, 140° E in 2025) and the geographic pole the horizontal
    # field points back south: north < 0, and atan(east/north) would be 180° off (−24° for 156°).
    ref = reference_field(88.0, 140.0, "2025-01-01")
    assert ref.north_nT < -500 and ref.east_nT > 0
    assert 150.0 < ref.declination_deg < 160.0
    # The angle's own meaning, not its formula: true north turned by the declination (clockwise,
    # towards east) is the direction of the horizontal field.
    gamma = np.radians(ref.declination_deg)
    assert ref.horizontal_nT * np.cos(gamma) == pytest.approx(ref.north_nT, abs=1e-6)
    assert ref.horizontal_nT * np.sin(gamma) == pytest.approx(ref.east_nT, abs=1e-6)
    # Each quadrant, from components set by hand.
    for north, east, expected in ((-100.0, 100.0, 135.0), (-100.0, -100.0, -135.0), (100.0, -100.0, -45.0),
                                  (0.0, 100.0, 90.0), (-100.0, 0.0, 180.0)):
        made = ReferenceField(0.0, 0.0, "2025-01-01", north_nT=north, east_nT=east, down_nT=0.0)
        assert made.declination_deg == pytest.approx(expected)
    # The track reference gives the same declination at that site.
    track = reference_along_track(1.7357e9 + np.arange(3.0), np.full(3, 88.0), np.full(3, 140.0))
    assert np.degrees(track.declination_rad) == pytest.approx([ref.declination_deg] * 3, abs=0.1)


def test_track_reference_interpolates_decimated_points():
    n = 20_000
    t = 1.62e9 + np.arange(n) * 1.0
    lat = np.linspace(36.5, 36.7, n)
    lon = np.linspace(49.7, 49.9, n)
    lat[100:200] = np.nan  # a gap is filled
    track = reference_along_track(t, lat, lon)
    pick = [0, 5_000, 12_345, n - 1]
    exact_lat = np.linspace(36.5, 36.7, n)[pick]
    for i, la, lo in zip(pick, exact_lat, lon[pick]):
        ref = reference_field(la, lo, t[0] + 0.5 * (t[-1] - t[0]))
        assert track.total_nT[i] == pytest.approx(ref.total_nT, abs=0.5)
    assert np.isfinite(track.total_nT).all()


def test_attitude_trig_levels_and_field_intensity_give_the_same_values():
    """The trigonometry computed once levels exactly as level_field does (eq. 23), a subset as
    the subset's own, and |H| is np.linalg.norm's, to the last bit."""
    rng = np.random.default_rng(3)
    field = rng.normal(size=(5000, 3)) * 3e4
    roll_deg, pitch_deg = rng.uniform(-30, 30, 5000), rng.uniform(-20, 20, 5000)
    attitude = AttitudeTrig.of_deg(roll_deg, pitch_deg)
    assert np.array_equal(attitude.level_field(field), level_field(field, np.radians(roll_deg), np.radians(pitch_deg)))
    pick = rng.random(5000) < 0.3
    assert np.array_equal(attitude.select(pick).level_field(field[pick]),
                          level_field(field[pick], np.radians(roll_deg[pick]), np.radians(pitch_deg[pick])))
    assert np.array_equal(field_intensity(field), np.linalg.norm(field, axis=1))
