"""Step 4 — validation of final coefficients on a separate trial (docs/method.md §8).

Reports |H| against H0, Hh and Hz against the reference, the out-and-back step where the trial
has legs, and heading against GPS course on straight surface running (RMS, max, by sector).
"""

from __future__ import annotations

from dataclasses import dataclass, asdict, replace

import numpy as np

from calibration.errors import CalibrationError
from calibration.frames import AttitudeTrig, field_intensity, heading_mag_rad, heading_of_level_field_rad, wrap_pi
from calibration.legs import find_legs_decimated
from calibration.reference import trial_track_reference
from calibration.swing import HeadingReference, corrected_heading_rad, heading_reference

SECTOR_WIDTH_DEG = 45.0


@dataclass(frozen=True)
class ValidationMetrics:
    """Validation figures [nT, deg]; NaN where the trial cannot show them."""

    trial_id: str
    n_samples: int
    total_mean_error_nT: float
    total_rms_error_nT: float
    horizontal_mean_error_nT: float
    vertical_mean_error_nT: float
    step_nT: float
    heading_rms_deg: float
    heading_max_deg: float
    heading_mean_deg: float
    n_heading_samples: int
    heading_by_sector: tuple  # ((sector_start_deg, rms_deg, max_deg, n), ...)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["heading_by_sector"] = [
            {"sector_start_deg": s, "rms_deg": r, "max_deg": m, "n_samples": n} for s, r, m, n in self.heading_by_sector
        ]
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


@dataclass(frozen=True, eq=False)
class LevelledField:
    """One coefficient set's calibrated field at every sample of one trial [nT].

    level_nT : (n, 3) — ``H^l = C2ᵀ(θ) C3ᵀ(φ) H^b`` (eq. 23) of the calibrated body-frame field
        ``H^b`` (eq. 18, or ``W·(raw − b)`` for the full model; compensated for the thruster
        currents first when the coefficients say so): x, y horizontal, z the vertical ``Hz^n``
    total_nT : (n,) — ``|H^b|``, the intensity compared with ``H0`` (eq. 1)

    It depends on the readings, the attitude and the coefficients only, not on the GPS course:
    the validation of one model against two references (the raw course and the course through
    the water) computes it once.
    """

    level_nT: np.ndarray
    total_nT: np.ndarray


def levelled_field(trial, coefficients, attitude: AttitudeTrig | None = None) -> LevelledField:
    """The :class:`LevelledField` of ``coefficients`` on every sample of ``trial`` (eq. 18, 23) [nT].

    attitude : the trial's :class:`calibration.frames.AttitudeTrig`, when the caller has it
    (computed otherwise).
    """
    attitude = attitude or AttitudeTrig.of_deg(trial.roll_deg, trial.pitch_deg)
    body = coefficients.field_nT(trial.mag, trial.currents if coefficients.current_comp else None)
    return LevelledField(attitude.level_field(body), field_intensity(body))


def heading_errors_deg(trial, coefficients, heading_ref: HeadingReference | None = None,
                       level_nT=None) -> tuple[np.ndarray, np.ndarray]:
    """Corrected heading minus reference heading on straight surface running [deg].

    heading_ref : the trial's :class:`HeadingReference`, if the caller has it (computed
        otherwise, or when it is another trial's or for another GPS delay)
    level_nT : (n, 3) the calibrated field of every sample already levelled (eq. 23), if the
        caller has it [nT]

    Returns (errors, corrected headings) over the samples that have a reference.
    """
    ref = heading_reference(trial, coefficients.gps_delay_s, given=heading_ref)
    mask = ref.mask
    if level_nT is not None:
        psi_mag = heading_of_level_field_rad(level_nT[mask])
    else:
        if coefficients.current_comp:
            trial = replace(trial, mag=coefficients.compensated_raw(trial.mag, trial.currents))
            coefficients = coefficients.without_current_comp()
        psi_mag = heading_mag_rad(coefficients.field_nT(trial.mag[mask]), np.radians(trial.roll_deg[mask]),
                                  np.radians(trial.pitch_deg[mask]))
    psi = corrected_heading_rad(psi_mag, coefficients.swing_rad)
    return np.degrees(wrap_pi(psi - ref.reference_rad[mask])), np.degrees(psi)


def validate(trial, coefficients, track_reference=None, heading_ref: HeadingReference | None = None, *,
             attitude: AttitudeTrig | None = None, field: LevelledField | None = None) -> ValidationMetrics:
    """Apply final coefficients to a separate trial and measure what they get right (docs/method.md §8).

    Parameters
    ----------
    trial : TrialData
    coefficients : CoefficientSet
    track_reference : TrackReference, optional — computed from the trial's track when absent
    heading_ref : HeadingReference, optional — the trial's, when the caller has it (the swing
        fit's, or another model's validation on the same trial); computed when absent, or
        when it is another trial's or for another GPS delay
    attitude : AttitudeTrig, optional — the trial's roll and pitch trigonometry, when the caller has it
    field : LevelledField, optional — these coefficients' field on this trial's samples
        (:func:`levelled_field`), when the caller has it (another validation of the same model
        on the same readings against another course); computed when absent
    """
    if trial.n_samples == 0:
        raise CalibrationError("the validation trial has no samples")
    heading_ref = heading_reference(trial, coefficients.gps_delay_s, given=heading_ref)  # before the compensation
    if coefficients.current_comp:  # compensate once (issue 16): the readings, then plain coefficients
        trial = replace(trial, mag=coefficients.compensated_raw(trial.mag, trial.currents))
        coefficients = coefficients.without_current_comp()
    ref = track_reference or trial_track_reference(trial)
    field = field or levelled_field(trial, coefficients, attitude)
    lev = field.level_nT
    d_total = field.total_nT - ref.total_nT
    step = float("nan")
    try:
        legs = find_legs_decimated(trial, lambda t: heading_mag_rad(
            coefficients.field_nT(t.mag), np.radians(t.roll_deg), np.radians(t.pitch_deg)))
        step = float(d_total[legs.return_].mean() - d_total[legs.outbound].mean())
    except CalibrationError:
        pass
    err, psi = heading_errors_deg(trial, coefficients, heading_ref, level_nT=lev)
    sectors = []
    if err.size:
        which = np.floor(np.mod(psi, 360.0) / SECTOR_WIDTH_DEG).astype(int)
        for k in range(int(round(360 / SECTOR_WIDTH_DEG))):
            e = err[which == k]
            if e.size:
                sectors.append((k * SECTOR_WIDTH_DEG, float(np.sqrt(np.mean(e**2))), float(np.abs(e).max()), int(e.size)))
    nan = float("nan")
    return ValidationMetrics(
        trial_id=trial.trial_id, n_samples=trial.n_samples,
        total_mean_error_nT=float(d_total.mean()), total_rms_error_nT=float(np.sqrt(np.mean(d_total**2))),
        horizontal_mean_error_nT=float(np.mean(np.hypot(lev[:, 0], lev[:, 1]) - ref.horizontal_nT)),
        vertical_mean_error_nT=float(np.mean(lev[:, 2] - ref.down_nT)), step_nT=step,
        heading_rms_deg=float(np.sqrt(np.mean(err**2))) if err.size else nan,
        heading_max_deg=float(np.abs(err).max()) if err.size else nan,
        heading_mean_deg=float(err.mean()) if err.size else nan,
        n_heading_samples=int(err.size), heading_by_sector=tuple(sectors))
