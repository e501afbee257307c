"""Step 3 — the swinging fit of the remaining heading error against GPS course (docs/method.md §7).

``δψ = ψ_ref − ψ_mag = A + B sin ψ + C cos ψ + D sin 2ψ + E cos 2ψ`` (eq. 19), fitted by least
squares over the samples that have a reference heading (eq. 20); the corrected heading is
``ψ = ψ_mag + A + B sin ψ_mag + C cos ψ_mag + D sin 2ψ_mag + E cos 2ψ_mag`` (eq. 31).

The reference is GPS course over ground on straight, steady running with a fix (at the
surface: every such sample, the legs of a vehicle that runs them at the surface included),
advanced by the GPS delay (course lags the motion). Only the terms the reference headings
determine are fitted: headings on one course fix A alone; two reciprocal courses cannot
separate B from C nor D, E from A. Angles are radians inside, as in the coefficient document's ``swing_rad``.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field, replace

import numpy as np

from calibration.errors import SwingReferenceError, check_range
from calibration.frames import TWO_PI, wrap_2pi, wrap_pi
from calibration.legs import contiguous_runs, smoothed_heading_rad, turn_rate_deg_s
from calibration.names import SWING_TERMS  # noqa: F401  (declared there)

#: Term groups, added in this order while the reference headings determine them.
_TERM_GROUPS = (("A",), ("A", "B", "C"), ("A", "B", "C", "D", "E"))


def swing_design(heading_mag_rad) -> np.ndarray:
    """Columns ``[1, sin ψ, cos ψ, sin 2ψ, cos 2ψ]`` of eq. 19-20, shape (n, 5)."""
    psi = np.asarray(heading_mag_rad, dtype=float)
    return np.column_stack([np.ones_like(psi), np.sin(psi), np.cos(psi), np.sin(2 * psi), np.cos(2 * psi)])


def swing_correction_rad(heading_mag_rad, terms: dict) -> np.ndarray:
    """The heading correction ``A + B sin ψ + C cos ψ + D sin 2ψ + E cos 2ψ`` (eq. 19) [rad]."""
    coef = np.array([float(terms.get(k, 0.0)) for k in SWING_TERMS])
    return swing_design(heading_mag_rad) @ coef


def corrected_heading_rad(heading_mag_rad, terms: dict) -> np.ndarray:
    """True heading from the magnetic heading and the swing terms, in [0, 2π) (eq. 31) [rad]."""
    return wrap_2pi(np.asarray(heading_mag_rad, dtype=float) + swing_correction_rad(heading_mag_rad, terms))


def _circular_interp(t_new, t, angle_rad):
    """Interpolate an angle in time through its sine and cosine [rad]."""
    return np.arctan2(np.interp(t_new, t, np.sin(angle_rad)), np.interp(t_new, t, np.cos(angle_rad)))


#: Course turning slower than this is straight running, where single bad fixes are screened [deg s⁻¹].
STRAIGHT_TURN_RATE_DEG_S = 1.0


def surface_running_mask(trial, *, min_speed_mps: float = 0.5, max_turn_rate_deg_s: float = 1.0,
                         trim_s: float = 5.0, max_hole_s: float = 2.0,
                         max_course_outlier_deg: float = 10.0) -> np.ndarray:
    """Samples of straight, steady surface running with a valid GPS course.

    GPS fix valid, course and speed present, speed ≥ ``min_speed_mps`` [m s⁻¹], course turning
    slower than ``max_turn_rate_deg_s`` [deg s⁻¹]; ``trim_s`` [s] is cut from both ends of
    every such run (surfacing transients). The fix is what says the vehicle is at the surface:
    the depth column is not consulted, so every sample with such a course counts — a surface
    vessel's legs as much as an AUV's surfacings (issue 24; its "depth" may be GPS altitude noise).
    A single bad fix does not end a run: samples whose course is more than
    ``max_course_outlier_deg`` [deg] from the smoothed course are dropped alone, and holes up
    to ``max_hole_s`` [s] inside a run do not split it for the trimming.
    """

    t = trial.time_s
    ok = trial.gps_valid & np.isfinite(trial.gps_course_deg) & np.isfinite(trial.gps_speed_mps)
    ok &= trial.gps_speed_mps >= min_speed_mps  # NaN compares False: no copy with the NaN filled
    if ok.sum() < 3:
        return ok
    idx = np.flatnonzero(ok)
    course = np.radians(trial.gps_course_deg[idx])
    smooth = smoothed_heading_rad(t[idx], course)
    rate = np.zeros(t.size)
    rate[idx] = np.degrees(np.gradient(np.unwrap(smooth), t[idx]))
    outlier = np.zeros(t.size, dtype=bool)
    # Screened on straight running only: in a turn the smoothed course lags the course itself.
    outlier[idx] = np.abs(wrap_pi(course - smooth)) > np.radians(max_course_outlier_deg)
    outlier &= np.abs(rate) < STRAIGHT_TURN_RATE_DEG_S
    steady = ok & (np.abs(rate) < max_turn_rate_deg_s)
    # Bridge short holes so that one bad fix does not cost two trims of good running.
    bridged = steady.copy()
    runs = contiguous_runs(steady)
    for (_, stop), (start, _) in zip(runs[:-1], runs[1:]):
        if t[start] - t[stop - 1] <= max_hole_s:
            bridged[stop:start] = True
    keep = np.zeros_like(steady)
    for start, stop in contiguous_runs(bridged):
        lo, hi = np.searchsorted(t, [t[start] + trim_s, t[stop - 1] - trim_s]) if trim_s > 0 else (start, stop)
        keep[lo:hi] = hi > lo
    return keep & steady & ~outlier


def reference_heading_rad(trial, gps_delay_s: float) -> np.ndarray:
    """GPS course advanced by the GPS delay: the true heading at each sample [rad].

    The course logged at ``t + delay`` describes the motion at ``t``; samples without a course
    are NaN. Course equals heading only where there is no current and no sideslip.
    """
    t = trial.time_s
    valid = np.isfinite(trial.gps_course_deg) & trial.gps_valid
    out = np.full(t.size, np.nan)
    if valid.sum() < 2:
        return out
    advanced_s = t + gps_delay_s
    # Only where t + delay falls inside a run of valid course samples (no interpolation across
    # gaps), and only there interpolated: the dives of a run are most of its samples.
    gap_ok = np.interp(advanced_s, t, valid.astype(float)) > 0.999
    out[gap_ok] = _circular_interp(advanced_s[gap_ok], t[valid], np.radians(trial.gps_course_deg[valid]))
    return out


@dataclass(frozen=True, eq=False)
class HeadingReference:
    """Where a trial has a reference heading, and what it is, for one GPS delay.

    trial : a weak reference to the TrialData it was computed from (reused for that very object
        only; weak, so that a fit's result does not keep a trial's copy of millions of samples alive)
    surface_running : (n,) bool — straight, steady surface running (:func:`surface_running_mask`)
    reference_rad : (n,) float — the GPS course advanced by the delay (:func:`reference_heading_rad`) [rad]
    gps_delay_s : that delay [s]; screening : the surface-running settings it was made with

    It depends on the trial's GPS columns only, not on the coefficients: the swing fit and the
    validation of every model on the same trial share one instead of each making its own (a
    few passes over millions of samples each).
    """

    trial: weakref.ref = field(repr=False)
    surface_running: np.ndarray = field(repr=False)
    reference_rad: np.ndarray = field(repr=False)
    gps_delay_s: float
    screening: tuple

    @property
    def mask(self) -> np.ndarray:
        """The samples with a reference heading: surface running where the advanced course exists."""
        return self.surface_running & np.isfinite(self.reference_rad)


def heading_reference(trial, gps_delay_s: float, *, given: HeadingReference | None = None,
                      min_speed_mps: float = 0.5, max_turn_rate_deg_s: float = 1.0) -> HeadingReference:
    """The :class:`HeadingReference` of a trial for a GPS delay [s]; ``given`` is reused when it
    is this trial's with the same screening (its surface running kept when only the delay differs)."""
    screening = (float(min_speed_mps), float(max_turn_rate_deg_s))
    delay = float(gps_delay_s)
    if given is not None and given.trial() is trial and given.screening == screening:
        if given.gps_delay_s == delay:
            return given
        return HeadingReference(given.trial, given.surface_running, reference_heading_rad(trial, delay), delay,
                                screening)
    running = surface_running_mask(trial, min_speed_mps=min_speed_mps, max_turn_rate_deg_s=max_turn_rate_deg_s)
    return HeadingReference(weakref.ref(trial), running, reference_heading_rad(trial, delay), delay, screening)


