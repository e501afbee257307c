"""Step 1 — the spherical fit of the axis-aligned model (docs/method.md §4; paper eq. 12-17).

The sphere equation ``((Ĥx−bx)/sx)² + ((Ĥy−by)/sy)² + ((Ĥz−bz)/sz)² = H0²`` multiplied by sx²
is linear in the state ``x = [bx, (sx²/sy²)by, (sx²/sz²)bz, sx²/sy², sx²/sz²,
sx²H0² − bx² − (sx²/sy²)by² − (sx²/sz²)bz²]`` with regressor ``[2Ĥx, 2Ĥy, 2Ĥz, −Ĥy², −Ĥz², 1]``
and target ``Ĥx²``. It is solved by least squares on column-scaled data (SVD), never by the
normal equations, and the fit refuses what the data do not determine.

References
----------
Nourmohammadi & Sabet, "Back-stepping calibration algorithm for three-axial magnetometer
applied to autonomous underwater vehicles with magnetic deviations", J. Control 16(3), 2022.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibration.errors import InsufficientExcitationError, NonRealFitError, CalibrationError, check_positive
from calibration.frames import horizontal_vertical

AXES = ("x", "y", "z")

#: Default minimum excitation of an axis [-]: the 2nd-98th percentile spread of the axis'
#: normalised reading (calibrated field / H0), whose largest possible value is 2 (a full turn).
#: A yaw-only level spin leaves z at ≈0.01; the paper's ±55° roll / ±10° pitch spin gives z ≈ 1.
MIN_EXCITATION = 0.15

#: What motion excites each axis, for the refusal message.
_MISSING_MOTION = {
    "x": "pitch the vehicle (nose up and down) and turn it through all headings",
    "y": "roll the vehicle (to port and starboard) and turn it through all headings",
    "z": "roll and pitch the vehicle during the spin; a yaw-only spin leaves the z axis unobservable",
}


@dataclass(frozen=True)
class SphereFit:
    """Result of the spherical fit (eq. 12-17).

    bias : (3,) [sensor units]; scale : (3,) [sensor units nT⁻¹]; residual_rms_nT : RMS of
    |H| − H0 over the samples [nT]; excitation : (3,) per-axis excitation [-];
    condition_number : of the column-scaled regressor [-]; n_samples : samples used.
    """

    bias: tuple[float, float, float]
    scale: tuple[float, float, float]
    field_total_nT: float
    residual_rms_nT: float
    excitation: tuple[float, float, float]
    condition_number: float
    n_samples: int
    state: tuple[float, ...] = field(default=(), repr=False)

    def to_dict(self) -> dict:
        return {
            "bias": list(self.bias),
            "scale": list(self.scale),
            "field_total_nT": self.field_total_nT,
            "residual_rms_nT": self.residual_rms_nT,
            "excitation": dict(zip(AXES, self.excitation)),
            "condition_number": self.condition_number,
            "n_samples": self.n_samples,
        }


def calibrated_field(raw, bias, scale) -> np.ndarray:
    """Calibrated field of the axis-aligned model ``H_i = (Ĥ_i − b_i) / s_i`` (eq. 18) [nT].

    raw : (n, 3) [sensor units]; bias : (3,) [sensor units]; scale : (3,) [sensor units nT⁻¹].
    """
    return (np.asarray(raw, dtype=float) - np.asarray(bias, dtype=float)) / np.asarray(scale, dtype=float)


def axis_excitation(raw, bias, scale, field_total_nT: float) -> np.ndarray:
    """Per-axis excitation: 2nd-98th percentile spread of ``H_i / H0`` [-], shape (3,).

    Each calibrated axis reading divided by the field magnitude is a direction cosine in
    [−1, 1]; its spread says how much of the circle the spin test showed that axis. The
    percentiles make it robust to a few outliers.
    """
    cosines = calibrated_field(raw, bias, scale) / field_total_nT
    lo, hi = np.percentile(cosines, [2.0, 98.0], axis=0)
    return hi - lo


def _raw_excitation(raw) -> np.ndarray:
    """Excitation without coefficients: each axis' percentile spread over the largest half-range.

    Used to name the axis when the fit itself fails (non-real coefficients).
    """
    lo, hi = np.percentile(raw, [2.0, 98.0], axis=0)
    spread = hi - lo
    return 2.0 * spread / max(float(spread.max()), np.finfo(float).tiny)


def _check_excitation(excitation: np.ndarray, min_excitation: float) -> None:
    worst = int(np.argmin(excitation))
    if excitation[worst] < min_excitation:
        axis = AXES[worst]
        raise InsufficientExcitationError(
            f"the {axis} axis barely varies during the spin test (excitation {excitation[worst]:.3f} "
            f"< {min_excitation:g}), so its bias and scale are not determined: {_MISSING_MOTION[axis]}",
            axis=axis,
            excitation=float(excitation[worst]),
            min_excitation=float(min_excitation),
        )


def sphere_fit(raw, field_total_nT: float, *, min_excitation: float = MIN_EXCITATION) -> SphereFit:
    """Fit bias and scale of the axis-aligned model to a spin test (eq. 12-17).

    Parameters
    ----------
    raw : array of shape (n_samples, 3) — raw magnetometer readings [sensor units]
    field_total_nT : H0, the reference intensity at the spin site [nT]
    min_excitation : the smallest per-axis excitation accepted [-], see :func:`axis_excitation`

    Returns
    -------
    SphereFit

    Raises
    ------
    NonRealFitError
        x4, x5 or the radicand of sx is not positive: the rotations were not rich enough.
    InsufficientExcitationError
        An axis barely varies; the error names it and the motion that is missing.
    """
    h0 = check_positive("field_total_nT", field_total_nT)
    raw = np.asarray(raw, dtype=float)
    if raw.ndim != 2 or raw.shape[1] != 3:
        raise CalibrationError(f"raw must have shape (n_samples, 3), got {raw.shape}")
    raw = raw[np.all(np.isfinite(raw), axis=1)]
    if raw.shape[0] < 20:
        raise CalibrationError(f"the spin test has {raw.shape[0]} usable samples; the sphere fit needs at least 20")

    # Centre the readings first: the fit is invariant to a shift of origin (the bias absorbs
    # it) and centring removes the near-collinearity of Ĥ, Ĥ² and 1 that a large bias causes.
    centre = np.median(raw, axis=0)
    hx, hy, hz = (raw - centre).T
    phi = np.column_stack([2 * hx, 2 * hy, 2 * hz, -hy**2, -hz**2, np.ones_like(hx)])  # (eq. 14)
    target = hx**2  # (eq. 13)
    col_norm = np.linalg.norm(phi, axis=0)
    col_norm[col_norm == 0] = 1.0
    phi_scaled = phi / col_norm
    sol, _, rank, sv = np.linalg.lstsq(phi_scaled, target, rcond=None)  # (eq. 15), by SVD
    x = sol / col_norm
    condition = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")

    x1, x2, x3, x4, x5, x6 = x
    if not (x4 > 0 and x5 > 0):
        _check_excitation(_raw_excitation(raw), min_excitation)
        raise NonRealFitError(
            f"the spherical fit gives non-real scale factors (sx²/sy² = {x4:.4g}, sx²/sz² = {x5:.4g}): "
            "the spin test's rotations are not rich enough; roll, pitch and yaw the vehicle further"
        )
    bx, by, bz = x1, x2 / x4, x3 / x5  # (eq. 16), in centred coordinates
    radicand = (x6 + bx**2 + x4 * by**2 + x5 * bz**2) / h0**2  # (eq. 17)
    if not radicand > 0:
        _check_excitation(_raw_excitation(raw), min_excitation)
        raise NonRealFitError(
            f"the spherical fit gives a non-real scale (sx² = {radicand:.4g}): the spin test's rotations "
            "are not rich enough; roll, pitch and yaw the vehicle further"
        )
    sx = np.sqrt(radicand)  # (eq. 17)
    sy = sx / np.sqrt(x4)
    sz = sx / np.sqrt(x5)
    bias = np.array([bx, by, bz]) + centre
    scale = np.array([sx, sy, sz])

    excitation = axis_excitation(raw, bias, scale, h0)
    _check_excitation(excitation, min_excitation)
    if rank < 6:
        raise InsufficientExcitationError(
            f"the spin test determines only {rank} of the sphere fit's 6 parameters: "
            "roll, pitch and yaw the vehicle further", axis=AXES[int(np.argmin(excitation))],
            excitation=float(excitation.min()))
    magnitude = np.linalg.norm(calibrated_field(raw, bias, scale), axis=1)
    residual = float(np.sqrt(np.mean((magnitude - h0) ** 2)))
    return SphereFit(
        bias=tuple(float(v) for v in bias),
        scale=tuple(float(v) for v in scale),
        field_total_nT=h0,
        residual_rms_nT=residual,
        excitation=tuple(float(v) for v in excitation),
        condition_number=condition,
        n_samples=int(raw.shape[0]),
        state=tuple(float(v) for v in x),
    )


class SphereFitter:
    """Estimator form of :func:`sphere_fit`: settings in ``__init__``, results after ``fit``.

    Attributes after fit: ``bias_``, ``scale_``, ``residual_rms_nT_``, ``excitation_``, ``result_``.
    """

    def __init__(self, *, min_excitation: float = MIN_EXCITATION):
        self.min_excitation = min_excitation

    def fit(self, raw, field_total_nT: float) -> "SphereFitter":
        self.result_ = sphere_fit(raw, field_total_nT, min_excitation=self.min_excitation)
        self.bias_ = np.array(self.result_.bias)
        self.scale_ = np.array(self.result_.scale)
        self.residual_rms_nT_ = self.result_.residual_rms_nT
        self.excitation_ = np.array(self.result_.excitation)
        return self


@dataclass(frozen=True)
class WindowFit:
    """One column of the paper's Table 2: a sphere fit on a sub-window of the spin test.

    The leveled-field means are computed with that window's own coefficients on the whole
    spin test and compared with the reference: ``score_nT`` is the RMS of the three
    differences (Hz^n, Hh^n, |H|) [nT]. ``error`` holds the refusal when the window could not be fitted.
    """

    label: str
    t_start_s: float
    t_end_s: float
    n_samples: int
    fit: SphereFit | None
    mean_vertical_nT: float
    mean_horizontal_nT: float
    mean_total_nT: float
    score_nT: float
    error: str | None = None

    def to_dict(self) -> dict:
        return {
            "label": self.label, "t_start_s": self.t_start_s, "t_end_s": self.t_end_s,
            "n_samples": self.n_samples, "fit": self.fit.to_dict() if self.fit else None,
            "mean_vertical_nT": self.mean_vertical_nT, "mean_horizontal_nT": self.mean_horizontal_nT,
            "mean_total_nT": self.mean_total_nT, "score_nT": self.score_nT, "error": self.error,
        }


def detect_spin_phases(time_s, roll_deg, pitch_deg, yaw_deg=None, *, window_s: float = 20.0,
                       roll_active_deg: float = 10.0, pitch_active_deg: float = 3.0,
                       yaw_active_deg: float = 10.0) -> list[tuple[str, float, float]]:
    """Split a spin test into phases by which rotations are active, like the paper's Table 2.

    Each ``window_s`` window is labelled by the angles whose range exceeds the thresholds
    [deg] (``roll``, ``roll_pitch``, ``roll_pitch_yaw`` …); neighbouring windows with one
    label are merged. Yaw, when not logged (NaN), does not count. Returns ``(label, t0, t1)``.
    """
    t = np.asarray(time_s, dtype=float)
    if t.size == 0:
        return []
    edges = np.arange(t[0], t[-1] + window_s, window_s)
    idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, len(edges) - 1)
    phases: list[list] = []
    for w in np.unique(idx):
        sel = idx == w
        parts = []
        if np.ptp(np.asarray(roll_deg)[sel]) > roll_active_deg:
            parts.append("roll")
        if np.ptp(np.asarray(pitch_deg)[sel]) > pitch_active_deg:
            parts.append("pitch")
        if yaw_deg is not None:
            yaw = np.asarray(yaw_deg)[sel]
            yaw = yaw[np.isfinite(yaw)]
            if yaw.size and np.ptp(np.degrees(np.unwrap(np.radians(yaw)))) > yaw_active_deg:
                parts.append("yaw")
        label = "_".join(parts) if parts else "still"
        t0, t1 = float(t[sel][0]), float(t[sel][-1])
        if phases and phases[-1][0] == label:
            phases[-1][2] = t1
        else:
            phases.append([label, t0, t1])
    return [(p[0], p[1], p[2]) for p in phases]


def sphere_fit_windows(trial, reference, windows=None, *, min_excitation: float = MIN_EXCITATION,
                       min_duration_s: float = 30.0) -> list[WindowFit]:
    """The paper's Table 2 diagnostic: fit sub-windows of the spin test, score each.

    Parameters
    ----------
    trial : TrialData — the spin test
    reference : ReferenceField — the reference at the spin site
    windows : list of (label, t_start_s, t_end_s), optional — default: the phases of
        ``trial.extra["phases"]`` when the simulator recorded them, else
        :func:`detect_spin_phases`; the whole test is always added last as ``"whole"``.
    """
    if windows is None:
        windows = trial.extra.get("phases") or detect_spin_phases(
            trial.time_s, trial.roll_deg, trial.pitch_deg, trial.yaw_deg)
        windows = [w for w in windows if w[2] - w[1] >= min_duration_s and w[0] != "still"]
    windows = list(windows) + [("whole", float(trial.time_s[0]), float(trial.time_s[-1]))]
    roll = np.radians(trial.roll_deg)
    pitch = np.radians(trial.pitch_deg)
    out = []
    for label, t0, t1 in windows:
        sel = (trial.time_s >= t0) & (trial.time_s <= t1)
        try:
            fit = sphere_fit(trial.mag[sel], reference.total_nT, min_excitation=min_excitation)
        except CalibrationError as e:
            out.append(WindowFit(label, float(t0), float(t1), int(sel.sum()), None,
                                 float("nan"), float("nan"), float("nan"), float("inf"), str(e)))
            continue
        h_b = calibrated_field(trial.mag, fit.bias, fit.scale)
        hh, hz = horizontal_vertical(h_b, roll, pitch)
        total = np.linalg.norm(h_b, axis=1)
        means = (float(np.mean(hz)), float(np.mean(hh)), float(np.mean(total)))
        refs = (reference.down_nT, reference.horizontal_nT, reference.total_nT)
        score = float(np.sqrt(np.mean([(m - r) ** 2 for m, r in zip(means, refs)])))
        out.append(WindowFit(label, float(t0), float(t1), int(sel.sum()), fit, *means, score))
    return out
