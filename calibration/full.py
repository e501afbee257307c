"""The ``full`` calibration model: ``H = W · (raw − b)`` fitted jointly on every trial (issue 8).

Beyond the paper. The axis-aligned model (docs/method.md §3) cannot describe soft-iron cross-coupling or
a mounting misalignment, and its one-knob-at-a-time corrections (docs/method.md §6) can remove the
return-leg step by bending sz and bz away from the truth. Here a general 3×3 ``W`` (scale,
soft iron and misalignment in one matrix) and the hard-iron bias are fitted in one robust
non-linear least-squares problem on everything the trials give:

========================  =========================================================  ==========
block                     residual (one per sample)                                  sigma
========================  =========================================================  ==========
``spin_total``            ``|W (raw − b_spin)| − H_site``                             [nT]
``spin_vertical``         ``(L W (raw − b_spin))_z − Z_site``                         [nT]
``underway_total``        ``|W (raw − b_uw)| − |H_IGRF(track)|``                      [nT]
``underway_vertical``     ``(L W (raw − b_uw))_z − H_IGRF,down(track)``               [nT]
``heading``               ``wrap(ψ_tw − ψ_mag − γ)``                                  [rad]
========================  =========================================================  ==========

With current channels (issue 16) every ``raw`` above is first compensated,
``raw − Σₖ cₖ (Iₖ − I₀ₖ)`` (calibration/current.py), and the cₖ [sensor units A⁻¹] are
parameters of the same fit: the spin test's thruster steps at several headings and the speed
changes under way show them (|H| and the vertical see cₖ along different directions at
different attitudes). I₀ₖ, the channel's median current under way, is fixed, so the
document's bias is the bias at cruise current. A channel whose current does not vary enough
beyond the per-block constants (which the two biases absorb) is left out with a note
(:func:`calibration.current.select_current_channels`).

with ``L = C2ᵀ(θ) C3ᵀ(φ)`` the levelling of eq. 23, ``ψ_mag`` the tilt-compensated heading of
eq. 7-8 from ``W (raw − b_uw)``, γ the IGRF declination, and ``ψ_tw`` the direction of the
velocity through the water: the GPS velocity over ground (course and speed logged at
``t + τ``, τ the GPS delay) minus the water current ``c``. Solving
``v_og = v_tw·[cos ψ, sin ψ] + c`` for the heading this way is the same condition as
predicting the course over ground from the heading, with the through-water speed taken from
the GPS speed over ground, and it is linear in ``c``.

Why each block is there:

- the spin test at rest, |H| constant, fixes W up to an orthogonal factor and the at-rest
  bias; the vertical component constant at every roll and pitch fixes most of that factor
  (the angle between gravity and the field does not change). The spin site's own field
  ``H_site``, ``Z_site`` is free: a pier or a hull anomaly makes it differ from the IGRF;
- the out-and-back run under way, |H| and the vertical equal to the IGRF along the track,
  ties the scale to the true field and gives the under-way bias ``b_uw`` (motors and
  batteries add a body-fixed field, ``b_uw = b_spin + K h_uw``); the spin test barely pitches
  (±10°), so the rotation of W about the body y axis comes mostly from here;
- the heading block fixes the rotation about the vertical (mounting yaw, and an AHRS roll
  bias, which no magnetometer-only data can separate from a misalignment and which W then
  absorbs consistently), the GPS delay τ (it shows in turns) and the current (it shows as a
  heading-dependent course error that the swing terms would otherwise learn as a deviation);
- every block's residuals are normalised by that block's own robust noise estimate and the
  loss is ``soft_l1`` with ``f_scale`` a few sigmas, so turns, surfacing transients and
  outliers do not steer the fit.

The swing terms A..E (eq. 19-20) are still fitted afterwards, on the same surface running
with the GPS course corrected for the estimated current, and they stay in the document.

The coefficient document carries ``model="full"``, ``soft_iron=W``, ``bias=b_uw`` (what the
vehicle uses under way, when it navigates; the at-rest bias is in the quality record) and
``scale=diag(W⁻¹)``, so that a vehicle that knows only the axis-aligned fields has a model
name to refuse instead of a silently wrong answer.

Angles are radians inside and degrees in the public fields (``*_deg``); time in seconds.
Imports numpy, scipy and the calibration package only.

References
----------
Nourmohammadi & Sabet (2022), J. Control 16(3) — the paper's method this improves on.
Alonso & Shuster (2002), "Complete linear attitude-independent magnetometer calibration",
J. Astronautical Sciences 50(4) — the general W + b model (TWOSTEP).
Vasconcelos et al. (2011), "Geometric approach to strapdown magnetometer calibration in sensor
frame", IEEE TAES 47(2) — why the spin test alone leaves W ill-conditioned at small pitch.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares

from calibration.coefficients import AXIS_ALIGNED, FULL, CoefficientSet
from calibration.current import (MIN_CURRENT_EXCITATION_A, ChannelSelection, CurrentChannel, compensated_trial,
                                 nominal_currents_a, select_current_channels)
from calibration.errors import CalibrationError, ParameterError, check_positive, check_range
from calibration.frames import TWO_PI, AttitudeTrig, wrap_pi
from calibration.legs import contiguous_runs
from calibration.reference import TrackReference, reference_along_track, reference_for_trial
from calibration.sphere import sphere_fit
from calibration.swing import SwingFit, surface_running_mask, swing_fit_trial
from calibration.validation import ValidationMetrics

#: Parameter names, in the order of the parameter vector.
PARAMETERS = (
    tuple(f"W{i}{j}" for i in range(3) for j in range(3))
    + ("b_spin_x", "b_spin_y", "b_spin_z", "b_uw_x", "b_uw_y", "b_uw_z",
       "H_site_nT", "Z_site_nT", "gps_delay_s", "current_north_mps", "current_east_mps")
)
_W, _BS, _BU = slice(0, 9), slice(9, 12), slice(12, 15)
_HS, _ZS, _TAU, _CN, _CE = 15, 16, 17, 18, 19

BLOCKS = ("spin_total", "spin_vertical", "underway_total", "underway_vertical", "heading")

#: Floors of the per-block noise estimates, so that a noiseless simulation does not weight one
#: block infinitely [nT] and [rad].
_FIELD_SIGMA_FLOOR_NT = 0.5
_HEADING_SIGMA_FLOOR_RAD = np.radians(0.02)


@dataclass(frozen=True)
class FullFitSettings:
    """Settings of :func:`full_fit`, validated once.

    max_samples_per_block : samples kept per block by stride decimation [-]
    loss : the final stage's loss (scipy.optimize.least_squares): ``"cauchy"`` by default, whose
        influence falls off for gross errors, so that a magnetic transient at every surfacing
        (a pump starting, 8 % of the samples in the test) does not shift bz as ``soft_l1`` lets it
        (tens of sensor units); the first stage always uses the convex ``soft_l1`` to get there
    outlier_sigma : samples of the run whose |H| or vertical residual exceeds this many block
        sigmas are left out of the swing fit that follows (magnetic transients) [-]
    f_scale_sigma : the loss's soft threshold, in each block's own noise sigmas [-]
    gps_delay_s : initial GPS course delay [s]; max_gps_delay_s : its upper bound [s]
    estimate_gps_delay, estimate_current : fit τ and the current (else hold τ and zero current)
    heading_max_turn_rate_deg_s : course turn rate kept in the heading block [deg s⁻¹]; turns
        are what show the delay, the robust loss takes care of their transients
    heading_trim_s : cut from both ends of every surface run [s] (surfacing transients)
    min_speed_mps : GPS speed over ground below which a course is not used [m s⁻¹]
    underway_min_speed_mps : a surface sample slower than this is not "under way" [m s⁻¹]
    attitude_sigma_deg : AHRS roll and pitch noise for the predicted per-sample heading noise
        [deg]; None estimates it from the under-way vertical residual, whose noise is the field
        noise plus ``Hh·σ_att`` (a levelling error tilts the horizontal field into the vertical)
    sector_width_deg : heading sector of the predicted heading sigma [deg]
    max_nfev : function evaluations per stage [-]
    swing_max_condition : as :func:`calibration.swing.swing_fit` [-]
    estimate_currents : estimate the current compensation of every current channel the
        out-and-back run logs (issue 16); False ignores the currents
    min_current_excitation_a : a channel is estimated only if its current varies by at least
        this beyond the per-block constants [A]
    """

    max_samples_per_block: int = 8_000
    loss: str = "cauchy"
    outlier_sigma: float = 5.0
    f_scale_sigma: float = 3.0
    gps_delay_s: float = 2.0
    max_gps_delay_s: float = 10.0
    estimate_gps_delay: bool = True
    estimate_current: bool = True
    heading_max_turn_rate_deg_s: float = 6.0
    heading_trim_s: float = 5.0
    min_speed_mps: float = 0.5
    underway_min_speed_mps: float = 0.5
    attitude_sigma_deg: float | None = None
    sector_width_deg: float = 45.0
    max_nfev: int = 100
    swing_max_condition: float = 30.0
    estimate_currents: bool = True
    min_current_excitation_a: float = MIN_CURRENT_EXCITATION_A

    def __post_init__(self):
        check_positive("min_current_excitation_a", self.min_current_excitation_a)
        if int(self.max_samples_per_block) < 100:
            raise ParameterError(f"max_samples_per_block must be >= 100, got {self.max_samples_per_block!r}")
        if self.loss not in ("soft_l1", "huber", "cauchy", "linear"):
            raise ParameterError(f"loss must be one of soft_l1, huber, cauchy, linear, got {self.loss!r}")
        check_positive("f_scale_sigma", self.f_scale_sigma)
        check_positive("outlier_sigma", self.outlier_sigma)
        check_range("max_gps_delay_s", self.max_gps_delay_s, 0.0, 60.0)
        check_range("gps_delay_s", self.gps_delay_s, 0.0, self.max_gps_delay_s)
        check_positive("heading_max_turn_rate_deg_s", self.heading_max_turn_rate_deg_s)
        check_range("heading_trim_s", self.heading_trim_s, 0.0, 600.0)
        check_range("min_speed_mps", self.min_speed_mps, 0.0, 20.0)
        check_range("underway_min_speed_mps", self.underway_min_speed_mps, 0.0, 20.0)
        if self.attitude_sigma_deg is not None:
            check_range("attitude_sigma_deg", self.attitude_sigma_deg, 0.0, 10.0)
        check_range("sector_width_deg", self.sector_width_deg, 1.0, 180.0)
        if 360.0 % self.sector_width_deg:
            raise ParameterError(f"sector_width_deg must divide 360, got {self.sector_width_deg!r}")
        if int(self.max_nfev) < 5:
            raise ParameterError(f"max_nfev must be >= 5, got {self.max_nfev!r}")


@dataclass(frozen=True)
class BlockStats:
    """Residuals of one data block at the solution, in its own unit ([nT] or [deg]).

    sigma : the robust noise estimate used to normalise the block (1.4826·MAD);
    rms, median_abs : of the residuals; outlier_fraction : share beyond ``f_scale`` (down-
    weighted by the robust loss); correlation : lag-1 autocorrelation of the residuals in time
    order, used to inflate the covariance for correlated samples [-].
    """

    name: str
    unit: str
    n_samples: int
    sigma: float
    rms: float
    median_abs: float
    outlier_fraction: float
    correlation: float

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class FullFit:
    """Result of :func:`full_fit`.

    Attributes
    ----------
    W : 3×3 tuple — ``H = W (raw − b)`` [nT per sensor unit]
    bias : 3 — at-rest (spin-test) hard-iron bias [sensor units]
    underway_bias : 3 — hard-iron bias under way (motors, batteries) [sensor units]; the
        document's ``bias``
    gps_delay_s : GPS course delay [s]
    current_north_mps, current_east_mps : water current, the direction it flows towards [m s⁻¹]
    site_total_nT, site_vertical_nT : the spin site's own field |H| and down component [nT]
    blocks : BlockStats per data block
    covariance : (20, 20) parameter covariance in :data:`PARAMETERS` order, from the Jacobian
        at the solution with the robust weights, scaled by the residual variance and inflated
        for the residuals' serial correlation [parameter units²]
    heading_sigma_by_sector_deg : ((sector_start_deg, sigma_deg), ...) — predicted standard
        deviation of the heading error due to the calibration's own uncertainty, level, at
        each sector's centre heading [deg]
    heading_noise_by_sector_deg : the per-sample heading noise from the magnetometer noise and
        ``attitude_sigma_deg`` at the same attitudes [deg]
    swing : SwingFit after the full model, against the current-corrected course
    converged, status, message, nfev, cost : of scipy's least_squares (last stage)
    reference_ned_nT : IGRF North-East-Down at the run's mid-point, used for the predictions
    """

    W: tuple
    bias: tuple
    underway_bias: tuple
    gps_delay_s: float
    current_north_mps: float
    current_east_mps: float
    site_total_nT: float
    site_vertical_nT: float
    blocks: tuple
    covariance: np.ndarray = field(repr=False)
    heading_sigma_by_sector_deg: tuple = ()
    heading_noise_by_sector_deg: tuple = ()
    swing: SwingFit | None = None
    converged: bool = False
    status: int = 0
    message: str = ""
    nfev: int = 0
    cost: float = float("nan")
    reference_ned_nT: tuple = (float("nan"),) * 3
    attitude_sigma_deg: float = float("nan")
    parameters: tuple = field(default=(), repr=False)
    current_comp: tuple = ()
    current_selection: ChannelSelection | None = None
    parameter_names: tuple = PARAMETERS
    course_through_water: "CourseThroughWater | None" = field(default=None, repr=False, compare=False)

    @property
    def W_matrix(self) -> np.ndarray:
        return np.asarray(self.W, dtype=float)

    @property
    def parameter_sd(self) -> dict:
        """One-sigma uncertainty of every parameter, by name [parameter units]."""
        return dict(zip(self.parameter_names, np.sqrt(np.clip(np.diag(self.covariance), 0.0, None)).tolist()))

    def coefficients(self) -> CoefficientSet:
        """The ``full`` coefficients a vehicle applies under way (docs/coefficient-document.md with ``soft_iron``).

        bias is the under-way bias: a vehicle needs its heading when it navigates, with the
        motors on; ``scale`` is ``diag(W⁻¹)`` so that the document is readable as a whole,
        and its model name is what an axis-aligned-only consumer refuses on.
        """
        w = self.W_matrix
        swing = self.swing.terms if self.swing is not None else None
        return CoefficientSet(
            bias=tuple(float(v) for v in self.underway_bias),
            scale=tuple(float(v) for v in np.diag(np.linalg.inv(w))),
            swing_rad=dict(swing) if swing is not None else {k: 0.0 for k in "ABCDE"},
            model=FULL,
            soft_iron=tuple(tuple(float(v) for v in row) for row in w),
            gps_delay_s=float(self.gps_delay_s),
            current_comp=tuple(self.current_comp),
        )

    def to_dict(self) -> dict:
        """JSON-ready record of the fit for the run record (the covariance as nested lists)."""
        sd = self.parameter_sd
        return {
            "model": FULL,
            "W": [list(r) for r in self.W],
            "bias_at_rest": list(self.bias),
            "bias_underway": list(self.underway_bias),
            "gps_delay_s": self.gps_delay_s,
            "current_north_mps": self.current_north_mps,
            "current_east_mps": self.current_east_mps,
            "site_total_nT": self.site_total_nT,
            "site_vertical_nT": self.site_vertical_nT,
            "blocks": [b.to_dict() for b in self.blocks],
            "parameter_names": list(self.parameter_names),
            "current_comp": [c.to_dict() for c in self.current_comp],
            "current_channels": None if self.current_selection is None else self.current_selection.to_dict(),
            "parameter_sd": sd,
            "covariance": np.asarray(self.covariance).tolist(),
            "heading_sigma_by_sector_deg": [{"sector_start_deg": s, "sigma_deg": v}
                                            for s, v in self.heading_sigma_by_sector_deg],
            "heading_noise_by_sector_deg": [{"sector_start_deg": s, "sigma_deg": v}
                                            for s, v in self.heading_noise_by_sector_deg],
            "swing_fit": None if self.swing is None else self.swing.to_dict(),
            "converged": self.converged, "status": self.status, "message": self.message,
            "nfev": self.nfev, "cost": self.cost,
            "reference_ned_nT": list(self.reference_ned_nT),
            "attitude_sigma_deg": self.attitude_sigma_deg,
            "heading_total_sigma_by_sector_deg": [
                {"sector_start_deg": s, "sigma_deg": float(np.hypot(a, n))}
                for (s, a), (_, n) in zip(self.heading_sigma_by_sector_deg, self.heading_noise_by_sector_deg)],
        }


# --------------------------------------------------------------------------------------------
# Data blocks
# --------------------------------------------------------------------------------------------

def _stride(mask: np.ndarray, limit: int) -> np.ndarray:
    """Indices of ``mask``, stride-decimated to at most ``limit``."""
    idx = np.flatnonzero(mask)
    if idx.size > limit:
        idx = idx[:: int(np.ceil(idx.size / limit))]
    return idx


@dataclass(frozen=True, eq=False)
class _Attitude:
    """Rows of the levelling matrix L = C2ᵀ C3ᵀ (eq. 23) for each sample, shape (n, 3) each."""

    l1: np.ndarray
    l2: np.ndarray
    l3: np.ndarray

    @classmethod
    def from_deg(cls, roll_deg, pitch_deg) -> "_Attitude":
        a = AttitudeTrig.of_deg(roll_deg, pitch_deg)
        cph, sph, cth, sth = a.cos_roll, a.sin_roll, a.cos_pitch, a.sin_pitch
        # The rows of C2ᵀ(θ)·C3ᵀ(φ), as in frames.level_field_trig (eq. 7-8, 23).
        l1 = np.column_stack([cth, sth * sph, sth * cph])
        l2 = np.column_stack([np.zeros_like(cph), cph, -sph])
        l3 = np.column_stack([-sth, cth * sph, cth * cph])
        return cls(l1, l2, l3)


@dataclass(frozen=True, eq=False)
class _Data:
    spin_raw: np.ndarray
    spin_att: _Attitude
    spin_t: np.ndarray
    uw_raw: np.ndarray
    uw_att: _Attitude
    uw_t: np.ndarray
    uw_total: np.ndarray
    uw_down: np.ndarray
    hd_raw: np.ndarray
    hd_att: _Attitude
    hd_t: np.ndarray
    hd_decl: np.ndarray
    # GPS velocity over ground on its own valid samples, for interpolation at t + τ.
    gps_t: np.ndarray
    gps_vn: np.ndarray
    gps_ve: np.ndarray
    gps_valid_t: np.ndarray  # 1.0 where the course is valid, on the trial's time base
    run_t: np.ndarray
    # Currents minus their nominal values, (n, K) per block [A] (issue 16); K = 0 without channels.
    spin_cur: np.ndarray = None
    uw_cur: np.ndarray = None
    hd_cur: np.ndarray = None


def _underway_mask(trial, min_speed: float) -> np.ndarray:
    """Samples of the run under way: submerged (speed unknown) or with GPS speed ≥ ``min_speed``.

    Before the first and after the last sample with a GPS speed above it the vehicle may be
    at rest at the surface, so those ends are left out.
    """
    sog = trial.gps_speed_mps
    fast = np.isfinite(sog) & (sog >= min_speed)
    if not fast.any():
        raise CalibrationError("the out-and-back run never reaches the under-way speed "
                               f"{min_speed} m/s over ground: the under-way bias cannot be fitted")
    ok = ~(np.isfinite(sog) & (sog < min_speed))
    first, last = np.flatnonzero(fast)[[0, -1]]
    ok[:first] = False
    ok[last + 1:] = False
    return ok


def _heading_mask(trial, s: FullFitSettings) -> np.ndarray:
    t = trial.time_s
    # Course outliers stay in (the robust loss weighs them down): dropping them would split the
    # runs that are trimmed below.
    ok = surface_running_mask(trial, min_speed_mps=s.min_speed_mps,
                              max_turn_rate_deg_s=s.heading_max_turn_rate_deg_s, trim_s=0.0,
                              max_course_outlier_deg=np.inf)
    # Trim the ends of every run by the transient allowance plus the largest delay, so that
    # course at t + τ is always inside the run.
    trim = s.heading_trim_s + s.max_gps_delay_s
    out = np.zeros_like(ok)
    for start, stop in contiguous_runs(ok):
        lo, hi = np.searchsorted(t, [t[start] + s.heading_trim_s, t[stop - 1] - trim])
        if hi > lo:
            out[lo:hi] = True
    return out


def _block_masks(spin, run, s: FullFitSettings, channels=()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The samples of the spin, under-way and heading blocks, before decimation."""
    spin_ok = np.all(np.isfinite(spin.mag), axis=1) & np.isfinite(spin.roll_deg) & np.isfinite(spin.pitch_deg)
    run_ok = np.all(np.isfinite(run.mag), axis=1) & np.isfinite(run.roll_deg) & np.isfinite(run.pitch_deg)
    for name in channels:
        run_ok &= np.isfinite(run.currents[name])
        if name in spin.currents:
            spin_ok &= np.isfinite(spin.currents[name])
    return spin_ok, _underway_mask(run, s.underway_min_speed_mps) & run_ok, _heading_mask(run, s) & run_ok


