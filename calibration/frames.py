"""Frames, levelling and tilt-compensated heading (docs/method.md §2, §5, §7; paper eq. 3, 7-8, 23-24).

Navigation frame n is North-East-Down; body frame b is x forward, y starboard, z down. Angles
inside this module are radians (``*_rad``); the public edges of the package take degrees.
Everything is vectorised: angles of shape (n,) and fields of shape (n, 3); a single sample is
the case n = 1 (or plain scalars and a (3,) vector).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * np.pi


def dcm_nav_to_body(yaw_rad, pitch_rad, roll_rad) -> np.ndarray:
    """Direction-cosine matrix ``C_n^b = C3(φ) · C2(θ) · C1(ψ)`` (eq. 3).

    Parameters
    ----------
    yaw_rad, pitch_rad, roll_rad : array_like of shape (n,) or scalars — ψ, θ, φ [rad]

    Returns
    -------
    array of shape (n, 3, 3), or (3, 3) for scalar inputs.
    """
    psi, theta, phi = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (yaw_rad, pitch_rad, roll_rad)))
    cps, sps = np.cos(psi), np.sin(psi)
    cth, sth = np.cos(theta), np.sin(theta)
    cph, sph = np.cos(phi), np.sin(phi)
    # Product C3·C2·C1 written out (eq. 3).
    c = np.empty(psi.shape + (3, 3))
    c[..., 0, 0] = cth * cps
    c[..., 0, 1] = cth * sps
    c[..., 0, 2] = -sth
    c[..., 1, 0] = sph * sth * cps - cph * sps
    c[..., 1, 1] = sph * sth * sps + cph * cps
    c[..., 1, 2] = sph * cth
    c[..., 2, 0] = cph * sth * cps + sph * sps
    c[..., 2, 1] = cph * sth * sps - sph * cps
    c[..., 2, 2] = cph * cth
    return c


def nav_to_body(field_n, yaw_rad, pitch_rad, roll_rad) -> np.ndarray:
    """Body-frame field ``H^b = C_n^b H^n`` (eq. 2) [same unit as ``field_n``].

    ``field_n`` : array of shape (n, 3) or (3,) — North, East, Down components.
    """
    c = dcm_nav_to_body(yaw_rad, pitch_rad, roll_rad)
    return np.einsum("...ij,...j->...i", c, np.asarray(field_n, dtype=float))


def level_field(field_b, roll_rad, pitch_rad) -> np.ndarray:
    """Level a body-frame field with roll and pitch: ``H^l = C2ᵀ(θ) C3ᵀ(φ) H^b`` (eq. 23).

    Parameters
    ----------
    field_b : array of shape (n, 3) — body-frame field [any unit]
    roll_rad, pitch_rad : array of shape (n,) — φ, θ [rad]

    Returns
    -------
    array of shape (n, 3) — the field in the levelled frame (x towards the vehicle's heading in
    the horizontal plane, z down). Its z component is the vertical field ``Hz^n``.
    """
    phi = np.asarray(roll_rad, dtype=float)
    theta = np.asarray(pitch_rad, dtype=float)
    return level_field_trig(field_b, np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta))


def level_field_trig(field_b, cos_roll, sin_roll, cos_pitch, sin_pitch) -> np.ndarray:
    """:func:`level_field` with the attitude's cosines and sines given (eq. 23).

    For callers that level the same samples many times (the back-stepping iterations), so
    that the trigonometry is computed once.
    """
    h = np.asarray(field_b, dtype=float)
    cph, sph, cth, sth = cos_roll, sin_roll, cos_pitch, sin_pitch
    hx, hy, hz = h[..., 0], h[..., 1], h[..., 2]
    out = np.empty(np.broadcast(hx, cth).shape + (3,))
    x_l, y_l, z_l = out[..., 0], out[..., 1], out[..., 2]  # views: each row written in place
    np.multiply(cph, hy, out=y_l)
    y_l -= sph * hz  # C3ᵀ, second row (eq. 8, M2)
    z_r = sph * hy
    z_r += cph * hz  # C3ᵀ, third row
    np.multiply(cth, hx, out=x_l)
    x_l += sth * z_r  # C2ᵀ, first row (eq. 7, M1)
    np.multiply(cth, z_r, out=z_l)
    z_l -= sth * hx  # C2ᵀ, third row
    return out


@dataclass(frozen=True, eq=False)
class AttitudeTrig:
    """The cosines and sines of roll φ and pitch θ at every sample of a trial: the entries of
    C3(φ) and C2(θ) that the levelling ``H^l = C2ᵀ(θ) C3ᵀ(φ) H^b`` (eq. 23) multiplies by.

    Computed once per trial (:meth:`of_deg`) and handed to every levelling of its samples —
    the validation of each model, the comparison with the champion — which would otherwise each
    take four transcendental functions of millions of angles. Arrays of shape (n,) [-].
    """

    cos_roll: np.ndarray
    sin_roll: np.ndarray
    cos_pitch: np.ndarray
    sin_pitch: np.ndarray

    @classmethod
    def of_deg(cls, roll_deg, pitch_deg) -> "AttitudeTrig":
        """From roll and pitch [deg] (a trial's ``roll_deg``, ``pitch_deg``)."""
        phi, theta = np.radians(roll_deg), np.radians(pitch_deg)
        return cls(np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta))

    def select(self, pick) -> "AttitudeTrig":
        """The trigonometry of the samples a boolean mask or an index array picks."""
        return AttitudeTrig(self.cos_roll[pick], self.sin_roll[pick], self.cos_pitch[pick], self.sin_pitch[pick])

    def level_field(self, field_b) -> np.ndarray:
        """:func:`level_field` of a body-frame field (n, 3) at these attitudes (eq. 23) [unit of ``field_b``]."""
        return level_field_trig(field_b, self.cos_roll, self.sin_roll, self.cos_pitch, self.sin_pitch)


