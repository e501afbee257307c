"""The whole paper method, step by step and end to end (SPEC §4-8).

Each step is a plain function taking trials and the previous step's result, so that an
orchestrator can run and record them one by one; :func:`calibrate` runs them all.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibration.backstep import BackstepResult, BackstepSettings, backstep_corrections
from calibration.coefficients import AXIS_ALIGNED, CoefficientSet
from calibration.errors import CalibrationError, check_range
from calibration.frames import heading_mag_rad
from calibration.gates import GateResult, GateSettings, evaluate_gates
from calibration.legs import Legs, find_legs_decimated
from calibration.reference import ReferenceField, TrackReference, reference_along_track, reference_field, reference_for_trial
from calibration.sphere import MIN_EXCITATION, SphereFit, WindowFit, calibrated_field, sphere_fit, sphere_fit_windows
from calibration.swing import SwingFit, swing_fit_trial
from calibration.validation import ValidationMetrics, validate


@dataclass(frozen=True)
class CalibrationSettings:
    """Everything a calibration run can be told, with the paper's defaults.

    tolerance_nT : back-stepping stops when the return-leg step is within this [nT]
    gps_delay_s : GPS course delay [s]; estimate_gps_delay : estimate it from the data instead
    min_excitation : the smallest accepted per-axis excitation of the spin test [-]
    """

    tolerance_nT: float = 20.0
    max_passes: int = 10
    gps_delay_s: float = 2.0
    estimate_gps_delay: bool = False
    min_excitation: float = MIN_EXCITATION
    swing_max_condition: float = 30.0
    gates: GateSettings = field(default_factory=GateSettings)

    def __post_init__(self):
        check_range("gps_delay_s", self.gps_delay_s, 0.0, 60.0)
        check_range("min_excitation", self.min_excitation, 0.0, 2.0)
        self.backstep_settings()  # validates tolerance_nT and max_passes

    def backstep_settings(self) -> BackstepSettings:
        return BackstepSettings(tolerance_nT=self.tolerance_nT, max_passes=self.max_passes)

    def to_dict(self) -> dict:
        from dataclasses import asdict
        return asdict(self)


@dataclass(frozen=True)
class SphereStep:
    reference: ReferenceField
    fit: SphereFit
    windows: tuple[WindowFit, ...]

    def to_dict(self) -> dict:
        return {"reference": self.reference.to_dict(), "fit": self.fit.to_dict(),
                "windows": [w.to_dict() for w in self.windows]}


@dataclass(frozen=True)
class BackstepStep:
    reference: ReferenceField  # at the run's mid-point
    legs: Legs
    result: BackstepResult
    track: TrackReference | None = None  # the reference at every sample of the run

    def to_dict(self) -> dict:
        return {"reference": self.reference.to_dict(), "legs": self.legs.to_dict(), "result": self.result.to_dict()}


@dataclass(frozen=True)
class CalibrationResult:
    """Every step's result, the final coefficients and the gates."""

    sphere: SphereStep
    backstep: BackstepStep
    swing: SwingFit
    coefficients: CoefficientSet
    validation: ValidationMetrics | None
    validation_is_separate: bool
    gates: tuple[GateResult, ...]

    @property
    def passed(self) -> bool:
        return all(g.passed for g in self.gates)

    @property
    def failed_reasons(self) -> list[str]:
        return [f"{g.name}: {g.reason}" for g in self.gates if not g.passed]

    def to_record(self) -> dict:
        """Every step's outputs as JSON-ready dicts, keyed by the step names the pipeline records."""
        return {
            "sphere_fit": self.sphere.to_dict(),
            "backstep": self.backstep.to_dict(),
            "swing_fit": self.swing.to_dict(),
            "validation": None if self.validation is None else self.validation.to_dict(),
            "gates": [g.to_dict() for g in self.gates],
            "coefficients": self.coefficients.to_document_fields(),
        }

    def quality(self) -> dict:
        return quality_section(self.sphere, self.backstep, self.swing, self.validation, self.gates)

    def document(self, *, vehicle_id: str, trials: dict) -> dict:
        """The SPEC §11 document, without ``version``, ``status`` and ``created_at`` (the store's)."""
        return coefficient_document(vehicle_id=vehicle_id, coefficients=self.coefficients,
                                    reference=self.backstep.reference, quality=self.quality(), trials=trials)


def quality_section(sphere: SphereStep, backstep: BackstepStep, swing: SwingFit,
                    validation: ValidationMetrics | None, gates) -> dict:
    """The document's ``quality`` object: the figures an engineer judges a calibration by."""
    bs = backstep.result
    return {
        "sphere_residual_nT": sphere.fit.residual_rms_nT,
        "excitation": dict(zip("xyz", sphere.fit.excitation)),
        "backstep_passes": len(bs.passes) - 1,
        "backstep_final_step_nT": bs.final_step_nT,
        "backstep_converged": bs.converged,
        "backstep_plausible": bs.plausible,
        "swing_residual_deg": swing.residual_rms_deg,
        "swing_fitted_terms": list(swing.fitted_terms),
        "swing_a_alone_rad": swing.a_alone_rad,
        "validation_heading_rms_deg": None if validation is None else validation.to_dict()["heading_rms_deg"],
        "validation_heading_max_deg": None if validation is None else validation.to_dict()["heading_max_deg"],
        "validation_total_rms_nT": None if validation is None else validation.total_rms_error_nT,
        "gates_passed": all(g.passed for g in gates),
        "gates": [g.to_dict() for g in gates],
    }