def _currents_matrix(trial, idx, channels, nominal: dict) -> np.ndarray:
    """(len(idx), K) currents minus nominal [A]; a channel the trial does not log is constant
    there (0 after the subtraction: that block's own bias absorbs it)."""
    out = np.zeros((idx.size, len(channels)))
    for k, name in enumerate(channels):
        if name in trial.currents:
            out[:, k] = np.asarray(trial.currents[name], dtype=float)[idx] - nominal[name]
    return out


@dataclass(frozen=True, eq=False)
class _GpsVelocity:
    """The run's GPS velocity over ground on its valid samples (for interpolation at t + τ)."""

    t: np.ndarray
    north_mps: np.ndarray
    east_mps: np.ndarray
    valid: np.ndarray  # 1.0 where the course is valid, on the run's time base

    @classmethod
    def of(cls, run) -> "_GpsVelocity":
        valid = run.gps_valid & np.isfinite(run.gps_course_deg) & np.isfinite(run.gps_speed_mps)
        cog = np.radians(run.gps_course_deg[valid])
        sog = run.gps_speed_mps[valid]
        return cls(run.time_s[valid], sog * np.cos(cog), sog * np.sin(cog), valid.astype(float))


def _prepare(spin, run, track: TrackReference, masks, limit: int, channels=(), nominal=None,
             gps: _GpsVelocity | None = None) -> _Data:
    """The blocks' samples, decimated to ``limit`` each; ``gps`` the run's velocity when the
    caller has it (both stages of the fit share one: a few passes over every sample)."""
    spin_ok, uw_ok, hd_ok = masks
    i_s = _stride(spin_ok, limit)
    if i_s.size < 50:
        raise CalibrationError(f"the spin test has only {i_s.size} usable samples; the full fit needs at least 50")
    i_u = _stride(uw_ok, limit)
    if i_u.size < 50:
        raise CalibrationError(f"the out-and-back run has only {i_u.size} usable samples under way; "
                               "the full fit needs at least 50")
    i_h = _stride(hd_ok, limit)
    if i_h.size < 50:
        raise CalibrationError(
            f"the out-and-back run has only {i_h.size} samples of steady surface running with a GPS course; "
            "the full fit needs at least 50 to fix the heading (surface on several headings)")
    gps = gps or _GpsVelocity.of(run)
    return _Data(
        spin_raw=spin.mag[i_s], spin_att=_Attitude.from_deg(spin.roll_deg[i_s], spin.pitch_deg[i_s]),
        spin_t=spin.time_s[i_s],
        uw_raw=run.mag[i_u], uw_att=_Attitude.from_deg(run.roll_deg[i_u], run.pitch_deg[i_u]), uw_t=run.time_s[i_u],
        uw_total=track.total_nT[i_u], uw_down=track.down_nT[i_u],
        hd_raw=run.mag[i_h], hd_att=_Attitude.from_deg(run.roll_deg[i_h], run.pitch_deg[i_h]), hd_t=run.time_s[i_h],
        hd_decl=track.declination_rad[i_h],
        gps_t=gps.t, gps_vn=gps.north_mps, gps_ve=gps.east_mps, gps_valid_t=gps.valid, run_t=run.time_s,
        spin_cur=_currents_matrix(spin, i_s, channels, nominal or {}),
        uw_cur=_currents_matrix(run, i_u, channels, nominal or {}),
        hd_cur=_currents_matrix(run, i_h, channels, nominal or {}),
    )