@dataclass(frozen=True)
class SwingFit:
    """Result of the swinging fit (eq. 19-20).

    terms : dict A..E [rad] (undetermined terms are 0); fitted_terms / undetermined_terms say
    which the reference headings determined; a_alone_rad : A fitted alone (the paper's
    cross-check, 0.1309 vs A = 0.14199); residual_rms_deg : after the fit [deg];
    heading_sectors : number of 30° sectors with reference data; gps_delay_s [s].
    """

    terms: dict
    fitted_terms: tuple[str, ...]
    undetermined_terms: tuple[str, ...]
    a_alone_rad: float
    residual_rms_deg: float
    n_samples: int
    heading_sectors: int
    gps_delay_s: float
    delay_estimated: bool
    condition_number: float
    # The trial's heading reference the fit was made on (swing_fit_trial), for the validation
    # on the same trial; not part of the result.
    heading_ref: HeadingReference | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        return {
            "terms": dict(self.terms), "fitted_terms": list(self.fitted_terms),
            "undetermined_terms": list(self.undetermined_terms), "a_alone_rad": self.a_alone_rad,
            "residual_rms_deg": self.residual_rms_deg, "n_samples": self.n_samples,
            "heading_sectors": self.heading_sectors, "gps_delay_s": self.gps_delay_s,
            "delay_estimated": self.delay_estimated, "condition_number": self.condition_number,
        }