def field_intensity(field) -> np.ndarray:
    """Intensity ``|H| = sqrt(Hx² + Hy² + Hz²)`` of fields of shape (n, 3) (the H0 of eq. 1) [unit of ``field``].

    The squares summed column by column, in the order ``np.linalg.norm(field, axis=1)`` sums
    them (the same values), in one array of shape (n,) instead of a strided reduction.
    """
    h = np.asarray(field, dtype=float)
    total = h[:, 0] * h[:, 0]
    total += h[:, 1] * h[:, 1]
    total += h[:, 2] * h[:, 2]
    return np.sqrt(total, out=total)


def horizontal_vertical(field_b, roll_rad, pitch_rad) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal and vertical field in the navigation frame, ``Hh^n`` and ``Hz^n`` (eq. 24).

    Returns two arrays of shape (n,) in the unit of ``field_b``.
    """
    lev = level_field(field_b, roll_rad, pitch_rad)
    return np.hypot(lev[..., 0], lev[..., 1]), lev[..., 2]


def heading_mag_rad(field_b, roll_rad, pitch_rad) -> np.ndarray:
    """Tilt-compensated magnetic heading ψ_mag in [0, 2π) (eq. 7-8).

    ``M1 = Mx cθ + My sφ sθ + Mz cφ sθ``, ``M2 = My cφ − Mz sφ``, ``ψ_mag = atan2(−M2, M1)``.
    Normalising M = H^b/|H^b| does not change the angle, so the field is used as it is.

    Parameters
    ----------
    field_b : array of shape (n, 3) — calibrated body-frame field [nT]
    roll_rad, pitch_rad : array of shape (n,) [rad]
    """
    return heading_of_level_field_rad(level_field(field_b, roll_rad, pitch_rad))


def heading_of_level_field_rad(level_nT) -> np.ndarray:
    """Magnetic heading ψ_mag in [0, 2π) of a field already levelled (eq. 8): ``atan2(−M2, M1)``.

    level_nT : array of shape (n, 3) — :func:`level_field`'s output [any unit]
    """
    lev = np.asarray(level_nT)
    return np.mod(np.arctan2(-lev[..., 1], lev[..., 0]), TWO_PI)  # (eq. 8)


def wrap_pi(angle_rad):
    """Wrap an angle to [-π, π) [rad]."""
    return np.mod(np.asarray(angle_rad) + np.pi, TWO_PI) - np.pi


def wrap_2pi(angle_rad):
    """Wrap an angle to [0, 2π) [rad]."""
    return np.mod(angle_rad, TWO_PI)


def circular_mean_rad(angle_rad, axis=None) -> np.ndarray:
    """Mean direction of angles [rad], in [-π, π)."""
    a = np.asarray(angle_rad, dtype=float)
    return np.arctan2(np.nanmean(np.sin(a), axis=axis), np.nanmean(np.cos(a), axis=axis))