# --------------------------------------------------------------------------------------------
# Residuals and their Jacobian
# --------------------------------------------------------------------------------------------

def _field_rows(raw, att: _Attitude, w, b):
    """|H|, vertical and their gradients for one block; H = W (raw − b)."""
    d = raw - b
    h = d @ w.T
    norm = np.linalg.norm(h, axis=1)
    u = h / norm[:, None]
    vert = np.einsum("ij,ij->i", att.l3, h)
    # ∂|H|/∂W_ij = u_i d_j, ∂|H|/∂b = −uᵀW; the vertical likewise with l3 for u.
    j_tot_w = (u[:, :, None] * d[:, None, :]).reshape(-1, 9)
    j_tot_b = -(u @ w)
    j_ver_w = (att.l3[:, :, None] * d[:, None, :]).reshape(-1, 9)
    j_ver_b = -(att.l3 @ w)
    return norm, vert, j_tot_w, j_tot_b, j_ver_w, j_ver_b


def _heading_rows(raw, att: _Attitude, w, b):
    """ψ_mag (eq. 7-8) and its gradient with respect to W and b."""
    d = raw - b
    h = d @ w.T
    lx = np.einsum("ij,ij->i", att.l1, h)
    ly = np.einsum("ij,ij->i", att.l2, h)
    psi = np.arctan2(-ly, lx)  # (eq. 8)
    r2 = lx * lx + ly * ly
    g = (ly[:, None] * att.l1 - lx[:, None] * att.l2) / r2[:, None]  # ∂ψ/∂H
    return psi, (g[:, :, None] * d[:, None, :]).reshape(-1, 9), -(g @ w)


