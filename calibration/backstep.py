"""Step 2 — back-stepping corrections on the out-and-back run (docs/method.md §6; paper eq. 26-30).

Apply the current coefficients to the steady parts of both legs, level the field with the
AHRS roll and pitch, and correct in turn:

1. the horizontal scale: ``sx, sy ← sx, sy · mean Hh^n / Hh_ref`` (Table 3);
2. the vertical scale ``sz`` until the magnitude step between the legs vanishes (Table 4);
3. the vertical bias ``bz`` so that the mean magnitude equals ``H0`` — for level running
   ``((Ĥz − bz)/sz)² + Hh_ref² = H0²`` (eq. 29-30, Table 5);

and repeat until the step is within a tolerance (20 nT in the paper, reached after three
passes, Table 6). The step is measured against the reference: the difference between the
legs' mean ``|H| − H0``, so that the earth field's own change along the track is not taken for a
calibration error.
"""

from __future__ import annotations

from dataclasses import dataclass, asdict

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from calibration.errors import CalibrationError, check_positive, check_range
from calibration.frames import AttitudeTrig, level_field_trig
from calibration.reasons import Reason, ReasonCode

#: At most this many leg samples are used while iterating; the final leg means use all of
#: them. Leg means of 2·10⁵ samples differ from those of 3.6·10⁶ by far less than 1 nT.
MAX_ITERATION_SAMPLES = 200_000


def horizontal_scale_correction(scale, mean_horizontal_nT: float, reference_horizontal_nT: float):
    """Correction 1: ``sx, sy`` multiplied by ``mean Hh^n / Hh_ref`` (docs/method.md §6.1, Table 3).

    scale : (3,) [sensor units nT⁻¹]; returns the new (3,) scale (sz unchanged).
    """
    ratio = float(mean_horizontal_nT) / check_positive("reference_horizontal_nT", reference_horizontal_nT)
    s = np.array(scale, dtype=float)
    s[:2] *= ratio
    return s


def vertical_bias_level(mean_raw_z: float, scale_z: float, reference_horizontal_nT: float,
                        reference_total_nT: float) -> float:
    """Correction 3 for level running: bz from ``((Ĥz − bz)/sz)² + Hh_ref² = H0²`` (eq. 29).

    mean_raw_z [sensor units]; scale_z [sensor units nT⁻¹]; references [nT].
    Returns bz [sensor units] for a downward (positive) vertical field.
    """
    hz2 = reference_total_nT**2 - reference_horizontal_nT**2
    if hz2 <= 0:
        raise CalibrationError("the reference total field must exceed its horizontal component")
    return float(mean_raw_z - scale_z * np.sqrt(hz2))  # (eq. 30)


@dataclass(frozen=True)
class LegMeans:
    """Means over one leg's steady parts [nT]."""

    horizontal_nT: float
    vertical_nT: float
    total_nT: float
    reference_horizontal_nT: float
    reference_vertical_nT: float
    reference_total_nT: float
    n_samples: int


@dataclass(frozen=True)
class BackstepPass:
    """The state after one pass (pass 0: the starting coefficients, before any correction).

    step_nT : (mean |H| − H0 on the return leg) − (the same on the outbound leg) [nT].
    """

    index: int
    bias: tuple[float, float, float]
    scale: tuple[float, float, float]
    outbound: LegMeans
    return_: LegMeans
    step_nT: float
    horizontal_error_nT: float
    vertical_error_nT: float
    total_error_nT: float
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        d = asdict(self)
        d["return"] = d.pop("return_")
        d["bias"], d["scale"], d["notes"] = list(self.bias), list(self.scale), list(self.notes)
        return d


@dataclass(frozen=True)
class BackstepSettings:
    """Settings of the back-stepping, with their limits checked once here.

    tolerance_nT : stop when |step| ≤ this, and the leg means match the reference to
        ``match_tolerance_nT`` [nT] (default 20, as in the paper)
    max_passes : at most this many passes
    max_scale_change : a final sz (or sx, sy) more than this factor from the spherical fit's
        value is implausible [-]
    max_vertical_bias_change : a bz moved by more than this fraction of sz·H0 (the z axis'
        whole field range) is implausible [-]
    """

    tolerance_nT: float = 20.0
    match_tolerance_nT: float | None = None
    max_passes: int = 10
    max_scale_change: float = 2.0
    max_horizontal_scale_change: float = 1.25
    max_vertical_bias_change: float = 0.5

    def __post_init__(self):
        check_positive("tolerance_nT", self.tolerance_nT)
        check_range("max_passes", self.max_passes, 1, 100)
        check_range("max_scale_change", self.max_scale_change, 1.0, 100.0)
        check_range("max_horizontal_scale_change", self.max_horizontal_scale_change, 1.0, 100.0)
        check_positive("max_vertical_bias_change", self.max_vertical_bias_change)

    @property
    def match_nT(self) -> float:
        return self.tolerance_nT if self.match_tolerance_nT is None else self.match_tolerance_nT


