"""Simulated trial logs with a known truth, for the demo, the tests and the benchmarks.

The simulator makes the trials of docs/trial-log.md (a calibration spin test, the out-and-back run of
§6 with its surface swing of §7, a validation survey and a lawnmower mission) from a vehicle
whose sensor errors are known exactly, so that every step of the calibration can be scored
against the truth. It imports numpy and the calibration package only (no pyarrow, no pandas).

Measurement model (docs/method.md §3, generalised)::

    raw = K · (H^b + h_uw · underway(t) + Σₖ mₖ Iₖ(t)) + b + w,     K = diag(s) · R_mis · (I + X)
    H^b = C_n^b(ψ, θ, φ) · (H^n_IGRF(position) + anomaly_n)          (eq. 2-3, 10-11)

with s the per-axis scale [sensor units nT⁻¹], R_mis a small mounting-misalignment rotation
(body to sensor axes), X a symmetric soft-iron cross-coupling matrix [-], b the hard-iron bias
[sensor units], h_uw a body-fixed field of motors and batteries present only while under way
(speed through water above :attr:`TrialSettings.underway_speed_mps`) [nT], mₖ the body-fixed
field per ampere of current channel k (:class:`ThrusterChannel`, issue 16) [nT A⁻¹] with its
current Iₖ = idle + gain·v² under way (v the speed through water) and stepped during the spin
test's thruster phase, and w white noise [sensor units]. The anomaly is a NED vector at the spin-test site (a pier or the hull of the
support boat) and applies to the spin test only.

Conventions and choices
-----------------------
- Angles are degrees at the public edges, radians inside; time is seconds since the Unix epoch.
- Position is integrated from the velocity over ground (speed through water along the true
  heading plus the water current, which flows *towards* ``current_direction_deg``) and turned
  into latitude and longitude on a local flat earth around the site.
- Submerged, ``lat_deg``/``lon_deg`` are a dead-reckoning estimate: speed through water along
  the true heading, ignoring the current, restarted from the true position at every fix. The
  logged position so drifts by the current × time since the last fix, like a vehicle without
  a DVL (``TrialSettings.dead_reckoning=False`` logs the true position instead). The truth
  arrays always use the true position.
- GPS course and speed are those of the velocity over ground ``gps_delay_s`` earlier, plus
  noise, logged only with a fix (at the surface) and, for the course, above
  ``gps_min_speed_mps``. The GPS position is not delayed.
- The IGRF is evaluated with :func:`calibration.reference.reference_along_track` on a decimated
  track (never per sample) at zero height: a depth of tens of metres changes it by < 1 nT.
- Everything is vectorised over samples; a 10-hour run at 100 Hz (3.6 M samples) takes seconds.

References
----------
Nourmohammadi, H. & Sabet, M. T. (2022). Back-stepping calibration algorithm for three-axial
magnetometer applied to autonomous underwater vehicles with magnetic deviations. Journal of
Control 16(3). (The paper's spin test, out-and-back run and final coefficients: docs/method.md §4-§9.)
"""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from calibration.errors import ParameterError, check_positive, check_range
from calibration.frames import nav_to_body
from calibration.reference import EARTH_RADIUS_M, igrf_ned_nT, reference_along_track
from calibration.trial import TRIAL_COLUMNS, TrialData, is_current_column

#: The paper's reservoir trial site [deg] (docs/method.md §9) and the trial date.
SITE_LAT_DEG = 36.57
SITE_LON_DEG = 49.74
START_DATE = "2021-06-01"

#: Samples per block when the field and the raw readings are computed, so that the (n, 3, 3)
#: rotation matrices of a 3.6 M-sample run never exist at once (memory, not speed).
_BLOCK = 1 << 18

#: Depth below which the GNSS antenna is out of the water and a fix is valid [m]. The legs
#: finder counts > 1 m as submerged (calibration/legs.py), so the two agree.
GPS_MAX_DEPTH_M = 0.5

#: Time to dive to depth or to surface [s]: 10 m in 60 s is a peak 0.33 m s⁻¹, about 10° of
#: pitch at 2 m s⁻¹.
DEPTH_RAMP_S = 60.0


# --------------------------------------------------------------------------------------------
# Truth and settings
# --------------------------------------------------------------------------------------------