def _gps_at(data: _Data, t):
    """GPS velocity over ground interpolated at times ``t`` and its time derivative."""
    vn = np.interp(t, data.gps_t, data.gps_vn)
    ve = np.interp(t, data.gps_t, data.gps_ve)
    eps = 0.05  # [s] central difference of the piecewise-linear interpolant for ∂/∂τ
    dvn = (np.interp(t + eps, data.gps_t, data.gps_vn) - np.interp(t - eps, data.gps_t, data.gps_vn)) / (2 * eps)
    dve = (np.interp(t + eps, data.gps_t, data.gps_ve) - np.interp(t - eps, data.gps_t, data.gps_ve)) / (2 * eps)
    return vn, ve, dvn, dve


class _Problem:
    """The normalised residual vector, its Jacobian and the block layout."""

    def __init__(self, data: _Data, sigmas: np.ndarray, settings: FullFitSettings):
        self.data = data
        self.sigmas = np.asarray(sigmas, dtype=float)
        self.s = settings
        n_s, n_u, n_h = data.spin_raw.shape[0], data.uw_raw.shape[0], data.hd_raw.shape[0]
        sizes = (n_s, n_s, n_u, n_u, n_h)
        edges = np.concatenate([[0], np.cumsum(sizes)])
        self.slices = tuple(slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]))
        self.m = int(edges[-1])
        self.n_cur = int(data.spin_cur.shape[1]) if data.spin_cur is not None else 0
        self.n_par = len(PARAMETERS) + 3 * self.n_cur
        self.free = np.ones(self.n_par, dtype=bool)
        if not settings.estimate_gps_delay:
            self.free[_TAU] = False
        if not settings.estimate_current:
            self.free[[_CN, _CE]] = False

    def raw_residuals(self, p):
        """Residuals in their own units ([nT], [rad]) and the full Jacobian."""
        d = self.data
        w = p[_W].reshape(3, 3)
        res = np.empty(self.m)
        jac = np.zeros((self.m, self.n_par))
        sl = self.slices
        k = self.n_cur
        c = p[len(PARAMETERS):].reshape(k, 3)
        cs = slice(len(PARAMETERS), self.n_par)

        def comp(raw, cur):
            return raw - cur @ c if k else raw  # (comp. 1)

        def dcur(jb, cur):
            # d = raw − b − Σ cₖ Iₖ: ∂/∂c_kj = I_k · ∂/∂b_j
            return (cur[:, :, None] * jb[:, None, :]).reshape(-1, 3 * k)

        tot, ver, jtw, jtb, jvw, jvb = _field_rows(comp(d.spin_raw, d.spin_cur), d.spin_att, w, p[_BS])
        res[sl[0]] = tot - p[_HS]
        jac[sl[0], _W], jac[sl[0], _BS], jac[sl[0], _HS] = jtw, jtb, -1.0
        res[sl[1]] = ver - p[_ZS]
        jac[sl[1], _W], jac[sl[1], _BS], jac[sl[1], _ZS] = jvw, jvb, -1.0
        if k:
            jac[sl[0], cs], jac[sl[1], cs] = dcur(jtb, d.spin_cur), dcur(jvb, d.spin_cur)
        tot, ver, jtw, jtb, jvw, jvb = _field_rows(comp(d.uw_raw, d.uw_cur), d.uw_att, w, p[_BU])
        res[sl[2]] = tot - d.uw_total
        jac[sl[2], _W], jac[sl[2], _BU] = jtw, jtb
        res[sl[3]] = ver - d.uw_down
        jac[sl[3], _W], jac[sl[3], _BU] = jvw, jvb
        if k:
            jac[sl[2], cs], jac[sl[3], cs] = dcur(jtb, d.uw_cur), dcur(jvb, d.uw_cur)
        psi, jpw, jpb = _heading_rows(comp(d.hd_raw, d.hd_cur), d.hd_att, w, p[_BU])
        if k:
            jac[sl[4], cs] = -dcur(jpb, d.hd_cur)
        vn, ve, dvn, dve = _gps_at(d, d.hd_t + p[_TAU])
        n_tw, e_tw = vn - p[_CN], ve - p[_CE]  # through-water velocity = over ground − current
        q2 = n_tw * n_tw + e_tw * e_tw
        psi_tw = np.arctan2(e_tw, n_tw)
        res[sl[4]] = wrap_pi(psi_tw - psi - d.hd_decl)
        jac[sl[4], _W], jac[sl[4], _BU] = -jpw, -jpb
        # d atan2(E, N) = (N dE − E dN) / (N² + E²)
        jac[sl[4], _TAU] = (n_tw * dve - e_tw * dvn) / q2
        jac[sl[4], _CN] = e_tw / q2
        jac[sl[4], _CE] = -n_tw / q2
        return res, jac

    def row_sigma(self):
        out = np.empty(self.m)
        for k, s in enumerate(self.slices):
            out[s] = self.sigmas[k]
        return out

    def fun(self, x, p_fixed):
        p = self.expand(x, p_fixed)
        res, _ = self.raw_residuals(p)
        return res / self.row_sigma()

    def jac(self, x, p_fixed):
        p = self.expand(x, p_fixed)
        _, jac = self.raw_residuals(p)
        return (jac / self.row_sigma()[:, None])[:, self.free]

    def expand(self, x, p_fixed):
        p = np.array(p_fixed, dtype=float)
        p[self.free] = x
        return p