def coefficient_document(*, vehicle_id: str, coefficients: CoefficientSet, reference: ReferenceField,
                         quality: dict, trials: dict) -> dict:
    """Assemble a SPEC §11 document (the store adds version, status and created_at)."""
    doc = {"vehicle_id": vehicle_id}
    doc.update(coefficients.to_document_fields())
    doc["reference_field"] = reference.to_dict()
    doc["quality"] = quality
    doc["trials"] = dict(trials)
    return doc


def run_sphere_step(spin, settings: CalibrationSettings | None = None) -> SphereStep:
    """Step 1: the reference at the spin site, the sphere fit and the Table 2 sub-window fits."""
    settings = settings or CalibrationSettings()
    ref = reference_for_trial(spin)
    fit = sphere_fit(spin.mag, ref.total_nT, min_excitation=settings.min_excitation)
    windows = tuple(sphere_fit_windows(spin, ref, min_excitation=settings.min_excitation))
    return SphereStep(ref, fit, windows)


def run_backstep_step(out_and_back, bias, scale, settings: CalibrationSettings | None = None) -> BackstepStep:
    """Step 2: find the legs and iterate the back-stepping corrections."""
    settings = settings or CalibrationSettings()
    track = reference_along_track(out_and_back.time_s, out_and_back.lat_deg, out_and_back.lon_deg)
    legs = find_legs_decimated(out_and_back, lambda t: heading_mag_rad(
        calibrated_field(t.mag, bias, scale), np.radians(t.roll_deg), np.radians(t.pitch_deg)))
    result = backstep_corrections(out_and_back, legs, track, bias, scale, settings.backstep_settings())
    sel = legs.outbound | legs.return_
    mid = np.flatnonzero(sel)[sel.sum() // 2]
    lat, lon = out_and_back.lat_deg[sel], out_and_back.lon_deg[sel]
    ok = np.isfinite(lat) & np.isfinite(lon)
    ref = reference_field(float(np.mean(lat[ok])), float(np.mean(lon[ok])), float(out_and_back.time_s[mid]))
    return BackstepStep(ref, legs, result, track)


def run_swing_step(trial, bias, scale, settings: CalibrationSettings | None = None) -> SwingFit:
    """Step 3: the swinging fit on a trial's straight surface running."""
    settings = settings or CalibrationSettings()
    # The heading is needed only where there is a GPS course to compare it with.
    has_course = trial.gps_valid & np.isfinite(trial.gps_course_deg)
    psi = np.full(trial.n_samples, np.nan)
    psi[has_course] = heading_mag_rad(calibrated_field(trial.mag[has_course], bias, scale),
                                      np.radians(trial.roll_deg[has_course]), np.radians(trial.pitch_deg[has_course]))
    return swing_fit_trial(trial, psi, gps_delay_s=settings.gps_delay_s, estimate_delay=settings.estimate_gps_delay,
                           max_condition=settings.swing_max_condition)


def calibrate(spin, out_and_back, validation_trial=None, settings: CalibrationSettings | None = None) -> CalibrationResult:
    """The paper's method end to end: sphere fit → back-stepping → swing → validation → gates.

    Parameters
    ----------
    spin : TrialData — the calibration spin test
    out_and_back : TrialData — the out-and-back run (also the swing reference)
    validation_trial : TrialData, optional — a separate trial; without one, the out-and-back
        run's own surface segments are used and the gates say so
    settings : CalibrationSettings

    Raises
    ------
    CalibrationError (and its subtypes) when a step cannot be computed from the data.
    """
    settings = settings or CalibrationSettings()
    sphere = run_sphere_step(spin, settings)
    back = run_backstep_step(out_and_back, sphere.fit.bias, sphere.fit.scale, settings)
    bias, scale = back.result.bias, back.result.scale
    swing = run_swing_step(out_and_back, bias, scale, settings)
    coefficients = CoefficientSet(bias, scale, swing.terms, AXIS_ALIGNED, None, swing.gps_delay_s)
    target = validation_trial if validation_trial is not None else out_and_back
    metrics = validate(target, coefficients, back.track if validation_trial is None else None)
    gates = tuple(evaluate_gates(sphere=sphere.fit, backstep=back.result, swing=swing, validation=metrics,
                                 validation_is_separate=validation_trial is not None, settings=settings.gates))
    return CalibrationResult(sphere, back, swing, coefficients, metrics, validation_trial is not None, gates)