def _condition(design: np.ndarray) -> float:
    norm = np.linalg.norm(design, axis=0)
    if np.any(norm == 0):
        return float("inf")
    sv = np.linalg.svd(design / norm, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


def swing_fit(heading_mag_rad, reference_rad, *, max_condition: float = 30.0, gps_delay_s: float = 0.0,
              delay_estimated: bool = False, outlier_sigma: float = 4.0) -> SwingFit:
    """Fit the swing terms A..E to the heading error ``δψ = ψ_ref − ψ_mag`` (eq. 19-20).

    Parameters
    ----------
    heading_mag_rad : (n,) — calibrated magnetic heading ψ_mag [rad]
    reference_rad : (n,) — reference (true) heading, NaN where none [rad]
    max_condition : the largest condition number of the column-scaled design accepted for a
        group of terms [-]; beyond it those terms are not determined by the headings
    outlier_sigma : samples whose residual exceeds this many robust standard deviations are
        dropped and the fit repeated once [-]
    """
    psi = np.asarray(heading_mag_rad, dtype=float)
    ref = np.asarray(reference_rad, dtype=float)
    ok = np.isfinite(psi) & np.isfinite(ref)
    if ok.sum() < 10:
        raise SwingReferenceError(
            f"only {int(ok.sum())} samples have a reference heading; the swinging fit needs at least 10 samples "
            "of straight, steady surface running with a valid GPS course")
    psi, err = psi[ok], wrap_pi(ref[ok] - psi[ok])
    # Unwrap the error about its circular mean so that an A near ±π does not split in two.
    centre = float(np.arctan2(np.sin(err).mean(), np.cos(err).mean()))
    err = centre + wrap_pi(err - centre)
    a_alone = centre
    design_all = swing_design(psi)
    chosen, condition = _TERM_GROUPS[0], 1.0
    for group in _TERM_GROUPS[1:]:
        cols = [SWING_TERMS.index(k) for k in group]
        c = _condition(design_all[:, cols])
        if c <= max_condition:
            chosen, condition = group, c
    cols = [SWING_TERMS.index(k) for k in chosen]
    design = design_all[:, cols]
    keep = np.ones(err.size, dtype=bool)
    for _ in range(2):
        coef, *_ = np.linalg.lstsq(design[keep], err[keep], rcond=None)  # (eq. 20)
        resid = err - design @ coef
        robust_sd = 1.4826 * np.median(np.abs(resid - np.median(resid)))
        new_keep = np.abs(resid) <= max(outlier_sigma * robust_sd, np.radians(0.05))
        if new_keep.all() or new_keep.sum() < 10 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    terms = {k: 0.0 for k in SWING_TERMS}
    for k, v in zip(chosen, coef):
        terms[k] = float(v)
    sectors = np.unique(np.floor(np.mod(psi, TWO_PI) / np.radians(30.0)).astype(int)).size
    return SwingFit(
        terms=terms, fitted_terms=tuple(chosen),
        undetermined_terms=tuple(k for k in SWING_TERMS if k not in chosen),
        a_alone_rad=float(a_alone), residual_rms_deg=float(np.degrees(np.sqrt(np.mean(resid[keep] ** 2)))),
        n_samples=int(keep.sum()), heading_sectors=int(sectors), gps_delay_s=float(gps_delay_s),
        delay_estimated=delay_estimated, condition_number=float(condition))


def estimate_gps_delay_s(trial, heading_mag_rad, *, max_delay_s: float = 6.0, step_s: float = 0.1,
                         min_speed_mps: float = 0.5, max_turn_rate_deg_s: float = 20.0) -> float:
    """The GPS delay that best aligns the course with the magnetic heading [s].

    The delay shows only where the heading changes, so surface running including turns (up to
    ``max_turn_rate_deg_s``) is used; the delay minimising the swing-fit residual over a grid
    of ``step_s`` from 0 to ``max_delay_s`` is returned.
    """
    check_range("max_delay_s", max_delay_s, 0.0, 60.0)
    mask = surface_running_mask(trial, min_speed_mps=min_speed_mps, max_turn_rate_deg_s=max_turn_rate_deg_s,
                                trim_s=0.0)
    rate = np.zeros(trial.n_samples)
    if mask.sum() > 3:
        rate[mask] = turn_rate_deg_s(trial.time_s[mask], np.radians(trial.gps_course_deg[mask]))
    if mask.sum() < 10 or not (np.abs(rate[mask]) > 1.0).any():
        raise SwingReferenceError("the GPS delay cannot be estimated: the surface running has no turns "
                                  "(the delay only shows where the heading changes); give gps_delay_s instead")
    delays = np.arange(0.0, max_delay_s + 1e-9, step_s)
    costs = []
    for d in delays:
        ref = reference_heading_rad(trial, d)
        ref[~mask] = np.nan
        try:
            costs.append(swing_fit(heading_mag_rad, ref, outlier_sigma=1e9).residual_rms_deg)
        except SwingReferenceError:
            costs.append(np.inf)
    return float(delays[int(np.argmin(costs))])


def swing_fit_trial(trial, heading_mag_rad, *, gps_delay_s: float | None = 2.0, estimate_delay: bool = False,
                    max_condition: float = 30.0, min_speed_mps: float = 0.5,
                    max_turn_rate_deg_s: float = 1.0) -> SwingFit:
    """Swinging fit on a trial's straight, steady surface running (docs/method.md §7).

    gps_delay_s : the GPS course delay [s] (default 2 s, the paper's); with
    ``estimate_delay=True`` it is estimated from the data (:func:`estimate_gps_delay_s`).
    """
    estimated = False
    if estimate_delay:
        gps_delay_s = estimate_gps_delay_s(trial, heading_mag_rad, min_speed_mps=min_speed_mps)
        estimated = True
    delay = check_range("gps_delay_s", 2.0 if gps_delay_s is None else gps_delay_s, 0.0, 60.0)
    href = heading_reference(trial, delay, min_speed_mps=min_speed_mps, max_turn_rate_deg_s=max_turn_rate_deg_s)
    ref = np.where(href.surface_running, href.reference_rad, np.nan)
    fit = swing_fit(heading_mag_rad, ref, max_condition=max_condition, gps_delay_s=delay, delay_estimated=estimated)
    return replace(fit, heading_ref=href)