@dataclass(frozen=True)
class BackstepResult:
    """Outcome of the back-stepping: the final coefficients and every pass; ``reasons`` say
    why it may not be trusted (codes ``backstep_not_converged``, ``backstep_implausible_*``)."""

    bias: tuple[float, float, float]
    scale: tuple[float, float, float]
    passes: tuple[BackstepPass, ...]
    converged: bool
    plausible: bool
    reasons: tuple[Reason, ...]
    tolerance_nT: float

    @property
    def final_step_nT(self) -> float:
        return self.passes[-1].step_nT

    def to_dict(self) -> dict:
        return {
            "bias": list(self.bias), "scale": list(self.scale), "converged": self.converged,
            "plausible": self.plausible, "reasons": [r.to_dict() for r in self.reasons], "tolerance_nT": self.tolerance_nT,
            "final_step_nT": self.final_step_nT, "n_passes": len(self.passes) - 1,
            "passes": [p.to_dict() for p in self.passes],
        }


@dataclass(frozen=True, eq=False)
class _LegSamples:
    """Leg samples prepared once: raw field, trig of the attitude, the reference."""

    raw: np.ndarray  # (m, 3)
    is_return: np.ndarray  # (m,) bool
    cos_roll: np.ndarray
    sin_roll: np.ndarray
    cos_pitch: np.ndarray
    sin_pitch: np.ndarray
    ref_h: np.ndarray
    ref_z: np.ndarray
    ref_total: np.ndarray

    def thin(self, max_samples: int) -> "_LegSamples":
        n = self.raw.shape[0]
        if n <= max_samples:
            return self
        # One stride over both legs keeps each leg's share of the samples.
        keep = slice(None, None, int(np.ceil(n / max_samples)))
        return _LegSamples(self.raw[keep], self.is_return[keep], self.cos_roll[keep], self.sin_roll[keep],
                           self.cos_pitch[keep], self.sin_pitch[keep], self.ref_h[keep], self.ref_z[keep],
                           self.ref_total[keep])

    def leg_means(self, bias, scale) -> tuple[LegMeans, LegMeans]:
        h_b = self.raw - np.asarray(bias)
        h_b /= np.asarray(scale)  # (eq. 18), in place
        lev = level_field_trig(h_b, self.cos_roll, self.sin_roll, self.cos_pitch, self.sin_pitch)  # (eq. 23)
        hh = np.hypot(lev[:, 0], lev[:, 1])  # (eq. 24)
        total = np.sqrt(np.einsum("ij,ij->i", h_b, h_b))
        out = []
        for sel in (~self.is_return, self.is_return):
            out.append(LegMeans(
                horizontal_nT=float(hh[sel].mean()), vertical_nT=float(lev[sel, 2].mean()),
                total_nT=float(total[sel].mean()), reference_horizontal_nT=float(self.ref_h[sel].mean()),
                reference_vertical_nT=float(self.ref_z[sel].mean()),
                reference_total_nT=float(self.ref_total[sel].mean()), n_samples=int(sel.sum())))
        return out[0], out[1]

    def total_minus_reference(self, bias, scale) -> tuple[np.ndarray, np.ndarray]:
        h_b = (self.raw - np.asarray(bias)) / np.asarray(scale)
        return np.sqrt(np.einsum("ij,ij->i", h_b, h_b)) - self.ref_total, h_b


def _step(legs: _LegSamples, bias, scale) -> float:
    """Return-leg minus outbound-leg mean of |H| − H0 [nT]."""
    d, _ = legs.total_minus_reference(bias, scale)
    return float(d[legs.is_return].mean() - d[~legs.is_return].mean())


def _make_pass(index, legs: _LegSamples, bias, scale, notes=()) -> BackstepPass:
    out, ret = legs.leg_means(bias, scale)
    w_out, w_ret = out.n_samples, ret.n_samples
    wsum = w_out + w_ret

    def pooled(attr):
        return (getattr(out, attr) * w_out + getattr(ret, attr) * w_ret) / wsum

    return BackstepPass(
        index=index, bias=tuple(float(v) for v in bias), scale=tuple(float(v) for v in scale),
        outbound=out, return_=ret,
        step_nT=(ret.total_nT - ret.reference_total_nT) - (out.total_nT - out.reference_total_nT),
        horizontal_error_nT=pooled("horizontal_nT") - pooled("reference_horizontal_nT"),
        vertical_error_nT=pooled("vertical_nT") - pooled("reference_vertical_nT"),
        total_error_nT=pooled("total_nT") - pooled("reference_total_nT"),
        notes=tuple(notes))