def _robust_sigma(r: np.ndarray, floor: float) -> float:
    med = np.median(r)
    return float(max(1.4826 * np.median(np.abs(r - med)), floor))


def _lag1(r: np.ndarray) -> float:
    if r.size < 3:
        return 0.0
    a = r - r.mean()
    den = float(a @ a)
    return float(np.clip((a[1:] @ a[:-1]) / den, 0.0, 0.99)) if den > 0 else 0.0


# --------------------------------------------------------------------------------------------
# Initial values
# --------------------------------------------------------------------------------------------

def _initial(spin, initial: CoefficientSet | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """W, bias at rest, bias under way to start from: given coefficients, else the sphere fit."""
    if initial is not None:
        w = (np.asarray(initial.soft_iron, dtype=float) if initial.model == FULL
             else np.diag(1.0 / np.asarray(initial.scale, dtype=float)))
        b = np.asarray(initial.bias, dtype=float)
        return w, b.copy(), b.copy()

    ref = reference_for_trial(spin)
    fit = sphere_fit(spin.mag, ref.total_nT)
    b = np.asarray(fit.bias, dtype=float)
    return np.diag(1.0 / np.asarray(fit.scale, dtype=float)), b.copy(), b.copy()


# --------------------------------------------------------------------------------------------
# The fit
# --------------------------------------------------------------------------------------------

def full_fit(spin, out_and_back, *, initial: CoefficientSet | None = None,
             settings: FullFitSettings | None = None, track: TrackReference | None = None,
             initial_spin_bias=None, attitude: AttitudeTrig | None = None) -> FullFit:
    """Fit the ``full`` model ``H = W (raw − b)`` jointly on the spin test and the out-and-back run.

    Parameters
    ----------
    spin : TrialData — the calibration spin test (at rest; the at-rest bias and the site field)
    out_and_back : TrialData — the out-and-back run with its surface swing (under-way bias, the
        IGRF reference, GPS course, delay and current)
    initial : CoefficientSet, optional — where to start (the paper's back-stepping result is a
        good start); default: the sphere fit of the spin test (docs/method.md §4)
    settings : FullFitSettings
    track : TrackReference, optional — the IGRF along the run, if the caller has it already
    initial_spin_bias : 3 floats, optional — start of the at-rest bias when ``initial`` is the
        under-way result (the paper's sphere-fit bias) [sensor units]
    attitude : AttitudeTrig, optional — the run's roll and pitch trigonometry (eq. 23), if the
        caller has it (the swing after the fit levels the run's course samples with it)

    Returns
    -------
    FullFit; ``.coefficients()`` gives the CoefficientSet of the document.

    Notes
    -----
    Stages: the block sigmas are first taken from the residuals at the initial values, the
    problem solved with the convex ``soft_l1`` loss on a quarter of the samples, the sigmas
    re-estimated (1.4826·MAD) from its residuals and the problem solved again from there on
    all of them with ``settings.loss``; once more if the sigmas then still move by > 10 %. The covariance is ``s² (Jᵀ R J)⁻¹`` with R the robust
    loss' weights, s² the weighted residual variance, and every block's rows scaled by
    ``(1 − ρ)/(1 + ρ)`` (ρ its lag-1 residual correlation: correlated samples carry less
    information than their number says).

    Raises
    ------
    CalibrationError when the trials cannot support the fit.
    """
    s = settings or FullFitSettings()
    if track is None:
        track = reference_along_track(out_and_back.time_s, out_and_back.lat_deg, out_and_back.lon_deg)
    selection, channels, nominal = _current_channels(spin, out_and_back, s)
    masks = _block_masks(spin, out_and_back, s, channels)
    gps = _GpsVelocity.of(out_and_back)
    data = _prepare(spin, out_and_back, track, masks, int(s.max_samples_per_block), channels, nominal, gps)
    # The first stage only has to get near the solution and the block sigmas: a quarter of the data.
    coarse = _prepare(spin, out_and_back, track, masks, max(int(s.max_samples_per_block) // 4, 500), channels,
                      nominal, gps)
    w0, bs0, bu0 = _initial(spin, initial)
    if initial_spin_bias is not None:
        bs0 = np.asarray(initial_spin_bias, dtype=float)
    ref_spin = reference_for_trial(spin)
    names = PARAMETERS + tuple(f"c_{n}_{axis}" for n in channels for axis in "xyz")
    p = np.zeros(len(names))
    p[_W], p[_BS], p[_BU] = w0.ravel(), bs0, bu0
    p[_HS], p[_ZS] = ref_spin.total_nT, ref_spin.down_nT
    p[_TAU] = s.gps_delay_s
    # Start the site field from the data: the mean of the calibrated spin magnitude and vertical.
    tot, ver, *_ = _field_rows(data.spin_raw, data.spin_att, w0, bs0)
    p[_HS], p[_ZS] = float(np.median(tot)), float(np.median(ver))

    floors = np.array([_FIELD_SIGMA_FLOOR_NT] * 4 + [_HEADING_SIGMA_FLOOR_RAD])
    sigmas = None
    result = None
    lower = np.full(len(names), -np.inf)
    upper = np.full(len(names), np.inf)
    lower[_TAU], upper[_TAU] = 0.0, s.max_gps_delay_s
    lower[[_CN, _CE]], upper[[_CN, _CE]] = -3.0, 3.0
    stages = [(coarse, "soft_l1" if s.loss != "linear" else "linear"), (data, s.loss), (data, s.loss)]
    for k, (stage_data, loss) in enumerate(stages):
        probe = _Problem(stage_data, np.ones(5), s)
        res, _ = probe.raw_residuals(p)
        new_sigmas = np.array([_robust_sigma(res[sl], f) for sl, f in zip(probe.slices, floors)])
        # The third stage only if the sigmas moved (a poor first stage inflates them).
        if k == 2 and np.all(np.abs(new_sigmas / sigmas - 1.0) < 0.1):
            break
        sigmas = new_sigmas
        problem = _Problem(stage_data, sigmas, s)
        x0 = np.clip(p[problem.free], lower[problem.free] + 1e-9, upper[problem.free] - 1e-9)
        result = least_squares(problem.fun, x0, jac=problem.jac, args=(p,), loss=loss, f_scale=s.f_scale_sigma,
                               x_scale="jac", bounds=(lower[problem.free], upper[problem.free]),
                               method="trf", max_nfev=int(s.max_nfev), xtol=1e-10, ftol=1e-10, gtol=1e-10)
        p = problem.expand(result.x, p)

    res, jac_raw = problem.raw_residuals(p)
    z = res / problem.row_sigma()
    blocks, cov = _stats_and_covariance(problem, res, z, jac_raw, s)
    w = p[_W].reshape(3, 3)
    if not np.all(np.isfinite(w)) or abs(np.linalg.det(w)) < 1e-12:
        raise CalibrationError("the full fit gave a singular W; the trials do not determine the model")
    mid = np.flatnonzero(np.isfinite(out_and_back.time_s))
    ref_ned = _run_reference(track, mid[mid.size // 2])
    att_sigma = s.attitude_sigma_deg
    if att_sigma is None:
        hh = float(np.hypot(ref_ned[0], ref_ned[1]))
        att_sigma = float(np.degrees(np.sqrt(max(blocks[3].sigma ** 2 - blocks[2].sigma ** 2, 0.0)) / hh))
    n0 = len(PARAMETERS)
    heading_idx = _vehicle_idx() + list(range(n0, n0 + 3 * len(channels)))
    sig_sector, noise_sector = heading_sigma_by_sector(
        w, p[_BU], cov[np.ix_(heading_idx, heading_idx)], ref_ned,
        field_noise_nT=blocks[2].sigma, attitude_sigma_deg=att_sigma, sector_width_deg=s.sector_width_deg,
        current_moments_a=_current_moments_a(out_and_back, channels, nominal, s) if channels else None)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    comp = tuple(CurrentChannel(name, tuple(float(v) for v in p[n0 + 3 * k: n0 + 3 * k + 3]), float(nominal[name]),
                                tuple(float(v) for v in sd[n0 + 3 * k: n0 + 3 * k + 3]))
                 for k, name in enumerate(channels))
    corrected = current_corrected_course(compensated_trial(out_and_back, comp), float(p[_CN]), float(p[_CE]))
    swing = _swing_after(corrected, track, w, p[_BU], float(p[_TAU]), blocks[2].sigma, blocks[3].sigma,
                         np.radians(blocks[4].sigma), s, attitude)
    return FullFit(
        W=tuple(tuple(float(v) for v in row) for row in w), bias=tuple(float(v) for v in p[_BS]),
        underway_bias=tuple(float(v) for v in p[_BU]), gps_delay_s=float(p[_TAU]),
        current_north_mps=float(p[_CN]), current_east_mps=float(p[_CE]),
        site_total_nT=float(p[_HS]), site_vertical_nT=float(p[_ZS]), blocks=tuple(blocks), covariance=cov,
        heading_sigma_by_sector_deg=sig_sector, heading_noise_by_sector_deg=noise_sector, swing=swing,
        converged=bool(result.status > 0), status=int(result.status), message=str(result.message),
        nfev=int(result.nfev), cost=float(result.cost), reference_ned_nT=tuple(float(v) for v in ref_ned),
        attitude_sigma_deg=float(att_sigma), parameters=tuple(float(v) for v in p), current_comp=comp,
        current_selection=selection, parameter_names=names,
        course_through_water=CourseThroughWater(weakref.ref(out_and_back), corrected.gps_course_deg))


def _current_channels(spin, run, s: FullFitSettings):
    """The channels to estimate, the selection record and their nominal currents (issue 16).

    Candidates are the run's current channels. The excitation is measured over the spin test
    and the run under way with one constant per trial regressed out (the at-rest and the
    under-way bias absorb those); a channel the spin test does not log counts as constant there.
    """
    only_spin = tuple((n, "logged on the spin test only: the out-and-back run does not log it, so the under-way "
                          "field cannot be compensated") for n in spin.currents if n not in run.currents)
    if not s.estimate_currents or not (run.currents or only_spin):
        return None, (), {}
    if not run.currents:
        return ChannelSelection((), only_spin, {}, {}), (), {}
    uw = _underway_mask(run, s.underway_min_speed_mps)
    pooled, groups = {}, np.concatenate([np.zeros(spin.n_samples), np.ones(int(uw.sum()))])
    for name in run.currents:
        at_rest = np.asarray(spin.currents[name], dtype=float) if name in spin.currents else np.zeros(spin.n_samples)
        pooled[name] = np.concatenate([at_rest, np.asarray(run.currents[name], dtype=float)[uw]])
    selection = select_current_channels(pooled, min_excitation_a=s.min_current_excitation_a, groups=groups)
    if only_spin:
        selection = replace(selection, left_out=selection.left_out + only_spin)
    channels = selection.estimated
    return selection, channels, nominal_currents_a(run, channels, uw)


def _current_moments_a(run, channels, nominal: dict, s: FullFitSettings) -> tuple[np.ndarray, np.ndarray]:
    """Mean (K,) [A] and second moment (K, K) [A²] of the currents minus their nominal values
    over the run under way: what the predicted heading σ averages the current terms over."""
    uw = _underway_mask(run, s.underway_min_speed_mps)
    d = np.column_stack([np.asarray(run.currents[n], dtype=float)[uw] - nominal[n] for n in channels])
    d = d[np.all(np.isfinite(d), axis=1)]
    if d.shape[0] == 0:
        return np.zeros(len(channels)), np.zeros((len(channels), len(channels)))
    return d.mean(axis=0), d.T @ d / d.shape[0]


def _run_reference(track: TrackReference, i: int) -> np.ndarray:
    return np.array([track.north_nT[i], track.east_nT[i], track.down_nT[i]], dtype=float)


def _vehicle_idx() -> list[int]:
    """The parameters a vehicle's heading depends on: W and the under-way bias."""
    return list(range(9)) + [12, 13, 14]


def _stats_and_covariance(problem: _Problem, res, z, jac_raw, s: FullFitSettings):
    """Per-block residual statistics and the robust, correlation-inflated covariance."""
    zz = (z / s.f_scale_sigma) ** 2
    if s.loss == "soft_l1":
        weight = 1.0 / np.sqrt(1.0 + zz)
    elif s.loss == "huber":
        weight = np.where(zz <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(zz, 1e-300)))
    elif s.loss == "cauchy":
        weight = 1.0 / (1.0 + zz)
    else:
        weight = np.ones_like(zz)
    blocks = []
    row_scale = np.empty(problem.m)
    times = (problem.data.spin_t, problem.data.spin_t, problem.data.uw_t, problem.data.uw_t, problem.data.hd_t)
    for k, (name, sl) in enumerate(zip(BLOCKS, problem.slices)):
        r = res[sl]
        rho = _lag1(r[np.argsort(times[k], kind="stable")])
        row_scale[sl] = np.sqrt((1.0 - rho) / (1.0 + rho)) / problem.sigmas[k]
        unit, conv = ("deg", np.degrees(1.0)) if name == "heading" else ("nT", 1.0)
        blocks.append(BlockStats(
            name=name, unit=unit, n_samples=int(r.size), sigma=float(problem.sigmas[k] * conv),
            rms=float(np.sqrt(np.mean(r ** 2)) * conv), median_abs=float(np.median(np.abs(r)) * conv),
            outlier_fraction=float(np.mean(np.abs(z[sl]) > s.f_scale_sigma)), correlation=rho))
    free = problem.free
    j = jac_raw[:, free] * (row_scale * np.sqrt(weight))[:, None]
    dof = max(problem.m - int(free.sum()), 1)
    s2 = float(np.sum(weight * z * z) / dof)
    # Scale columns before the pseudo-inverse: W is ~10, biases ~10³, the delay ~1.
    col = np.linalg.norm(j, axis=0)
    col[col == 0] = 1.0
    jn = j / col
    cov_free = np.linalg.pinv(jn.T @ jn, rcond=1e-12, hermitian=True) / np.outer(col, col) * s2
    cov = np.zeros((problem.n_par, problem.n_par))
    cov[np.ix_(free, free)] = 0.5 * (cov_free + cov_free.T)
    return blocks, cov


# --------------------------------------------------------------------------------------------
# Uncertainty of the heading
# --------------------------------------------------------------------------------------------

def _heading_level(w, b, raw):
    h = (raw - b) @ w.T
    return np.arctan2(-h[..., 1], h[..., 0])


def heading_sigma_by_sector(w, underway_bias, covariance, reference_ned_nT, *, field_noise_nT: float = 0.0,
                            attitude_sigma_deg: float = 0.0, sector_width_deg: float = 45.0,
                            axis_aligned: bool = False, current_moments_a=None):
    """Predicted heading standard deviation by heading sector, level, at each sector's centre.

    The heading ψ_mag(p) of the reading the true field would give at heading ψ_c, level, is
    differentiated numerically with respect to the vehicle's parameters p (W and the under-way
    bias, or for ``axis_aligned`` the bias and the scale), and ``σ² = gᵀ Σ g``.

    With thruster-current terms (issue 16) the compensated reading is ``raw − b − Σₖ mₖ ΔIₖ``
    (ΔIₖ the current minus its nominal value), so ``∂ψ/∂mₖ = ΔIₖ ∂ψ/∂b`` and the gradient is
    ``g(ΔI) = g₀ + G ΔI``; σ² is its expectation over the currents the vehicle runs at:
    ``g₀ᵀΣg₀ + 2 g₀ᵀΣGμ + tr(GᵀΣG M)`` with μ and M the mean and second moment of ΔI.

    Parameters
    ----------
    w : 3×3 [nT per sensor unit] (for ``axis_aligned``: diag(1/scale))
    underway_bias : 3 [sensor units]
    covariance : (12, 12) over [W row-major, b] — or (6, 6) over [b, scale] for ``axis_aligned``;
        with K current channels (12 + 3K) over [W, b, m₁ … m_K] [sensor units per A]
    reference_ned_nT : 3 — the field North-East-Down [nT]
    field_noise_nT : per-sample magnetometer noise [nT]; attitude_sigma_deg : AHRS roll/pitch
        noise [deg] — give them for the per-sample noise part
    sector_width_deg : [deg]
    current_moments_a : None, or (mean (K,) [A], second moment (K, K) [A²]) of ΔI — over the
        run under way, for the full model's current channels

    Returns
    -------
    (calibration, noise): two tuples of (sector_start_deg, sigma_deg).

    Notes
    -----
    At level attitude a roll error dφ and a pitch error dθ turn the heading by
    ``tan δ (dφ cos ψ − dθ sin ψ)`` (δ the dip), and a field noise σ_H by ``σ_H / Hh``.
    """
    w = np.asarray(w, dtype=float)
    b = np.asarray(underway_bias, dtype=float)
    ref = np.asarray(reference_ned_nT, dtype=float)
    cov = np.asarray(covariance, dtype=float)
    hh = float(np.hypot(ref[0], ref[1]))
    tan_dip = float(ref[2] / hh)
    decl = float(np.arctan2(ref[1], ref[0]))
    w_inv = np.linalg.inv(w)
    out_cal, out_noise = [], []
    n_sec = int(round(360.0 / sector_width_deg))
    sig_att = np.radians(attitude_sigma_deg)
    for k in range(n_sec):
        psi_true = np.radians((k + 0.5) * sector_width_deg)
        psi_mag = psi_true - decl
        c, sn = np.cos(psi_mag), np.sin(psi_mag)
        # The body field, level, at magnetic heading ψ_mag (eq. 2-3 with the magnetic frame).
        h_b = np.array([c * hh, -sn * hh, ref[2]])
        raw = w_inv @ h_b + b
        if axis_aligned:
            p0 = np.concatenate([b, 1.0 / np.diag(w)])

            def f(p):
                return _heading_level(np.diag(1.0 / p[3:]), p[:3], raw)
        else:
            p0 = np.concatenate([w.ravel(), b])

            def f(p):
                return _heading_level(p[:9].reshape(3, 3), p[9:], raw)
        g = np.empty(p0.size)
        for i in range(p0.size):
            step = 1e-6 * max(abs(p0[i]), 1e-3)
            dp = np.zeros(p0.size)
            dp[i] = step
            g[i] = wrap_pi(f(p0 + dp) - f(p0 - dp)) / (2 * step)
        if current_moments_a is None:
            var = float(g @ cov @ g)
        else:
            var = _variance_with_currents(g, cov, current_moments_a)
        # Equal roll and pitch noise: tan²δ (σφ² cos²ψ + σθ² sin²ψ) = tan²δ σ² at any heading.
        noise = np.sqrt((tan_dip * sig_att) ** 2 + (field_noise_nT / hh) ** 2)
        out_cal.append((k * sector_width_deg, float(np.degrees(np.sqrt(max(var, 0.0))))))
        out_noise.append((k * sector_width_deg, float(np.degrees(noise))))
    return tuple(out_cal), tuple(out_noise)


def _variance_with_currents(g_vehicle: np.ndarray, covariance: np.ndarray, current_moments_a) -> float:
    """E[g(ΔI)ᵀ Σ g(ΔI)] [rad²] for ``g(ΔI) = g₀ + G ΔI`` (see :func:`heading_sigma_by_sector`).

    g_vehicle : (12,) gradient over [W, b] [rad per unit]; covariance : (12 + 3K, 12 + 3K)
    over [W, b, m₁ … m_K]; current_moments_a : (μ (K,) [A], M (K, K) [A²]).
    """
    mean_a, second_a2 = (np.asarray(v, dtype=float) for v in current_moments_a)
    k = mean_a.size
    cov = np.asarray(covariance, dtype=float)
    if cov.shape != (12 + 3 * k, 12 + 3 * k):
        raise ValueError(f"covariance must be {12 + 3 * k}×{12 + 3 * k} for {k} current channel(s), got {cov.shape}")
    g0 = np.concatenate([g_vehicle, np.zeros(3 * k)])
    big_g = np.zeros((12 + 3 * k, k))
    for j in range(k):  # ∂ψ/∂m_j = ΔI_j ∂ψ/∂b: the compensated reading is raw − b − Σ m ΔI
        big_g[12 + 3 * j: 15 + 3 * j, j] = g_vehicle[9:12]
    return float(g0 @ cov @ g0 + 2.0 * g0 @ cov @ big_g @ mean_a + np.trace(big_g.T @ cov @ big_g @ second_a2))


# --------------------------------------------------------------------------------------------
# Swing after the full model
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class CourseThroughWater:
    """The out-and-back run's GPS course corrected for the current the fit estimated, kept by
    :class:`FullFit` so that validating on that very run does not correct it again (a pass over
    every sample). ``run`` is a weak reference to the run given to :func:`full_fit`."""

    run: weakref.ref
    course_deg: np.ndarray

    def trial_for(self, trial):
        """``trial`` with the corrected course when it is that run, else None."""
        return replace(trial, gps_course_deg=self.course_deg) if self.run() is trial else None


def current_corrected_course(trial, current_north_mps: float, current_east_mps: float):
    """The trial with its GPS course replaced by the direction of the velocity through the water.

    ``v_tw = v_og − c`` with ``v_og = sog·[cos cog, sin cog]``: without sideslip this is the
    heading, so the swing fit sees no false current-induced deviation. Speed is kept.
    """
    has = np.isfinite(trial.gps_course_deg) & np.isfinite(trial.gps_speed_mps)  # a course to correct
    cog = np.radians(trial.gps_course_deg[has])
    sog = trial.gps_speed_mps[has]
    vn = sog * np.cos(cog) - current_north_mps
    ve = sog * np.sin(cog) - current_east_mps
    course = np.array(trial.gps_course_deg, dtype=float)
    course[has] = np.degrees(np.mod(np.arctan2(ve, vn), TWO_PI))
    return replace(trial, gps_course_deg=course)


def _swing_after(corrected, track, w, b, delay, sigma_total, sigma_vertical, sigma_heading,
                 s: FullFitSettings, attitude: AttitudeTrig | None = None) -> SwingFit:
    """The swing fit (eq. 19-20) with the full coefficients on the run ``corrected`` for the
    current (:func:`current_corrected_course`), against its course through the water.

    What the full model flags is kept out of it: samples whose calibrated |H| or vertical is
    off the IGRF by more than ``outlier_sigma`` block sigmas are magnetic transients (their
    heading is NaN), and GPS fixes whose corrected course is off the model's heading (at
    ``t − τ``) by more than ``outlier_sigma`` heading sigmas are dropped from the trial — left
    in, a single bad fix breaks the swing module's straight-running runs and its 5 s trims.
    """
    trial = corrected
    t = trial.time_s
    course = np.radians(corrected.gps_course_deg)
    has = np.flatnonzero(corrected.gps_valid & np.isfinite(course))
    # The heading is needed where there is a course, and at t − τ of every course sample.
    back = np.searchsorted(t, t[has] - delay)
    needed = np.zeros(t.size, dtype=bool)  # a mask, not np.unique: the same sorted indices in one pass
    needed[has] = True
    needed[np.clip(back - 1, 0, t.size - 1)] = True
    needed[np.clip(back, 0, t.size - 1)] = True
    need = np.flatnonzero(needed)
    ok = np.all(np.isfinite(trial.mag[need]), axis=1) & np.isfinite(trial.roll_deg[need]) & np.isfinite(
        trial.pitch_deg[need])
    need = need[ok]
    h = (trial.mag[need] - b) @ w.T
    att = attitude.select(need) if attitude is not None else AttitudeTrig.of_deg(trial.roll_deg[need],
                                                                                  trial.pitch_deg[need])
    lev = att.level_field(h)  # (eq. 23)
    quiet = ((np.abs(np.linalg.norm(h, axis=1) - track.total_nT[need]) <= s.outlier_sigma * sigma_total)
             & (np.abs(lev[:, 2] - track.down_nT[need]) <= s.outlier_sigma * sigma_vertical))
    psi_mag = np.mod(np.arctan2(-lev[:, 1], lev[:, 0]), TWO_PI)  # (eq. 8)
    psi = np.full(t.size, np.nan)
    psi[need[quiet]] = psi_mag[quiet]
    # The heading the model predicts for the course logged at t: the heading at t − τ.
    tq = t[need[quiet]]
    true_psi = psi_mag[quiet] + track.declination_rad[need[quiet]]
    at = t[has] - delay
    pred = np.arctan2(np.interp(at, tq, np.sin(true_psi)), np.interp(at, tq, np.cos(true_psi)))
    bad = np.zeros(t.size, dtype=bool)
    bad[has] = np.abs(wrap_pi(course[has] - pred)) > s.outlier_sigma * sigma_heading
    keep = ~bad
    # The swing fit reads the GPS track only: not a copy of every column of millions of samples.
    return swing_fit_trial(corrected.select_gps_track(keep), psi[keep], gps_delay_s=min(delay, 60.0), estimate_delay=False,
                           max_condition=s.swing_max_condition)


def full_coefficients(fit: FullFit) -> CoefficientSet:
    """Function twin of :meth:`FullFit.coefficients`."""
    return fit.coefficients()


# --------------------------------------------------------------------------------------------
# Choosing between models
# --------------------------------------------------------------------------------------------

#: Two validation heading RMS values closer than this are a tie [deg].
TIE_HEADING_RMS_DEG = 0.01


def compare_models(results: dict, *, tie_deg: float = TIE_HEADING_RMS_DEG) -> str:
    """The name of the model that validates better.

    Rule: the lower validation heading RMS wins (a NaN RMS — no heading reference — loses);
    RMS values within ``tie_deg`` [deg] are a tie, broken by the lower |H| RMS error
    (``total_rms_error_nT``), then by preferring ``axis-aligned`` (the simpler model every
    vehicle can apply), then by name.

    Parameters
    ----------
    results : dict of model name → ValidationMetrics
    """
    if not results:
        raise ParameterError("compare_models needs at least one model's validation, got {}")

    def rms(m: ValidationMetrics) -> float:
        v = m.heading_rms_deg
        return v if v == v else float("inf")

    def nt(m: ValidationMetrics) -> float:
        v = m.total_rms_error_nT
        return v if v == v else float("inf")

    best_rms = min(rms(m) for m in results.values())
    tied = [k for k, m in results.items() if rms(m) <= best_rms + tie_deg]
    best_nt = min(nt(results[k]) for k in tied)
    tied = [k for k in tied if nt(results[k]) <= best_nt * (1 + 1e-9) + 1e-9]
    return sorted(tied, key=lambda k: (k != AXIS_ALIGNED, k))[0]