def _vec3(name: str, value) -> tuple[float, float, float]:
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full(3, float(a))
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ParameterError(f"{name} must be three finite numbers, got {value!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


def _rotation_small_angles(angles_deg) -> np.ndarray:
    """Rotation from body to sensor axes for angles about x, y, z [deg] (Z-Y-X, eq. 3)."""
    ax, ay, az = np.radians(angles_deg)
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    c1 = np.array([[cz, sz, 0.0], [-sz, cz, 0.0], [0.0, 0.0, 1.0]])
    c2 = np.array([[cy, 0.0, -sy], [0.0, 1.0, 0.0], [sy, 0.0, cy]])
    c3 = np.array([[1.0, 0.0, 0.0], [0.0, cx, sx], [0.0, -sx, cx]])
    return c3 @ c2 @ c1


@dataclass(frozen=True)
class ThrusterChannel:
    """One current channel's body-fixed field and how its current follows the speed (issue 16).

    name : the trial column, ``current_a`` or ``current_<name>_a``
    field_nT_per_A : 3 floats — mₖ, body axes [nT A⁻¹]
    idle_a : current under way at zero speed (electronics, pumps) [A]
    gain_a_s2_m2 : Iₖ = idle_a + gain·v² under way, v the speed through water [A s² m⁻²]
    noise_a : white noise of the logged current, standard deviation [A]
    """

    name: str = "current_a"
    field_nT_per_A: tuple = (0.0, 0.0, 0.0)
    idle_a: float = 1.0
    gain_a_s2_m2: float = 2.0
    noise_a: float = 0.05

    def __post_init__(self):
        if not is_current_column(self.name):
            raise ParameterError(f"ThrusterChannel name must be current_a or current_<name>_a, got {self.name!r}")
        object.__setattr__(self, "field_nT_per_A", _vec3("field_nT_per_A", self.field_nT_per_A))
        for name in ("idle_a", "gain_a_s2_m2", "noise_a"):
            check_range(name, getattr(self, name), 0.0, 1000.0)

    def current_a(self, speed_mps, underway) -> np.ndarray:
        """True current under way [A]: ``idle + gain·v²`` while under way, ``gain·v²`` otherwise."""
        v = np.asarray(speed_mps, dtype=float)
        return np.where(underway, self.idle_a, 0.0) + self.gain_a_s2_m2 * v * v


@dataclass(frozen=True)
class VehicleTruth:
    """The true magnetometer errors of one vehicle (docs/method.md §3 eq. 10-11, generalised).

    Attributes
    ----------
    bias : 3 floats — hard-iron bias b [sensor units]
    scale : 3 floats — per-axis scale s, all > 0 [sensor units nT⁻¹]
    soft_iron : 3 floats (X_xy, X_xz, X_yz) or a symmetric 3×3 — soft-iron cross-coupling X,
        so that the soft-iron matrix is I + X [-]; stored as the full 3×3
    misalignment_deg : 3 floats — mounting misalignment, small rotations about body x, y, z
        (roll, pitch, yaw order Z-Y-X as eq. 3), body to sensor axes [deg]
    underway_field_nT : 3 floats — body-fixed field added while under way (motors,
        batteries), body axes [nT]
    noise_sensor_units : float or 3 floats — white-noise standard deviation per axis
        [sensor units]
    units : str — the label of the sensor units written to the trial
    vehicle_id : str — written to ``trial.extra["vehicle_id"]``
    thrusters : ThrusterChannel sequence — current channels and their fields (issue 16);
        () logs no current and leaves every other draw of the generator as it was
    """

    bias: tuple = (0.0, 0.0, 0.0)
    scale: tuple = (1.0, 1.0, 1.0)
    soft_iron: tuple = (0.0, 0.0, 0.0)
    misalignment_deg: tuple = (0.0, 0.0, 0.0)
    underway_field_nT: tuple = (0.0, 0.0, 0.0)
    noise_sensor_units: tuple | float = 0.0
    units: str = "counts"
    vehicle_id: str = "AUV-SIM"
    thrusters: tuple = ()

    def __post_init__(self):
        object.__setattr__(self, "bias", _vec3("bias", self.bias))
        scale = _vec3("scale", self.scale)
        for axis, s in zip("xyz", scale):
            check_positive(f"scale {axis}", s)
        object.__setattr__(self, "scale", scale)
        x = np.asarray(self.soft_iron, dtype=float)
        if x.shape == (3,):
            xy, xz, yz = x
            x = np.array([[0.0, xy, xz], [xy, 0.0, yz], [xz, yz, 0.0]])
        if x.shape != (3, 3) or not np.all(np.isfinite(x)):
            raise ParameterError(f"soft_iron must be 3 off-diagonals or a 3x3 matrix, got {self.soft_iron!r}")
        if not np.allclose(x, x.T, atol=1e-12):
            raise ParameterError("soft_iron must be symmetric (a soft-iron matrix is), got "
                                 f"{x.tolist()!r}")
        object.__setattr__(self, "soft_iron", tuple(tuple(float(v) for v in row) for row in x))
        mis = _vec3("misalignment_deg", self.misalignment_deg)
        for axis, a in zip("xyz", mis):
            check_range(f"misalignment_deg {axis}", a, -30.0, 30.0)
        object.__setattr__(self, "misalignment_deg", mis)
        object.__setattr__(self, "underway_field_nT", _vec3("underway_field_nT", self.underway_field_nT))
        noise = _vec3("noise_sensor_units", self.noise_sensor_units)
        for axis, w in zip("xyz", noise):
            check_range(f"noise_sensor_units {axis}", w, 0.0, np.inf)
        object.__setattr__(self, "noise_sensor_units", noise)
        thrusters = tuple(self.thrusters)
        if not all(isinstance(t, ThrusterChannel) for t in thrusters):
            raise ParameterError(f"thrusters must be ThrusterChannel values, got {self.thrusters!r}")
        names = [t.name for t in thrusters]
        if len(set(names)) != len(names):
            raise ParameterError(f"thrusters must have distinct names, got {names!r}")
        object.__setattr__(self, "thrusters", thrusters)
        if abs(np.linalg.det(self.sensor_matrix())) < 1e-12 * np.prod(scale):
            raise ParameterError("the sensor matrix K = diag(s)·R_mis·(I + X) is singular; "
                                 "soft_iron is too large")

    def current_comp_raw_per_A(self) -> dict:
        """The true compensation cₖ = K·mₖ of every channel [sensor units A⁻¹] (issue 16)."""
        k = self.sensor_matrix()
        return {t.name: k @ np.asarray(t.field_nT_per_A) for t in self.thrusters}

    def soft_iron_matrix(self) -> np.ndarray:
        """I + X, the soft-iron matrix C_si of eq. 10 [-], shape (3, 3)."""
        return np.eye(3) + np.asarray(self.soft_iron)

    def misalignment_matrix(self) -> np.ndarray:
        """R_mis, the body-to-sensor rotation C_m of eq. 10 [-], shape (3, 3)."""
        return _rotation_small_angles(self.misalignment_deg)

    def sensor_matrix(self) -> np.ndarray:
        """K = diag(s) · R_mis · (I + X) [sensor units nT⁻¹], shape (3, 3)."""
        return np.diag(self.scale) @ self.misalignment_matrix() @ self.soft_iron_matrix()

    def _underway_column(self, underway, n: int) -> np.ndarray:
        u = np.broadcast_to(np.asarray(underway, dtype=float), (n,))
        return u[:, None] * np.asarray(self.underway_field_nT)[None, :]

    def raw_reading(self, field_b_nT, underway) -> np.ndarray:
        """The noiseless raw reading ``K (H^b + h_uw u) + b`` [sensor units] (eq. 10).

        Parameters
        ----------
        field_b_nT : array of shape (n, 3) or (3,) — true body-frame field [nT]
        underway : bool or array of shape (n,) — the vehicle is under way
        """
        h = np.asarray(field_b_nT, dtype=float)
        h2 = np.atleast_2d(h)
        out = (h2 + self._underway_column(underway, h2.shape[0])) @ self.sensor_matrix().T + np.asarray(self.bias)
        return out.reshape(h.shape)

    def calibrated_field(self, raw, underway) -> np.ndarray:
        """The exact inverse of the model: ``H^b = K⁻¹ (raw − b) − h_uw u`` [nT].

        Parameters
        ----------
        raw : array of shape (n, 3) or (3,) — raw magnetometer output [sensor units]
        underway : bool or array of shape (n,) — the vehicle is under way

        Returns
        -------
        array of the shape of ``raw`` — the body-frame field, plus the noise mapped through
        K⁻¹ when ``raw`` is noisy [nT].
        """
        r = np.asarray(raw, dtype=float)
        r2 = np.atleast_2d(r)
        k_inv = np.linalg.inv(self.sensor_matrix())
        h = (r2 - np.asarray(self.bias)) @ k_inv.T - self._underway_column(underway, r2.shape[0])
        return h.reshape(r.shape)


@dataclass(frozen=True)
class TrialSettings:
    """Error sources of the environment and the navigation sensors, and the trial set-up.

    Attributes
    ----------
    rate_hz : sample rate [Hz]
    site_lat_deg, site_lon_deg : spin-test site and start of every run [deg]
    start_date : ISO date (UTC); a trial starts at its midnight unless ``t0_s`` is given
    seed : seed of the random generator (noise, wave phases, run lengths); None is not
        reproducible
    site_anomaly_ned_nT : local anomaly at the spin-test site, North-East-Down, added to the
        IGRF for the spin test only [nT]
    ahrs_roll_noise_deg, ahrs_pitch_noise_deg : AHRS white noise, standard deviation [deg]
    ahrs_roll_bias_deg, ahrs_pitch_bias_deg : AHRS constant bias [deg]
    ahrs_yaw_noise_deg : noise of the informational AHRS heading ``yaw_deg`` [deg]
    current_speed_mps : water current [m s⁻¹]
    current_direction_deg : direction the current flows towards, from true north [deg]
    gps_delay_s : the logged course and speed lag the true motion by this [s] (paper: 2 s)
    gps_course_noise_deg : GPS course noise, standard deviation [deg]
    gps_speed_noise_mps : GPS speed noise, standard deviation [m s⁻¹]
    gps_min_speed_mps : below this speed over ground no course is logged [m s⁻¹]
    underway_speed_mps : above this speed through water the under-way field is on [m s⁻¹]
    dead_reckoning : submerged positions are dead reckoning that ignores the current (True)
        or the true position (False)
    """

    rate_hz: float = 10.0
    site_lat_deg: float = SITE_LAT_DEG
    site_lon_deg: float = SITE_LON_DEG
    start_date: str = START_DATE
    seed: int | None = 0
    site_anomaly_ned_nT: tuple = (0.0, 0.0, 0.0)
    ahrs_roll_noise_deg: float = 0.05
    ahrs_pitch_noise_deg: float = 0.05
    ahrs_roll_bias_deg: float = 0.0
    ahrs_pitch_bias_deg: float = 0.0
    ahrs_yaw_noise_deg: float = 0.5
    current_speed_mps: float = 0.0
    current_direction_deg: float = 0.0
    gps_delay_s: float = 2.0
    gps_course_noise_deg: float = 0.5
    gps_speed_noise_mps: float = 0.02
    gps_min_speed_mps: float = 0.3
    underway_speed_mps: float = 0.3
    dead_reckoning: bool = True

    def __post_init__(self):
        check_positive("rate_hz", self.rate_hz)
        check_range("site_lat_deg", self.site_lat_deg, -89.0, 89.0)
        check_range("site_lon_deg", self.site_lon_deg, -360.0, 360.0)
        try:
            _dt.date.fromisoformat(self.start_date)
        except (TypeError, ValueError) as e:
            raise ParameterError(f"start_date must be an ISO date YYYY-MM-DD, got {self.start_date!r}") from e
        object.__setattr__(self, "site_anomaly_ned_nT", _vec3("site_anomaly_ned_nT", self.site_anomaly_ned_nT))
        for name in ("ahrs_roll_noise_deg", "ahrs_pitch_noise_deg", "ahrs_yaw_noise_deg", "current_speed_mps",
                     "gps_delay_s", "gps_course_noise_deg", "gps_speed_noise_mps", "gps_min_speed_mps",
                     "underway_speed_mps"):
            check_range(name, getattr(self, name), 0.0, np.inf)
        for name in ("ahrs_roll_bias_deg", "ahrs_pitch_bias_deg"):
            check_range(name, getattr(self, name), -10.0, 10.0)

    @property
    def start_epoch_s(self) -> float:
        """Midnight UTC of ``start_date`` [s since the Unix epoch]."""
        d = _dt.date.fromisoformat(self.start_date)
        return _dt.datetime(d.year, d.month, d.day, tzinfo=_dt.timezone.utc).timestamp()


#: The brief's other name for the settings.
SimulationConfig = TrialSettings


def axis_aligned_truth(*, vehicle_id: str = "AUV-01") -> VehicleTruth:
    """The paper's final coefficients as truth (docs/method.md §6, Table 6): the axis-aligned model holds.

    b = (−1865, 1385, −5171) [sensor units], s = (0.19947, 0.09181, 0.26142) [sensor units
    nT⁻¹], no soft iron, misalignment or under-way field, noise 0.5 sensor units (3-5 nT).
    """
    return VehicleTruth(bias=(-1865.0, 1385.0, -5171.0), scale=(0.19947, 0.09181, 0.26142),
                        noise_sensor_units=0.5, vehicle_id=vehicle_id)


def steel_hull_truth(*, vehicle_id: str = "AUV-02") -> VehicleTruth:
    """A steel-hulled vehicle the axis-aligned model does not describe exactly.

    The paper's bias and scale, plus soft-iron cross-coupling (X_xy, X_xz, X_yz) =
    (0.04, −0.06, 0.03), a mounting misalignment of (0.8, −1.5, 1.2)° about x, y, z, an
    under-way field of (150, −80, 350) nT and noise 0.8 sensor units.
    """
    return VehicleTruth(bias=(-1865.0, 1385.0, -5171.0), scale=(0.19947, 0.09181, 0.26142),
                        soft_iron=(0.04, -0.06, 0.03), misalignment_deg=(0.8, -1.5, 1.2),
                        underway_field_nT=(150.0, -80.0, 350.0), noise_sensor_units=0.8,
                        vehicle_id=vehicle_id)


def steel_hull_environment(*, seed: int | None = 0, rate_hz: float = 10.0) -> TrialSettings:
    """A harsher environment to go with :func:`steel_hull_truth`.

    AHRS bias roll +0.4°, pitch −0.3°, AHRS noise 0.1°, a 0.08 m s⁻¹ current towards 120°,
    GPS course noise 1.0°, speed noise 0.05 m s⁻¹, delay 2 s, and a pier anomaly of
    (120, −80, 180) nT NED at the spin-test site.
    """
    return TrialSettings(rate_hz=rate_hz, seed=seed, site_anomaly_ned_nT=(120.0, -80.0, 180.0),
                         ahrs_roll_noise_deg=0.1, ahrs_pitch_noise_deg=0.1,
                         ahrs_roll_bias_deg=0.4, ahrs_pitch_bias_deg=-0.3,
                         current_speed_mps=0.08, current_direction_deg=120.0,
                         gps_course_noise_deg=1.0, gps_speed_noise_mps=0.05)


def vary_truth(truth: VehicleTruth, seed: int, *, bias_sd: float = 300.0, scale_rel_sd: float = 0.05,
               vehicle_id: str | None = None) -> VehicleTruth:
    """A fleet sibling of ``truth``: bias and scale perturbed at random, the rest kept.

    Parameters
    ----------
    bias_sd : standard deviation of the bias change [sensor units]
    scale_rel_sd : relative standard deviation of the scale change [-]
    """
    rng = np.random.default_rng(seed)
    bias = np.asarray(truth.bias) + rng.normal(0.0, bias_sd, 3)
    scale = np.asarray(truth.scale) * np.exp(rng.normal(0.0, scale_rel_sd, 3))
    return replace(truth, bias=tuple(bias), scale=tuple(scale),
                   vehicle_id=truth.vehicle_id if vehicle_id is None else vehicle_id)


def thruster_truth(*, vehicle_id: str = "AUV-03") -> VehicleTruth:
    """The paper's axis-aligned vehicle with a thruster-current field (issue 16).

    :func:`axis_aligned_truth` plus one channel ``current_a`` of (55, −40, 120) nT A⁻¹ (the
    issue's figures) whose current follows the speed, I = 1 + 3 v² A (13 A at 2 m s⁻¹, 28 A at
    3 m s⁻¹), logged with 0.05 A noise.
    """
    return replace(axis_aligned_truth(vehicle_id=vehicle_id),
                   thrusters=(ThrusterChannel("current_a", (55.0, -40.0, 120.0), 1.0, 3.0, 0.05),))


#: The spin test's thruster steps of the thruster scenario (a compassmot-like ramp) [A].
THRUSTER_STEPS_A = (0.0, 5.0, 10.0, 15.0, 20.0, 10.0, 0.0)


def surface_vessel_truth(*, vehicle_id: str = "USV-01") -> VehicleTruth:
    """A surface vessel (USV, boat) with the paper's sensor errors (issue 24 item 7).

    :func:`axis_aligned_truth` with the compass mounted 1.5° off the hull's axis (a rotation
    about z: the axis-aligned model still holds, the swing term A takes it up). Its runs never
    dive (:data:`PRESET_RUN_OPTIONS` ``"surface"``): GPS throughout.
    """
    return replace(axis_aligned_truth(vehicle_id=vehicle_id), misalignment_deg=(0.0, 0.0, 1.5))


# --------------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SimulatedTrial:
    """A simulated trial and the truth behind it (one row per sample).

    Attributes
    ----------
    trial : TrialData — what a vehicle would log (``kind`` set, phases/legs in ``extra``)
    truth : VehicleTruth — the sensor errors used
    settings : TrialSettings — the environment used
    true_heading_deg : (n,) — true heading ψ from true north, in [0, 360) [deg]
    true_roll_deg, true_pitch_deg : (n,) — true attitude φ, θ [deg]
    true_field_b_nT : (n, 3) — true body-frame field H^b, without the under-way field [nT]
    reference_ned_nT : (n, 3) — IGRF at the true position, North-East-Down, without the
        site anomaly [nT]
    anomaly_ned_nT : (3,) — the site anomaly included in ``true_field_b_nT`` (spin test) [nT]
    underway : (n,) bool — speed through water above the threshold (under-way field on)
    true_course_deg : (n,) — true course over ground, undelayed, NaN at rest [deg]
    true_currents_a : channel name → (n,) true current, without the logging noise [A]
    """

    trial: TrialData
    truth: VehicleTruth
    settings: TrialSettings
    true_heading_deg: np.ndarray
    true_roll_deg: np.ndarray
    true_pitch_deg: np.ndarray
    true_field_b_nT: np.ndarray
    reference_ned_nT: np.ndarray
    anomaly_ned_nT: np.ndarray
    underway: np.ndarray
    true_course_deg: np.ndarray
    true_currents_a: dict = field(default_factory=dict)

    @property
    def true_field_ned_nT(self) -> np.ndarray:
        """The true navigation-frame field, IGRF + anomaly [nT], shape (n, 3)."""
        return self.reference_ned_nT + self.anomaly_ned_nT

    @property
    def declination_deg(self) -> np.ndarray:
        """IGRF declination γ at each sample [deg], shape (n,)."""
        return np.degrees(np.arctan2(self.reference_ned_nT[:, 1], self.reference_ned_nT[:, 0]))


# --------------------------------------------------------------------------------------------
# Shared machinery
# --------------------------------------------------------------------------------------------

def _rng(settings: TrialSettings, salt: int) -> np.random.Generator:
    """One generator per trial kind, so a fleet's trials are independent but reproducible."""
    if settings.seed is None:
        return np.random.default_rng()
    return np.random.default_rng([int(settings.seed), salt])


def _smoothstep(u):
    """0 → 1 with zero slope at both ends, for turns and envelopes [-]."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving mean over ``window`` samples, edges held; O(n) through a cumulative sum."""
    half = max(int(window) // 2, 0)
    if half == 0:
        return np.asarray(x, dtype=float)
    m = 2 * half + 1
    cs = np.cumsum(np.pad(np.asarray(x, dtype=float), (half, half), mode="edge"))
    cs = np.concatenate([[0.0], cs])
    return (cs[m:] - cs[:-m]) / m


def _waves(t_rel: np.ndarray, rng: np.random.Generator, periods_s, weights) -> np.ndarray:
    """Sum of sinusoids with random phases, weights summing to 1, so |result| ≤ 1 [-]."""
    out = np.zeros_like(t_rel)
    for p, w in zip(periods_s, weights):
        out += w * np.sin(2.0 * np.pi * t_rel / p + rng.uniform(0.0, 2.0 * np.pi))
    return out


def _t0(settings: TrialSettings, t0_s) -> float:
    return settings.start_epoch_s if t0_s is None else float(t0_s)


def _n_samples(duration_s: float, rate_hz: float) -> int:
    n = int(round(duration_s * rate_hz))
    if n < 2:
        raise ParameterError(f"duration_s × rate_hz must give at least 2 samples, got {n}")
    return n


def _assemble(*, kind: str, truth: VehicleTruth, settings: TrialSettings, rng: np.random.Generator,
              time_s, heading_deg, roll_deg, pitch_deg, lat_true, lon_true, lat_log, lon_log, depth_m,
              gps_valid, gps_course_deg, gps_speed_mps, underway, true_course_deg, anomaly, extra,
              reference=None, currents_a=None) -> SimulatedTrial:
    """Field, raw readings and logged attitude from the true motion (eq. 2-3, 10)."""
    n = time_s.shape[0]
    if reference is None:
        ref = reference_along_track(time_s, lat_true, lon_true)
        ref_ned = np.column_stack([ref.north_nT, ref.east_nT, ref.down_nT])
        del ref
    else:
        ref_ned = np.tile(np.asarray(reference, dtype=float), (n, 1))
    anomaly = np.asarray(anomaly, dtype=float)
    k_t = truth.sensor_matrix().T
    bias = np.asarray(truth.bias)
    h_uw = np.asarray(truth.underway_field_nT)
    noise_sd = np.asarray(truth.noise_sensor_units)
    currents_a = {} if currents_a is None else currents_a
    # Σₖ mₖ Iₖ [nT]; computed only for a vehicle with thrusters, so other trials stay bit-for-bit.
    current_field = None
    if truth.thrusters:
        current_field = np.zeros((n, 3))
        for t in truth.thrusters:
            current_field += np.asarray(currents_a[t.name])[:, None] * np.asarray(t.field_nT_per_A)[None, :]
    field_b = np.empty((n, 3))
    raw = np.empty((n, 3))
    for a in range(0, n, _BLOCK):
        s = slice(a, min(a + _BLOCK, n))
        field_b[s] = nav_to_body(ref_ned[s] + anomaly, np.radians(heading_deg[s]), np.radians(pitch_deg[s]),
                                 np.radians(roll_deg[s]))  # (eq. 2-3)
        if current_field is None:
            raw[s] = (field_b[s] + underway[s, None] * h_uw) @ k_t + bias  # (eq. 10)
        else:
            raw[s] = (field_b[s] + underway[s, None] * h_uw + current_field[s]) @ k_t + bias  # (eq. 10)
        raw[s] += rng.standard_normal((raw[s].shape[0], 3)) * noise_sd
    roll_log = roll_deg + settings.ahrs_roll_bias_deg + settings.ahrs_roll_noise_deg * rng.standard_normal(n)
    pitch_log = pitch_deg + settings.ahrs_pitch_bias_deg + settings.ahrs_pitch_noise_deg * rng.standard_normal(n)
    yaw_log = np.mod(heading_deg + settings.ahrs_yaw_noise_deg * rng.standard_normal(n), 360.0)
    logged_currents = {t.name: np.maximum(np.asarray(currents_a[t.name], dtype=float)
                                          + t.noise_a * rng.standard_normal(n), 0.0) for t in truth.thrusters}
    seed_label = "none" if settings.seed is None else str(settings.seed)
    extra = {"vehicle_id": truth.vehicle_id, "simulated": True, "seed": settings.seed, **extra}
    trial = TrialData(time_s=time_s, mag=raw, roll_deg=roll_log, pitch_deg=pitch_log, lat_deg=lat_log,
                      lon_deg=lon_log, depth_m=depth_m, gps_valid=gps_valid, gps_course_deg=gps_course_deg,
                      gps_speed_mps=gps_speed_mps, yaw_deg=yaw_log, units=truth.units, kind=kind,
                      trial_id=f"{truth.vehicle_id}-{kind}-seed{seed_label}", extra=extra, currents=logged_currents)
    return SimulatedTrial(trial=trial, truth=truth, settings=settings, true_heading_deg=np.mod(heading_deg, 360.0),
                          true_roll_deg=roll_deg, true_pitch_deg=pitch_deg, true_field_b_nT=field_b,
                          reference_ned_nT=ref_ned, anomaly_ned_nT=anomaly, underway=underway,
                          true_course_deg=true_course_deg,
                          true_currents_a={k: np.asarray(v, dtype=float) for k, v in currents_a.items()})


# --------------------------------------------------------------------------------------------
# 1. Spin test
# --------------------------------------------------------------------------------------------

_SPIN_AXES = ("roll", "pitch", "yaw")


def simulate_spin_test(truth: VehicleTruth, settings: TrialSettings | None = None, *,
                       duration_s: float = 600.0, rate_hz: float | None = None, max_roll_deg: float = 55.0,
                       max_pitch_deg: float = 10.0, phases=("roll", "roll_pitch", "roll_pitch_yaw"),
                       yaw_only: bool = False, yaw_revolutions: float = 2.0, initial_heading_deg: float = 30.0,
                       depth_m: float = 0.5, t0_s: float | None = None, thruster_steps_a=None,
                       thruster_step_s: float = 10.0, thruster_headings: int = 4) -> SimulatedTrial:
    """A calibration spin test at the site, the vehicle at rest, turned by a diver (docs/method.md §4, §9).

    The phases share ``duration_s`` equally, each turning the axes its label names (tokens
    ``roll``, ``pitch``, ``yaw`` joined by ``_``), like the paper's Table 2; the amplitudes
    change smoothly from one phase to the next. Roll and pitch are sums of sinusoids within
    ±``max_roll_deg`` and ±``max_pitch_deg``; yaw turns ``yaw_revolutions`` full circles over
    the yaw phases and wobbles ±3° otherwise. The site anomaly of ``settings`` is added to the
    IGRF. The vehicle is at rest: never under way, GPS fix valid, no course or speed.

    Parameters
    ----------
    truth : VehicleTruth
    settings : TrialSettings, optional — default ``TrialSettings()``
    duration_s : length of the test [s]
    rate_hz : sample rate [Hz]; default ``settings.rate_hz``
    max_roll_deg, max_pitch_deg : amplitude of the diver's roll and pitch [deg]
    phases : labels of the successive phases, e.g. ``("roll", "roll_pitch", "roll_pitch_yaw")``
    yaw_only : a level spin about the vertical only (roll and pitch wobble ±0.3°), which
        leaves the z axis unexcited; ``phases`` is then ``("yaw",)``
    yaw_revolutions : full turns over the yaw phases [-]
    initial_heading_deg : heading at the start [deg]
    depth_m : depth of the magnetometer [m]
    t0_s : time of the first sample [s since the epoch]; default midnight of ``start_date``
    thruster_steps_a : current levels [A] of a thruster phase after the turning (issue 16): the
        diver holds the vehicle still at ``thruster_headings`` headings 360°/k apart and each
        channel of ``truth.thrusters`` in turn steps through the levels, ``thruster_step_s``
        each, the other channels off — a compassmot-like test at the pier. None (default): no
        phase, and the trial is what it was before currents existed. The phase lasts
        ``thruster_headings · (channels · levels · thruster_step_s + 30 s)`` beyond ``duration_s``.
    thruster_step_s : duration of one current level [s]
    thruster_headings : number of headings of the thruster phase [-]

    Returns
    -------
    SimulatedTrial with ``kind="calibration"`` and ``trial.extra["phases"]`` a list of
    ``(label, t_start_s, t_end_s)`` in the clock of ``time_s`` [s]; with a thruster phase its
    still periods are ``trial.extra["thruster_still"]``, ``(t_start_s, t_end_s, heading_deg)``.
    """
    settings = TrialSettings() if settings is None else settings
    rate = settings.rate_hz if rate_hz is None else check_positive("rate_hz", rate_hz)
    check_positive("duration_s", duration_s)
    check_range("max_roll_deg", max_roll_deg, 0.0, 89.0)
    check_range("max_pitch_deg", max_pitch_deg, 0.0, 89.0)
    if yaw_only:
        phases = ("yaw",)
    phases = tuple(phases)
    if not phases:
        raise ParameterError("phases must name at least one phase, got ()")
    for label in phases:
        tokens = label.split("_")
        if not tokens or any(tok not in _SPIN_AXES for tok in tokens):
            raise ParameterError(f"phase label must join roll, pitch, yaw with '_', got {label!r}")
    rng = _rng(settings, 1)
    n = _n_samples(duration_s, rate)
    t_rel = np.arange(n) / rate
    t0 = _t0(settings, t0_s)
    edges = np.linspace(0.0, n / rate, len(phases) + 1)
    idx = np.clip(np.searchsorted(edges, t_rel, side="right") - 1, 0, len(phases) - 1)
    # Envelopes change over ~10 s (a few % of a phase) so the motion stays smooth across phases.
    smooth = max(1, int(min(10.0, 0.2 * duration_s / len(phases)) * rate))

    def envelope(axis: str) -> np.ndarray:
        on = np.array([axis in label.split("_") for label in phases], dtype=float)
        return _moving_average(on[idx], smooth)

    roll = max_roll_deg * envelope("roll") * _waves(t_rel, rng, (23.0, 8.3), (0.8, 0.2))
    pitch = max_pitch_deg * envelope("pitch") * _waves(t_rel, rng, (17.0, 6.1), (0.7, 0.3))
    roll += 0.3 * _waves(t_rel, rng, (11.0, 3.7), (0.5, 0.5))  # nobody holds a hull perfectly level
    pitch += 0.3 * _waves(t_rel, rng, (13.0, 4.3), (0.5, 0.5))
    yaw_on = envelope("yaw")
    progress = np.cumsum(yaw_on)
    progress = progress / progress[-1] if progress[-1] > 0 else progress
    heading = initial_heading_deg + 360.0 * yaw_revolutions * progress
    heading += 3.0 * _waves(t_rel, rng, (41.0, 13.0), (0.6, 0.4))
    lat = np.full(n, float(settings.site_lat_deg))
    lon = np.full(n, float(settings.site_lon_deg))
    time_s = t0 + t_rel
    north, east, down = igrf_ned_nT([settings.site_lat_deg], [settings.site_lon_deg], float(time_s[n // 2]))
    phase_list = [(label, float(t0 + edges[i]), float(t0 + min(edges[i + 1], t_rel[-1])))
                  for i, label in enumerate(phases)]
    extra = {"phases": phase_list, "yaw_only": bool(yaw_only)}
    currents = {t.name: np.zeros(n) for t in truth.thrusters}
    if thruster_steps_a is not None and truth.thrusters:
        tail = _thruster_phase(truth, rng, rate, float(t_rel[-1]) + 1.0 / rate, float(heading[-1]),
                               tuple(float(v) for v in thruster_steps_a), check_positive("thruster_step_s",
                                                                                        thruster_step_s),
                               int(thruster_headings))
        t_tail, h_tail, r_tail, p_tail, c_tail, still = tail
        time_s = np.concatenate([time_s, t0 + t_tail])
        heading = np.concatenate([heading, h_tail])
        roll = np.concatenate([roll, r_tail])
        pitch = np.concatenate([pitch, p_tail])
        currents = {k: np.concatenate([currents[k], c_tail[k]]) for k in currents}
        extra["phases"] = phase_list + [("thruster", float(t0 + t_tail[0]), float(t0 + t_tail[-1]))]
        extra["thruster_still"] = [(float(t0 + a), float(t0 + b), float(h)) for a, b, h in still]
        n = time_s.shape[0]
        lat = np.full(n, float(settings.site_lat_deg))
        lon = np.full(n, float(settings.site_lon_deg))
    nan = np.full(n, np.nan)
    return _assemble(kind="calibration", truth=truth, settings=settings, rng=rng, time_s=time_s,
                     heading_deg=heading, roll_deg=roll, pitch_deg=pitch, lat_true=lat, lon_true=lon,
                     lat_log=lat.copy(), lon_log=lon.copy(), depth_m=np.full(n, float(depth_m)),
                     gps_valid=np.ones(n, dtype=bool), gps_course_deg=nan, gps_speed_mps=nan.copy(),
                     underway=np.zeros(n, dtype=bool), true_course_deg=nan.copy(),
                     anomaly=settings.site_anomaly_ned_nT, reference=(north[0], east[0], down[0]),
                     extra=extra, currents_a=currents)


def _thruster_phase(truth: VehicleTruth, rng: np.random.Generator, rate: float, t_start: float, heading0: float,
                    levels: tuple, step_s: float, n_headings: int):
    """The spin test's thruster phase: still at each heading, every channel stepped in turn.

    Returns relative time [s], heading, roll, pitch [deg], currents (name → (m,) [A]) and the
    still periods ``(t_start_s, t_end_s, heading_deg)`` relative to the trial start.
    """
    if n_headings < 1 or not levels:
        raise ParameterError(f"the thruster phase needs >= 1 heading and >= 1 level, got {n_headings}, {levels!r}")
    turn_s = 30.0
    names = [t.name for t in truth.thrusters]
    per_station = len(names) * len(levels) * step_s
    m_turn, m_still = int(round(turn_s * rate)), int(round(per_station * rate))
    heads, cur = [], {k: [] for k in names}
    still = []
    h = heading0
    t = t_start
    for j in range(n_headings):
        target = heading0 + 360.0 * j / n_headings
        if j:
            u = (np.arange(m_turn) + 1) / m_turn
            heads.append(h + (target - h) * _smoothstep(u))
            for k in names:
                cur[k].append(np.zeros(m_turn))
            t += m_turn / rate
        h = target
        heads.append(np.full(m_still, h))
        k_rel = np.arange(m_still) / rate
        step = np.minimum((k_rel // step_s).astype(int), len(names) * len(levels) - 1)
        for ci, k in enumerate(names):
            on = (step // len(levels)) == ci
            cur[k].append(np.where(on, np.asarray(levels)[step % len(levels)], 0.0))
        still.append((t, t + (m_still - 1) / rate, h % 360.0))
        t += m_still / rate
    heading = np.concatenate(heads)
    m = heading.shape[0]
    t_rel = t_start + np.arange(m) / rate
    roll = 0.3 * _waves(t_rel, rng, (11.0, 3.7), (0.5, 0.5))
    pitch = 0.3 * _waves(t_rel, rng, (13.0, 4.3), (0.5, 0.5))
    return t_rel, heading, roll, pitch, {k: np.concatenate(v) for k, v in cur.items()}, still


# --------------------------------------------------------------------------------------------
# Runs under way: segments of straight running and turns
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Segment:
    """Straight run (heading0 == heading1) or turn; headings unwrapped [deg]."""

    label: str
    duration_s: float
    heading0_deg: float
    heading1_deg: float
    speed_mps: float
    depth: str  # "surface", "submerged" or "cycle" (the dive/surface schedule)


class _Plan:
    """Builds the segment list, carrying the unwrapped heading from one segment to the next."""

    def __init__(self, heading_deg: float, speed_mps: float, turn_rate_deg_s: float):
        self.heading = float(heading_deg)
        self.speed = float(speed_mps)
        self.turn_rate = check_positive("turn_rate_deg_s", turn_rate_deg_s)
        self.segments: list[_Segment] = []
        self.elapsed = 0.0

    def run(self, label: str, duration_s: float, depth: str) -> tuple[float, float]:
        start = self.elapsed
        self.segments.append(_Segment(label, float(duration_s), self.heading, self.heading, self.speed, depth))
        self.elapsed += float(duration_s)
        return start, self.elapsed

    def turn_to(self, heading_deg: float, depth: str, *, direction: float | None = None) -> None:
        """Turn the shortest way (or ``direction`` ±1) at the plan's turn rate."""
        dh = (float(heading_deg) - self.heading + 180.0) % 360.0 - 180.0
        if direction is not None and dh * direction < 0:
            dh += 360.0 * np.sign(direction)
        if dh == -180.0:
            dh = 180.0
        if abs(dh) < 1e-9:
            return
        # A smoothstep turn peaks at 1.5× its mean rate; size it so the peak is the turn rate.
        dur = 1.5 * abs(dh) / self.turn_rate
        self.segments.append(_Segment("turn", dur, self.heading, self.heading + dh, self.speed, depth))
        self.heading += dh
        self.elapsed += dur


def _displacement_m(segment: _Segment) -> np.ndarray:
    """North and east distance run through the water over a segment [m] (midpoint rule)."""
    u = (np.arange(256) + 0.5) / 256
    h = np.radians(segment.heading0_deg + (segment.heading1_deg - segment.heading0_deg) * _smoothstep(u))
    return segment.speed_mps * segment.duration_s * np.array([np.cos(h).mean(), np.sin(h).mean()])


def _underway_run(*, kind: str, truth: VehicleTruth, settings: TrialSettings, plan: _Plan, rate_hz: float,
                  t0_s, rng: np.random.Generator, dive_s: float, surface_s: float, cycle_origin_s: float,
                  dive_depth_m: float, surface_depth_m: float, pitch_trim_deg: float,
                  surface_pitch_trim_deg: float, depth_ramp_s: float, spinup_s: float, extra: dict) -> SimulatedTrial:
    """Sample a segment plan: heading, speed, depth, attitude, position, GPS; then the field."""
    seg = plan.segments
    dur = np.array([s.duration_s for s in seg])
    ends = np.cumsum(dur)
    starts = ends - dur
    n = _n_samples(ends[-1], rate_hz)
    t_rel = np.arange(n) / rate_hz
    i = np.clip(np.searchsorted(ends, t_rel, side="right"), 0, len(seg) - 1)
    u = (t_rel - starts[i]) / dur[i]
    h0 = np.array([s.heading0_deg for s in seg])
    dh = np.array([s.heading1_deg - s.heading0_deg for s in seg])
    heading = h0[i] + dh[i] * _smoothstep(u)
    del u
    speed = np.array([s.speed_mps for s in seg])[i]
    if spinup_s > 0:
        speed *= _smoothstep(t_rel / spinup_s)

    # Depth: a submerged target per sample, smoothed twice (a triangular kernel spanning
    # depth_ramp_s) so depth and its rate are continuous. The target is first eroded by the
    # kernel's half-width, so the dives and surfacings happen inside the submerged time and a
    # surfacing keeps its whole length at the surface (a dive shorter than depth_ramp_s vanishes).
    mode = np.array([{"surface": 0, "submerged": 1, "cycle": 2}[s.depth] for s in seg], dtype=np.int8)[i]
    del i
    period = dive_s + surface_s
    in_dive = np.mod(t_rel - cycle_origin_s, period) < dive_s if period > 0 else np.zeros(n, dtype=bool)
    target = ((mode == 1) | ((mode == 2) & in_dive)).astype(float)
    del mode, in_dive
    half = max(1, int(0.25 * depth_ramp_s * rate_hz))
    target = (_moving_average(target, 4 * half) >= 1.0 - 1e-9).astype(float)  # erode by 2·half
    frac = _moving_average(_moving_average(target, 2 * half), 2 * half)
    del target
    depth = surface_depth_m + (dive_depth_m - surface_depth_m) * frac
    vz = np.gradient(depth) * rate_hz
    # Nose down when diving: the vertical speed comes from the speed through water (clip: at
    # zero speed during spin-up the ratio is meaningless).
    pitch_dz = -np.degrees(np.arcsin(np.clip(vz / np.maximum(speed, 0.5), -0.5, 0.5)))
    del vz

    # Attitude: trim, waves (stronger at the surface), small oscillations submerged.
    roll_amp = 1.5 + (0.5 - 1.5) * frac
    pitch_amp = 1.0 + (0.3 - 1.0) * frac
    roll = roll_amp * _waves(t_rel, rng, (6.0, 9.7, 3.1), (0.5, 0.3, 0.2))
    pitch = surface_pitch_trim_deg + (pitch_trim_deg - surface_pitch_trim_deg) * frac
    pitch += pitch_amp * _waves(t_rel, rng, (7.3, 11.9, 4.1), (0.5, 0.3, 0.2)) + pitch_dz
    del roll_amp, pitch_amp, pitch_dz, frac

    # Position from the velocity over ground (speed through water + current).
    psi = np.radians(heading)
    c_n = settings.current_speed_mps * np.cos(np.radians(settings.current_direction_deg))
    c_e = settings.current_speed_mps * np.sin(np.radians(settings.current_direction_deg))
    vn = speed * np.cos(psi) + c_n
    ve = speed * np.sin(psi) + c_e
    del psi
    north = np.concatenate([[0.0], np.cumsum(vn[:-1])]) / rate_hz
    east = np.concatenate([[0.0], np.cumsum(ve[:-1])]) / rate_hz
    coslat = np.cos(np.radians(settings.site_lat_deg))
    lat_true = settings.site_lat_deg + np.degrees(north / EARTH_RADIUS_M)
    lon_true = settings.site_lon_deg + np.degrees(east / (EARTH_RADIUS_M * coslat))
    gps_valid = depth < GPS_MAX_DEPTH_M
    if settings.dead_reckoning and settings.current_speed_mps > 0:
        last_fix = np.maximum.accumulate(np.where(gps_valid, np.arange(n), 0))
        since = t_rel - t_rel[last_fix]
        del last_fix
        lat_log = lat_true - np.degrees(c_n * since / EARTH_RADIUS_M)
        lon_log = lon_true - np.degrees(c_e * since / (EARTH_RADIUS_M * coslat))
        del since
    else:
        lat_log, lon_log = lat_true.copy(), lon_true.copy()
    del north, east

    # GPS course and speed: the velocity over ground gps_delay_s ago, plus noise.
    sog = np.hypot(vn, ve)
    cog = np.unwrap(np.arctan2(ve, vn))
    del vn, ve
    moving = sog > 1e-6
    true_course = np.where(moving, np.mod(np.degrees(cog), 360.0), np.nan)
    if settings.gps_delay_s > 0:
        cog = np.interp(t_rel - settings.gps_delay_s, t_rel, cog)
        sog = np.interp(t_rel - settings.gps_delay_s, t_rel, sog)
    course_ok = gps_valid & (sog > settings.gps_min_speed_mps)
    gps_course = np.degrees(cog) + settings.gps_course_noise_deg * rng.standard_normal(n)
    gps_course = np.where(course_ok, np.mod(gps_course, 360.0), np.nan)
    del cog, course_ok
    gps_speed = np.maximum(sog + settings.gps_speed_noise_mps * rng.standard_normal(n), 0.0)
    gps_speed = np.where(gps_valid, gps_speed, np.nan)
    del sog
    underway = speed > settings.underway_speed_mps
    currents = {t.name: t.current_a(speed, underway) for t in truth.thrusters}
    del speed
    time_s = _t0(settings, t0_s) + t_rel
    return _assemble(kind=kind, truth=truth, settings=settings, rng=rng, time_s=time_s, heading_deg=heading,
                     roll_deg=roll, pitch_deg=pitch, lat_true=lat_true, lon_true=lon_true, lat_log=lat_log,
                     lon_log=lon_log, depth_m=depth, gps_valid=gps_valid, gps_course_deg=gps_course,
                     gps_speed_mps=gps_speed, underway=underway, true_course_deg=true_course,
                     anomaly=(0.0, 0.0, 0.0), extra=extra, currents_a=currents)


def _window(t0: float, start_s: float, end_s: float) -> tuple[float, float]:
    return float(t0 + start_s), float(t0 + end_s)


# --------------------------------------------------------------------------------------------
# 2. Out-and-back run
# --------------------------------------------------------------------------------------------

def simulate_out_and_back(truth: VehicleTruth, settings: TrialSettings | None = None, *,
                          leg_length_m: float = 10_000.0, heading_deg: float = 62.0, speed_mps: float = 2.0,
                          dive_s: float = 1000.0, surface_s: float = 50.0, rate_hz: float | None = None,
                          swing: bool = True, swing_headings: int = 10, swing_run_s=(60.0, 120.0),
                          duration_s: float | None = None, pitch_trim_deg: float = 3.0,
                          surface_pitch_trim_deg: float = 2.0, dive_depth_m: float = 10.0,
                          surface_depth_m: float = 0.2, turn_rate_deg_s: float = 3.0,
                          depth_ramp_s: float = DEPTH_RAMP_S,
                          t0_s: float | None = None, return_speed_mps: float | None = None,
                          swing_speeds_mps=None) -> SimulatedTrial:
    """The paper's out-and-back run (docs/method.md §6), with an optional surface swing first (§7).

    Swing: straight surface runs on ``swing_headings`` headings spread evenly over 360°
    (starting at ``heading_deg``), each lasting a random time within ``swing_run_s``, with
    turns between them. Then the outbound leg at ``heading_deg``, a starboard U-turn, and the
    return leg at ``heading_deg + 180``, submerged for ``dive_s`` and surfaced for
    ``surface_s`` in turn from the start of the outbound leg, and a final surfacing of
    ``surface_s``. Under way the vehicle trims nose-up ``pitch_trim_deg`` submerged and
    ``surface_pitch_trim_deg`` at the surface — on reciprocal legs this puts the horizontal
    field into the z axis with opposite signs, which is why sz shows as a step (§6).

    Parameters
    ----------
    truth : VehicleTruth
    settings : TrialSettings, optional — default ``TrialSettings()``
    leg_length_m : length of each leg through the water [m] (ignored with ``duration_s``)
    heading_deg : outbound heading from true north [deg]
    speed_mps : speed through water [m s⁻¹]
    dive_s, surface_s : submerged and surfaced times of the dive cycle [s]
    rate_hz : sample rate [Hz]; default ``settings.rate_hz``
    swing : run the surface swing pattern first
    swing_headings : number of swing headings [-]
    swing_run_s : (min, max) duration of a swing run [s]
    duration_s : if given, the legs are lengthened or shortened so the run lasts this [s]
    pitch_trim_deg, surface_pitch_trim_deg : pitch trim submerged and at the surface [deg]
    dive_depth_m, surface_depth_m : depth submerged and at the surface [m]
    turn_rate_deg_s : peak turn rate [deg s⁻¹]
    depth_ramp_s : time to dive or surface [s]
    t0_s : time of the first sample [s since the epoch]; default midnight of ``start_date``
    return_speed_mps : speed through water of the return leg [m s⁻¹]; default ``speed_mps``
        (a speed change at the turn makes a thruster-current step in |H|, issue 16); the
        return leg keeps the outbound leg's length
    swing_speeds_mps : speeds of the successive swing runs, cycled [m s⁻¹]; default all
        ``speed_mps``

    Returns
    -------
    SimulatedTrial with ``kind="out_and_back"``; ``trial.extra["legs"]`` lists
    ``(label, t_start_s, t_end_s, heading_deg)`` for the outbound and return legs and
    ``trial.extra["swing_runs"]`` the swing runs likewise.
    """
    settings = TrialSettings() if settings is None else settings
    rate = settings.rate_hz if rate_hz is None else check_positive("rate_hz", rate_hz)
    check_positive("speed_mps", speed_mps)
    check_range("dive_s", dive_s, 0.0, np.inf)
    check_range("surface_s", surface_s, 0.0, np.inf)
    rng = _rng(settings, 2)
    plan = _Plan(heading_deg, speed_mps, turn_rate_deg_s)
    runs = []
    if swing:
        if int(swing_headings) < 1:
            raise ParameterError(f"swing_headings must be >= 1, got {swing_headings!r}")
        lo, hi = (float(v) for v in swing_run_s)
        check_positive("swing_run_s min", lo)
        if hi < lo:
            raise ParameterError(f"swing_run_s must be (min, max) with max >= min, got {swing_run_s!r}")
        for k in range(int(swing_headings)):
            h = heading_deg + 360.0 * k / int(swing_headings)
            if swing_speeds_mps is not None:
                plan.speed = check_positive("swing_speeds_mps", list(swing_speeds_mps)[k % len(swing_speeds_mps)])
            plan.turn_to(h, "surface", direction=1.0)
            runs.append(("swing", *plan.run("swing", rng.uniform(lo, hi), "surface"), float(h % 360.0)))
        plan.speed = float(speed_mps)
        plan.turn_to(heading_deg, "surface", direction=1.0)
    # Leg time: from leg_length_m, or what duration_s leaves after everything else.
    u_turn_s = 1.5 * 180.0 / plan.turn_rate
    if duration_s is None:
        check_positive("leg_length_m", leg_length_m)
        leg_s = leg_length_m / speed_mps
    else:
        check_positive("duration_s", duration_s)
        leg_s = 0.5 * (duration_s - plan.elapsed - u_turn_s - surface_s)
        if leg_s <= 0:
            raise ParameterError(f"duration_s must exceed the swing, turn and surfacing "
                                 f"({duration_s - 2 * leg_s:.0f} s), got {duration_s}")
    cycle_origin = plan.elapsed
    out = plan.run("outbound", leg_s, "cycle")
    plan.turn_to(heading_deg + 180.0, "cycle", direction=1.0)
    back_s = leg_s
    if return_speed_mps is not None:
        plan.speed = check_positive("return_speed_mps", return_speed_mps)
        back_s = leg_s * float(speed_mps) / plan.speed
    back = plan.run("return", back_s, "cycle")
    plan.run("recovery", max(surface_s, 1.0), "surface")
    t0 = _t0(settings, t0_s)
    extra = {
        "legs": [("outbound", *_window(t0, *out), float(heading_deg % 360.0)),
                 ("return", *_window(t0, *back), float((heading_deg + 180.0) % 360.0))],
        "swing_runs": [(lab, *_window(t0, a, b), h) for lab, a, b, h in runs],
        "dive_s": float(dive_s), "surface_s": float(surface_s),
    }
    return _underway_run(kind="out_and_back", truth=truth, settings=settings, plan=plan, rate_hz=rate, t0_s=t0,
                         rng=rng, dive_s=dive_s, surface_s=surface_s, cycle_origin_s=cycle_origin,
                         dive_depth_m=dive_depth_m, surface_depth_m=surface_depth_m, pitch_trim_deg=pitch_trim_deg,
                         surface_pitch_trim_deg=surface_pitch_trim_deg, depth_ramp_s=depth_ramp_s, spinup_s=10.0,
                         extra=extra)


# --------------------------------------------------------------------------------------------
# 3. Validation survey
# --------------------------------------------------------------------------------------------

def simulate_validation_survey(truth: VehicleTruth, settings: TrialSettings | None = None, *,
                               headings_deg=None, n_headings: int = 12, leg_s: float = 90.0,
                               speed_mps: float = 1.5, submerged_every: int = 4, pair_heading_deg: float = 62.0,
                               pair_leg_s: float = 400.0, rate_hz: float | None = None, pitch_trim_deg: float = 3.0,
                               surface_pitch_trim_deg: float = 2.0, dive_depth_m: float = 8.0,
                               surface_depth_m: float = 0.2, turn_rate_deg_s: float = 3.0,
                               depth_ramp_s: float = DEPTH_RAMP_S, t0_s: float | None = None,
                               speeds_mps=None, pair_depth: str = "submerged") -> SimulatedTrial:
    """A validation trial (docs/method.md §8): straight runs on many headings and a short out-and-back.

    Runs of ``leg_s`` on each heading, at the surface except every ``submerged_every``-th run
    (0: none; a submerged run lasts ``leg_s + 2 depth_ramp_s``), with turns between them;
    then a submerged pair at ``pair_heading_deg`` and its reciprocal, ``pair_leg_s`` each, and
    a final 60 s surface run.

    Parameters
    ----------
    headings_deg : sequence of headings [deg]; default ``n_headings`` spread over 360° from 0
    n_headings : number of headings when ``headings_deg`` is None [-]
    leg_s : duration of each heading run [s]
    speed_mps : speed through water [m s⁻¹]
    submerged_every : every k-th run is submerged [-]
    pair_heading_deg : heading of the out-and-back pair [deg]
    pair_leg_s : duration of each leg of the pair [s]; 0 leaves the pair out
    rate_hz, pitch_trim_deg, surface_pitch_trim_deg, dive_depth_m, surface_depth_m,
    turn_rate_deg_s, depth_ramp_s, t0_s : as :func:`simulate_out_and_back` [Hz, deg, m, s]
    speeds_mps : speeds of the successive heading runs and then of the pair's two legs,
        cycled [m s⁻¹]; default all ``speed_mps`` (a survey at several speeds, issue 16)
    pair_depth : ``"submerged"`` (default) or ``"surface"``: where the pair is run (a surface
        vessel's, issue 24)

    Returns
    -------
    SimulatedTrial with ``kind="validation"``; ``trial.extra["runs"]`` lists
    ``(label, t_start_s, t_end_s, heading_deg)`` with label ``surface`` or ``submerged``,
    and ``trial.extra["legs"]`` the pair.
    """
    settings = TrialSettings() if settings is None else settings
    rate = settings.rate_hz if rate_hz is None else check_positive("rate_hz", rate_hz)
    check_positive("leg_s", leg_s)
    check_positive("speed_mps", speed_mps)
    if headings_deg is None:
        if int(n_headings) < 1:
            raise ParameterError(f"n_headings must be >= 1, got {n_headings!r}")
        headings_deg = [360.0 * k / int(n_headings) for k in range(int(n_headings))]
    headings = [float(h) for h in headings_deg]
    if not headings:
        raise ParameterError("headings_deg must hold at least one heading, got []")
    if pair_depth not in ("submerged", "surface"):
        raise ParameterError(f"pair_depth must be 'submerged' or 'surface', got {pair_depth!r}")
    rng = _rng(settings, 3)
    plan = _Plan(headings[0], speed_mps, turn_rate_deg_s)
    runs = []
    speeds = None if speeds_mps is None else [check_positive("speeds_mps", v) for v in speeds_mps]
    for k, h in enumerate(headings):
        if speeds is not None:
            plan.speed = speeds[k % len(speeds)]
        plan.turn_to(h, "surface")
        sub = submerged_every > 0 and (k + 1) % int(submerged_every) == 0
        label = "submerged" if sub else "surface"
        # A submerged run also dives and surfaces, so it holds leg_s at depth.
        runs.append((label, *plan.run(label, leg_s + (2.0 * depth_ramp_s if sub else 0.0), label), h % 360.0))
    legs = []
    if pair_leg_s > 0:
        if speeds is not None:
            plan.speed = speeds[len(headings) % len(speeds)]
        plan.turn_to(pair_heading_deg, "surface")
        legs.append(("outbound", *plan.run("outbound", pair_leg_s, pair_depth), pair_heading_deg % 360.0))
        if speeds is not None:
            plan.speed = speeds[(len(headings) + 1) % len(speeds)]
        plan.turn_to(pair_heading_deg + 180.0, pair_depth, direction=1.0)
        legs.append(("return", *plan.run("return", pair_leg_s, pair_depth), (pair_heading_deg + 180.0) % 360.0))
    plan.run("recovery", 60.0, "surface")
    t0 = _t0(settings, t0_s)
    extra = {"runs": [(lab, *_window(t0, a, b), h) for lab, a, b, h in runs],
             "legs": [(lab, *_window(t0, a, b), h) for lab, a, b, h in legs]}
    return _underway_run(kind="validation", truth=truth, settings=settings, plan=plan, rate_hz=rate, t0_s=t0,
                         rng=rng, dive_s=0.0, surface_s=0.0, cycle_origin_s=0.0, dive_depth_m=dive_depth_m,
                         surface_depth_m=surface_depth_m, pitch_trim_deg=pitch_trim_deg,
                         surface_pitch_trim_deg=surface_pitch_trim_deg, depth_ramp_s=depth_ramp_s, spinup_s=10.0,
                         extra=extra)


# --------------------------------------------------------------------------------------------
# 4. Mission
# --------------------------------------------------------------------------------------------

def simulate_mission(truth: VehicleTruth, settings: TrialSettings | None = None, *, n_lanes: int = 6,
                     lane_length_m: float = 1500.0, lane_spacing_m: float = 100.0, lane_heading_deg: float = 0.0,
                     speed_mps: float = 1.5, dive_s: float = 600.0, surface_s: float = 60.0,
                     rate_hz: float | None = None, pitch_trim_deg: float = 3.0, surface_pitch_trim_deg: float = 2.0,
                     dive_depth_m: float = 10.0, surface_depth_m: float = 0.2, turn_rate_deg_s: float = 3.0,
                     depth_ramp_s: float = DEPTH_RAMP_S, t0_s: float | None = None) -> SimulatedTrial:
    """A lawnmower survey with periodic surfacings (for drift checks of a calibration).

    A 60 s surface run, then ``n_lanes`` lanes of ``lane_length_m`` alternately on
    ``lane_heading_deg`` and its reciprocal, stepping ``lane_spacing_m`` to starboard of the
    first lane between them, submerged ``dive_s`` and surfaced ``surface_s`` in turn.

    Parameters
    ----------
    n_lanes : number of lanes [-]
    lane_length_m, lane_spacing_m : lane length and spacing [m]
    lane_heading_deg : heading of the first lane [deg]
    speed_mps : speed through water [m s⁻¹]
    dive_s, surface_s : dive cycle [s]
    rate_hz, pitch_trim_deg, surface_pitch_trim_deg, dive_depth_m, surface_depth_m,
    turn_rate_deg_s, depth_ramp_s, t0_s : as :func:`simulate_out_and_back` [Hz, deg, m, s]

    Returns
    -------
    SimulatedTrial with ``kind="mission"``; ``trial.extra["lanes"]`` lists
    ``(label, t_start_s, t_end_s, heading_deg)``.
    """
    settings = TrialSettings() if settings is None else settings
    rate = settings.rate_hz if rate_hz is None else check_positive("rate_hz", rate_hz)
    if int(n_lanes) < 1:
        raise ParameterError(f"n_lanes must be >= 1, got {n_lanes!r}")
    check_positive("lane_length_m", lane_length_m)
    check_positive("lane_spacing_m", lane_spacing_m)
    check_positive("speed_mps", speed_mps)
    rng = _rng(settings, 4)
    plan = _Plan(lane_heading_deg, speed_mps, turn_rate_deg_s)
    plan.run("surface", 60.0, "surface")
    cycle_origin = plan.elapsed
    step_heading = lane_heading_deg + 90.0
    lanes = []
    for k in range(int(n_lanes)):
        h = lane_heading_deg + (180.0 if k % 2 else 0.0)
        plan.turn_to(h, "cycle")
        lanes.append((f"lane {k + 1}", *plan.run("lane", lane_length_m / speed_mps, "cycle"), h % 360.0))
        if k + 1 < int(n_lanes):
            # The two 90° turns move the vehicle across too; the step run makes up the rest.
            first = len(plan.segments)
            plan.turn_to(step_heading, "cycle")
            nxt = lane_heading_deg + (0.0 if k % 2 else 180.0)
            turns = [plan.segments[first], _Segment("turn", 1.5 * 90.0 / plan.turn_rate, step_heading,
                                                    step_heading + ((nxt - step_heading + 180.0) % 360.0 - 180.0),
                                                    speed_mps, "cycle")]
            across = sum(_displacement_m(t) for t in turns) @ np.array(
                [np.cos(np.radians(step_heading)), np.sin(np.radians(step_heading))])
            if lane_spacing_m <= across:
                raise ParameterError(f"lane_spacing_m must be > {across:.0f} (the width of two turns at "
                                     f"turn_rate_deg_s {plan.turn_rate} and speed_mps {speed_mps}), "
                                     f"got {lane_spacing_m}")
            plan.run("step", (lane_spacing_m - across) / speed_mps, "cycle")
    plan.run("recovery", max(surface_s, 1.0), "surface")
    t0 = _t0(settings, t0_s)
    extra = {"lanes": [(lab, *_window(t0, a, b), h) for lab, a, b, h in lanes],
             "dive_s": float(dive_s), "surface_s": float(surface_s)}
    return _underway_run(kind="mission", truth=truth, settings=settings, plan=plan, rate_hz=rate, t0_s=t0,
                         rng=rng, dive_s=dive_s, surface_s=surface_s, cycle_origin_s=cycle_origin,
                         dive_depth_m=dive_depth_m, surface_depth_m=surface_depth_m, pitch_trim_deg=pitch_trim_deg,
                         surface_pitch_trim_deg=surface_pitch_trim_deg, depth_ramp_s=depth_ramp_s, spinup_s=10.0,
                         extra=extra)


# --------------------------------------------------------------------------------------------
# A vehicle's trial set
# --------------------------------------------------------------------------------------------

class VehicleTrials(NamedTuple):
    """The three trials of one vehicle's calibration, in the order they are processed."""

    calibration: SimulatedTrial
    out_and_back: SimulatedTrial
    validation: SimulatedTrial


_PRESETS = {"axis_aligned": (axis_aligned_truth, lambda seed, rate: TrialSettings(seed=seed, rate_hz=rate)),
            "steel_hull": (steel_hull_truth, lambda seed, rate: steel_hull_environment(seed=seed, rate_hz=rate)),
            "thruster": (thruster_truth, lambda seed, rate: TrialSettings(seed=seed, rate_hz=rate)),
            "surface": (surface_vessel_truth, lambda seed, rate: TrialSettings(seed=seed, rate_hz=rate))}

#: What a preset changes in its vehicle's runs: preset → run (``spin``, ``oab``, ``val``,
#: ``mission``) → keyword arguments of its simulate_* function. ``surface`` never dives: the
#: out-and-back and the mission at the surface throughout, the survey's pair too (issue 24).
PRESET_RUN_OPTIONS = {
    "thruster": {"spin": {"thruster_steps_a": THRUSTER_STEPS_A},
                 "oab": {"swing_speeds_mps": (1.0, 1.5, 2.0), "return_speed_mps": 1.2},
                 "val": {"speeds_mps": (0.6, 1.8, 3.0)}},
    "surface": {"oab": {"dive_s": 0.0}, "val": {"submerged_every": 0, "pair_depth": "surface"},
                "mission": {"dive_s": 0.0}},
}


def simulate_fleet_vehicle(vehicle_id: str = "AUV-01", *, preset: str = "axis_aligned",
                           truth: VehicleTruth | None = None, settings: TrialSettings | None = None,
                           seed: int | None = 0, rate_hz: float = 10.0, t0_s: float | None = None) -> VehicleTrials:
    """A small, fast set of one vehicle's trials: spin test, out-and-back, validation.

    At 10 Hz about 70 k samples in all: a 600 s spin test; an out-and-back with an 8-heading
    swing (60-90 s runs) and two 3 km legs at 2 m s⁻¹, diving 400 s and surfacing 40 s; a
    12-heading validation (60 s runs) with a 300 s pair. The trials follow one another on the
    start date with an hour between them, from 07:00 UTC.

    Parameters
    ----------
    vehicle_id : written into the truth and the trials
    preset : ``"axis_aligned"`` (:func:`axis_aligned_truth`, default settings),
        ``"steel_hull"`` (:func:`steel_hull_truth`, :func:`steel_hull_environment`),
        ``"thruster"`` (:func:`thruster_truth`, default settings; issue 16): the spin test ends
        with the :data:`THRUSTER_STEPS_A` thruster phase, the out-and-back's swing runs alternate
        1.0/1.5/2.0 m s⁻¹ and its return leg runs at 1.2 m s⁻¹, the validation survey cycles
        0.6/1.8/3.0 m s⁻¹; or ``"surface"`` (:func:`surface_vessel_truth`, default settings; issue 24): a surface
        vessel, GPS throughout: the out-and-back never dives, the validation survey's runs
        and pair are all at the surface (:data:`PRESET_RUN_OPTIONS`)
    truth, settings : override the preset's
    seed : seed of every random draw (overrides ``settings.seed``); None is not reproducible
    rate_hz : sample rate [Hz] (overrides ``settings.rate_hz``)
    t0_s : start of the spin test [s since the epoch]
    """
    if preset not in _PRESETS:
        raise ParameterError(f"preset must be one of {', '.join(_PRESETS)}, got {preset!r}")
    make_truth, make_settings = _PRESETS[preset]
    truth = make_truth() if truth is None else truth
    truth = replace(truth, vehicle_id=vehicle_id)
    settings = make_settings(seed, rate_hz) if settings is None else replace(settings, seed=seed, rate_hz=rate_hz)
    t0 = settings.start_epoch_s + 7 * 3600.0 if t0_s is None else float(t0_s)
    options = PRESET_RUN_OPTIONS.get(preset, {})
    spin = simulate_spin_test(truth, settings, **{"duration_s": 600.0, "t0_s": t0, **options.get("spin", {})})
    t1 = float(spin.trial.time_s[-1]) + 3600.0
    oab = simulate_out_and_back(truth, settings, **{
        "leg_length_m": 3000.0, "speed_mps": 2.0, "dive_s": 400.0, "surface_s": 40.0, "swing_headings": 8,
        "swing_run_s": (60.0, 90.0), "t0_s": t1, **options.get("oab", {})})
    t2 = float(oab.trial.time_s[-1]) + 3600.0
    val = simulate_validation_survey(truth, settings, **{"n_headings": 12, "leg_s": 60.0, "pair_leg_s": 300.0,
                                                         "t0_s": t2, **options.get("val", {})})
    return VehicleTrials(spin, oab, val)


# --------------------------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------------------------

#: printf formats of the docs/trial-log.md columns: 1 µs in time, 0.001 sensor units, ~1 mm in position.
_CSV_FORMATS = {
    "time": "%.6f", "mag_x": "%.3f", "mag_y": "%.3f", "mag_z": "%.3f", "roll_deg": "%.5f", "pitch_deg": "%.5f",
    "lat_deg": "%.8f", "lon_deg": "%.8f", "depth_m": "%.3f", "gps_valid": "%s", "gps_course_deg": "%.4f",
    "gps_speed_mps": "%.4f", "yaw_deg": "%.4f",
}


def iter_trial_csv(trial: TrialData, *, chunk_rows: int = 100_000, header: bool = True):
    """The docs/trial-log.md CSV of a trial as text blocks of ``chunk_rows`` rows.

    Numbers are formatted by one ``%`` template per block applied through ``map`` (no Python
    loop per row or per field); NaN becomes an empty field, ``gps_valid`` ``true``/``false``.
    """
    if int(chunk_rows) < 1:
        raise ParameterError(f"chunk_rows must be >= 1, got {chunk_rows!r}")
    columns = TRIAL_COLUMNS + tuple(trial.currents)  # the current channels last (issue 16)
    if header:
        yield ",".join(columns) + "\n"
    template = ",".join(_CSV_FORMATS.get(c, "%.4f") for c in columns)
    cols = trial.to_columns()
    valid_col = TRIAL_COLUMNS.index("gps_valid")
    words = np.array(["false", "true"])
    n = trial.n_samples
    for a in range(0, n, int(chunk_rows)):
        b = min(a + int(chunk_rows), n)
        lists = [np.asarray(cols[c][a:b], dtype=float).tolist() for c in columns]
        lists[valid_col] = words[np.asarray(cols["gps_valid"][a:b], dtype=bool).astype(np.int8)].tolist()
        text = "\n".join(map(template.__mod__, zip(*lists))) + "\n"
        # Python prints NaN as "nan" and nothing else here contains those letters.
        yield text.replace("nan", "")


def write_trial_csv(path, trial: TrialData, *, chunk_rows: int = 100_000) -> int:
    """Write a trial as a docs/trial-log.md CSV file, in blocks of ``chunk_rows`` rows; return the rows.

    Columns in :data:`calibration.trial.TRIAL_COLUMNS` order, ``time`` as float seconds since
    the Unix epoch with 6 decimals, NaN as empty fields, ``gps_valid`` as ``true``/``false``.
    """
    with open(os.fspath(path), "w", encoding="ascii", newline="") as fh:
        for block in iter_trial_csv(trial, chunk_rows=chunk_rows):
            fh.write(block)
    return trial.n_samples


__all__ = [
    "VehicleTruth", "TrialSettings", "SimulationConfig", "SimulatedTrial", "VehicleTrials",
    "axis_aligned_truth", "steel_hull_truth", "steel_hull_environment", "vary_truth", "ThrusterChannel",
    "thruster_truth", "THRUSTER_STEPS_A",
    "simulate_spin_test", "simulate_out_and_back", "simulate_validation_survey", "simulate_mission",
    "simulate_fleet_vehicle", "iter_trial_csv", "write_trial_csv",
]