def _solve_vertical_scale(legs: _LegSamples, bias, scale, max_change: float) -> tuple[float, str | None]:
    """Correction 2: the sz that makes the step vanish (docs/method.md §6.2, Table 4)."""
    sz0 = float(scale[2])

    def step_at(sz):
        s = np.array(scale, dtype=float)
        s[2] = sz
        return _step(legs, bias, s)

    grid = sz0 * np.geomspace(1.0 / max_change, max_change, 33)
    values = np.array([step_at(v) for v in grid])
    sign_change = np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) <= 0)
    if sign_change.size:
        # The root nearest the current sz: the smallest change that removes the step.
        k = sign_change[np.argmin(np.abs(np.log(grid[sign_change] / sz0)))]
        if values[k] == 0:
            return float(grid[k]), None
        return float(brentq(step_at, grid[k], grid[k + 1], xtol=1e-12 * sz0)), None
    best = minimize_scalar(lambda v: abs(step_at(v)), bounds=(grid[0], grid[-1]), method="bounded")
    return float(best.x), (f"no vertical scale within a factor {max_change:g} of {sz0:.5g} removes the step; "
                           f"sz set to {best.x:.5g}, where the step is smallest ({abs(step_at(best.x)):.0f} nT)")


def _solve_vertical_bias(legs: _LegSamples, bias, scale) -> float:
    """Correction 3: bz such that the legs' mean |H| equals the mean H0 (eq. 29, generalised).

    Starts from the level-running closed form (eq. 30) and refines with Newton steps on the
    exact mean, which also covers pitched and rolled running.
    """
    b = np.array(bias, dtype=float)
    mean_raw_z = float(legs.raw[:, 2].mean())
    b[2] = vertical_bias_level(mean_raw_z, scale[2], float(legs.ref_h.mean()), float(legs.ref_total.mean()))
    for _ in range(8):
        d, h_b = legs.total_minus_reference(b, scale)
        total = d + legs.ref_total
        f = float(d.mean())
        dfdb = float(np.mean(-h_b[:, 2] / (scale[2] * total)))  # d|H|/dbz
        if dfdb == 0:
            break
        delta = f / dfdb
        b[2] -= delta
        if abs(delta) < 1e-6 * scale[2]:
            break
    return float(b[2])


def prepare_leg_samples(trial, legs, track_reference, attitude: AttitudeTrig | None = None) -> _LegSamples:
    """Gather the legs' samples and their reference once (used by :func:`backstep_corrections`).

    attitude : the trial's AttitudeTrig (eq. 23), when the caller has it (computed for the legs otherwise).
    """
    sel = legs.outbound | legs.return_
    att = attitude.select(sel) if attitude is not None else AttitudeTrig.of_deg(trial.roll_deg[sel],
                                                                                 trial.pitch_deg[sel])
    return _LegSamples(
        raw=np.ascontiguousarray(trial.mag[sel]), is_return=legs.return_[sel],
        cos_roll=att.cos_roll, sin_roll=att.sin_roll, cos_pitch=att.cos_pitch, sin_pitch=att.sin_pitch,
        ref_h=track_reference.horizontal_nT[sel], ref_z=track_reference.down_nT[sel],
        ref_total=track_reference.total_nT[sel])


def backstep_corrections(trial, legs, track_reference, bias, scale, settings: BackstepSettings | None = None,
                         *, max_iteration_samples: int = MAX_ITERATION_SAMPLES,
                         attitude: AttitudeTrig | None = None) -> BackstepResult:
    """Iterate corrections 1-3 until the return-leg step is within tolerance (docs/method.md §6).

    Parameters
    ----------
    trial : TrialData — the out-and-back run
    legs : Legs — from :func:`calibration.legs.find_legs`
    track_reference : TrackReference — the IGRF field at every sample of the trial [nT]
    bias : (3,) [sensor units]; scale : (3,) [sensor units nT⁻¹] — the spherical fit's
    settings : BackstepSettings
    attitude : AttitudeTrig of the trial (calibration.frames), when the caller has it

    Returns
    -------
    BackstepResult with every pass; ``converged`` and ``plausible`` say whether the result may
    be trusted, and ``reasons`` say why not.
    """
    settings = settings or BackstepSettings()
    if any(not np.isfinite(v) for v in (*bias, *scale)) or min(scale) <= 0:
        raise CalibrationError(f"back-stepping needs finite coefficients with positive scales, got "
                               f"bias={list(bias)}, scale={list(scale)}")
    full = prepare_leg_samples(trial, legs, track_reference, attitude)
    work = full.thin(max_iteration_samples)
    b0, s0 = np.array(bias, dtype=float), np.array(scale, dtype=float)
    b, s = b0.copy(), s0.copy()
    passes = [_make_pass(0, work, b, s, ("spherical fit",))]
    converged = _is_converged(passes[-1], settings)
    reasons: list[Reason] = []
    for index in range(1, settings.max_passes + 1):
        if converged:
            break
        notes = []
        out, ret = work.leg_means(b, s)
        w = out.n_samples + ret.n_samples
        mean_h = (out.horizontal_nT * out.n_samples + ret.horizontal_nT * ret.n_samples) / w
        ref_h = (out.reference_horizontal_nT * out.n_samples + ret.reference_horizontal_nT * ret.n_samples) / w
        s = horizontal_scale_correction(s, mean_h, ref_h)  # correction 1
        notes.append(f"sx, sy × {mean_h / ref_h:.6f}")
        sz, warn = _solve_vertical_scale(work, b, s, settings.max_scale_change)  # correction 2
        notes.append(f"sz {s[2]:.6g} → {sz:.6g}")
        if warn:
            notes.append(warn)
        s[2] = sz
        bz = _solve_vertical_bias(work, b, s)  # correction 3
        notes.append(f"bz {b[2]:.6g} → {bz:.6g}")
        b[2] = bz
        passes.append(_make_pass(index, work, b, s, notes))
        converged = _is_converged(passes[-1], settings)
    if work is not full:
        # Earlier passes are measured on the thinned samples; the last one on them all.
        last = passes[-1]
        passes[-1] = _make_pass(last.index, full, b, s, last.notes)
        converged = _is_converged(passes[-1], settings)
    if not converged:
        last = passes[-1]
        reasons.append(Reason(
            ReasonCode.BACKSTEP_NOT_CONVERGED,
            f"back-stepping did not converge in {settings.max_passes} passes: the return-leg step is "
            f"{last.step_nT:.1f} nT (tolerance {settings.tolerance_nT:g} nT), the total field is off "
            f"by {last.total_error_nT:.1f} nT", abs(last.step_nT), settings.tolerance_nT))
    plausible = True
    ratio_z = s[2] / s0[2]
    if not (1.0 / settings.max_scale_change <= ratio_z <= settings.max_scale_change):
        plausible = False
        reasons.append(Reason(
            ReasonCode.BACKSTEP_IMPLAUSIBLE_SZ,
            f"sz moved from {s0[2]:.5g} to {s[2]:.5g} (×{ratio_z:.2f}), beyond the plausible factor "
            f"{settings.max_scale_change:g}: the step was removed by bending the vertical scale",
            ratio_z, settings.max_scale_change))
    for axis, k, code in (("sx", 0, ReasonCode.BACKSTEP_IMPLAUSIBLE_SX), ("sy", 1, ReasonCode.BACKSTEP_IMPLAUSIBLE_SY)):
        ratio = s[k] / s0[k]
        if not (1.0 / settings.max_horizontal_scale_change <= ratio <= settings.max_horizontal_scale_change):
            plausible = False
            reasons.append(Reason(code, f"{axis} moved by ×{ratio:.3f}, beyond the plausible factor "
                                        f"{settings.max_horizontal_scale_change:g}",
                                  ratio, settings.max_horizontal_scale_change))
    z_range = s[2] * float(full.ref_total.mean())
    if abs(b[2] - b0[2]) > settings.max_vertical_bias_change * z_range:
        plausible = False
        reasons.append(Reason(
            ReasonCode.BACKSTEP_IMPLAUSIBLE_BZ,
            f"bz moved from {b0[2]:.1f} to {b[2]:.1f}, more than {settings.max_vertical_bias_change:g} "
            f"of the z axis' field range ({z_range:.0f} sensor units): implausible",
            abs(b[2] - b0[2]) / z_range, settings.max_vertical_bias_change))
    return BackstepResult(bias=tuple(float(v) for v in b), scale=tuple(float(v) for v in s),
                          passes=tuple(passes), converged=converged, plausible=plausible,
                          reasons=tuple(reasons), tolerance_nT=settings.tolerance_nT)


def _is_converged(p: BackstepPass, settings: BackstepSettings) -> bool:
    return (abs(p.step_nT) <= settings.tolerance_nT and abs(p.total_error_nT) <= settings.match_nT
            and abs(p.horizontal_error_nT) <= 2 * settings.match_nT)
