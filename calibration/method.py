"""The whole paper method, step by step and end to end (docs/method.md §4-8).

Each step is a plain function taking trials and the previous step's result, so that an
orchestrator can run and record them one by one; :func:`calibrate` runs them all.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from functools import cached_property

import numpy as np

from calibration import full as full_model
from calibration import record as R
from calibration.backstep import BackstepResult, BackstepSettings, backstep_corrections
from calibration.coefficients import AXIS_ALIGNED, FULL, MODELS, CoefficientSet
from calibration.current import (compensated_trial, nominal_currents_a, select_current_channels, sphere_current_fit,
                                 with_nominal)
from calibration.errors import CalibrationError, ParameterError, check_range
from calibration.frames import AttitudeTrig, heading_mag_rad, heading_of_level_field_rad
from calibration.full import _underway_mask, compare_models, current_corrected_course
from calibration.gates import (GateResult, GateSettings, evaluate_backstep_level_gates, evaluate_full_gates,
                               evaluate_gates, failed_gate_reasons)
from calibration.legs import Legs, find_legs_decimated
from calibration.names import LevelName
from calibration.reference import (ReferenceField, TrackReference, filled_positions_deg, trial_track_reference,
                                   reference_field, reference_for_trial)
from calibration.sphere import MIN_EXCITATION, SphereFit, WindowFit, calibrated_field, sphere_fit, sphere_fit_windows
from calibration.swing import HeadingReference, SwingFit, heading_reference, swing_fit_trial
from calibration.validation import LevelledField, ValidationMetrics, levelled_field, validate


@dataclass(frozen=True)
class CalibrationSettings:
    """Everything a calibration run can be told, with the paper's defaults.

    tolerance_nT : back-stepping stops when the return-leg step is within this [nT]
    gps_delay_s : GPS course delay [s]; estimate_gps_delay : estimate it from the data instead
    min_excitation : the smallest accepted per-axis excitation of the spin test [-]
    estimate_currents : the paper's model with the thruster-current term (issue 16): the sphere
        fit estimates cₖ jointly with b and s on the spin test's thruster steps
        (:func:`calibration.current.sphere_current_fit`), and back-stepping and the swing run on
        the compensated readings, so the return-leg step is measured after compensation
    min_current_excitation_a : a channel is estimated only if its current varies this much [A]
    """

    tolerance_nT: float = 20.0
    max_passes: int = 10
    gps_delay_s: float = 2.0
    estimate_gps_delay: bool = False
    min_excitation: float = MIN_EXCITATION
    swing_max_condition: float = 30.0
    gates: GateSettings = field(default_factory=GateSettings)
    estimate_currents: bool = False
    min_current_excitation_a: float = 0.5

    def __post_init__(self):
        check_range("gps_delay_s", self.gps_delay_s, 0.0, 60.0)
        check_range("min_excitation", self.min_excitation, 0.0, 2.0)
        self.backstep_settings()  # validates tolerance_nT and max_passes

    def backstep_settings(self) -> BackstepSettings:
        return BackstepSettings(tolerance_nT=self.tolerance_nT, max_passes=self.max_passes)

    def to_dict(self) -> dict:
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
    current: dict | None = None  # the current-compensation record (issue 16), None when not asked
    state: "MethodState | None" = field(default=None, repr=False, compare=False)  # what the steps computed

    @property
    def passed(self) -> bool:
        return all(g.passed for g in self.gates)

    @property
    def failed_reasons(self) -> list:
        """The reasons (:class:`calibration.reasons.Reason`) the gates reject it for."""
        return failed_gate_reasons(self.gates)

    def to_record(self) -> dict:
        """Every step's outputs as JSON, keyed by step name: those of :func:`run_record` (the
        record the pipeline stores), and the current-compensation record when asked for."""
        record = {s.step: R.record_json(s.outputs) for s in run_record(self, vehicle_id="-").steps}
        return record if self.current is None else dict(record, current_comp=self.current)

    def quality(self) -> dict:
        q = quality_section(self.sphere, self.backstep, self.swing, self.validation, self.gates)
        if self.current is not None:
            q["current_channels_estimated"] = list(self.current["estimated"])
            q["current_notes"] = list(self.current["notes"])
        return q

    def document(self, *, vehicle_id: str, trials: dict) -> dict:
        """The coefficient document (docs/coefficient-document.md), without ``version``, ``status`` and ``created_at`` (the store's)."""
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
                         quality: dict, trials: dict, raw_units: str | None = None, level: str | None = None,
                         sensor_id: str | None = None, run_id: str | None = None) -> dict:
    """Assemble a coefficient document (docs/coefficient-document.md), whole: the store adds only
    version, status and created_at.

    raw_units : the units of the raw readings the coefficients apply to — the trials' units as
        fitted (``nT`` for any physical unit, or ``counts``); recorded as ``raw_units`` when given.
    """
    doc = {"vehicle_id": vehicle_id}
    if raw_units is not None:
        doc["raw_units"] = raw_units
    doc.update(coefficients.to_document_fields())
    doc["reference_field"] = reference.to_dict()
    doc["quality"] = quality
    doc["trials"] = dict(trials)
    for name, value in (("run_id", run_id), ("level", level), ("sensor_id", sensor_id)):
        if value is not None:  # the run that made it, its level (calibration.levels), its magnetometer
            doc[name] = str(value)
    return doc


def run_sphere_step(spin, settings: CalibrationSettings | None = None) -> SphereStep:
    """Step 1: the reference at the spin site, the sphere fit and the Table 2 sub-window fits."""
    settings = settings or CalibrationSettings()
    ref = reference_for_trial(spin)
    fit = sphere_fit(spin.mag, ref.total_nT, min_excitation=settings.min_excitation)
    windows = tuple(sphere_fit_windows(spin, ref, min_excitation=settings.min_excitation))
    return SphereStep(ref, fit, windows)


def run_backstep_step(out_and_back, bias, scale, settings: CalibrationSettings | None = None, *,
                      track: TrackReference | None = None, attitude: AttitudeTrig | None = None) -> BackstepStep:
    """Step 2: find the legs and iterate the back-stepping corrections.

    track, attitude : the IGRF along the run (:func:`calibration.reference.reference_along_track`)
    and its roll and pitch trigonometry (:class:`calibration.frames.AttitudeTrig`), when the
    caller has them (computed otherwise)."""
    settings = settings or CalibrationSettings()
    track = track or trial_track_reference(out_and_back)
    legs = find_legs_decimated(out_and_back, lambda t: heading_mag_rad(
        calibrated_field(t.mag, bias, scale), np.radians(t.roll_deg), np.radians(t.pitch_deg)))
    result = backstep_corrections(out_and_back, legs, track, bias, scale, settings.backstep_settings(),
                                  attitude=attitude)
    sel = legs.outbound | legs.return_
    mid = np.flatnonzero(sel)[sel.sum() // 2]
    # The legs' mean position, dives included (no fix under water: filled between the fixes).
    lat, lon = filled_positions_deg(out_and_back.time_s, out_and_back.lat_deg, out_and_back.lon_deg,
                                    out_and_back.site_deg)
    ref = reference_field(float(np.mean(lat[sel])), float(np.mean(lon[sel])), float(out_and_back.time_s[mid]))
    return BackstepStep(ref, legs, result, track)


def run_swing_step(trial, bias, scale, settings: CalibrationSettings | None = None, *,
                   attitude: AttitudeTrig | None = None) -> SwingFit:
    """Step 3: the swinging fit on a trial's straight surface running.

    attitude : the trial's roll and pitch trigonometry (:class:`calibration.frames.AttitudeTrig`),
    when the caller has it (computed for the samples with a course otherwise)."""
    settings = settings or CalibrationSettings()
    # The heading is needed only where there is a GPS course to compare it with.
    has_course = trial.gps_valid & np.isfinite(trial.gps_course_deg)
    att = attitude.select(has_course) if attitude is not None else AttitudeTrig.of_deg(
        trial.roll_deg[has_course], trial.pitch_deg[has_course])
    psi = np.full(trial.n_samples, np.nan)
    psi[has_course] = heading_of_level_field_rad(att.level_field(calibrated_field(trial.mag[has_course], bias, scale)))
    return swing_fit_trial(trial, psi, gps_delay_s=settings.gps_delay_s, estimate_delay=settings.estimate_gps_delay,
                           max_condition=settings.swing_max_condition)


def calibrate(spin, out_and_back, validation_trial=None, settings: CalibrationSettings | None = None) -> CalibrationResult:
    """The paper's method end to end: sphere fit → back-stepping → swing → validation → gates
    (:data:`PAPER_STEPS`, run by :func:`run_steps`).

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
    method = MethodSettings(settings or CalibrationSettings(), AXIS_ALIGNED)
    state = run_steps(PAPER_STEPS, MethodState(MethodTrials(spin, out_and_back, validation_trial), method), method)
    return state.paper_result()


def _paper_current_comp(spin, out_and_back, sphere: SphereStep, settings: CalibrationSettings):
    """The current channels for the paper's model: (CurrentChannel tuple, JSON record).

    The axis-aligned option estimates cₖ on the spin test only (thruster steps at several
    headings), so a channel the spin test does not log, or whose current does not vary there,
    is left out with a note.
    """
    present = [n for n in out_and_back.currents if n in spin.currents]
    notes = [f"current channel {n} not estimated by the axis-aligned model: the spin test does not log it "
             "(its option estimates the compensation from the spin test's thruster steps)"
             for n in out_and_back.currents if n not in spin.currents]
    selection = select_current_channels({n: spin.currents[n] for n in present},
                                        min_excitation_a=settings.min_current_excitation_a)
    notes += selection.notes
    record = {"model": AXIS_ALIGNED, "estimated": list(selection.estimated), "notes": notes,
              "selection": selection.to_dict(), "channels": []}
    if not selection.estimated:
        return (), record
    fit = sphere_current_fit(spin.mag, spin.currents, sphere.reference.total_nT, bias=sphere.fit.bias,
                             scale=sphere.fit.scale, channel_names=selection.estimated)
    try:
        uw = _underway_mask(out_and_back, 0.5)
    except CalibrationError:
        uw = None
    comp = with_nominal(fit.channels, nominal_currents_a(out_and_back, selection.estimated, uw))
    record["channels"] = [c.to_dict() for c in comp]
    record["sphere_residual_nT"] = fit.residual_rms_nT
    return comp, record


# --------------------------------------------------------------------------------------------
# Both models: the paper's and the ``full`` one (issue 8), and the choice between them
# --------------------------------------------------------------------------------------------

#: Values of the ``models`` setting: fit both and publish the better, or one model only.
MODEL_CHOICES = ("both", *MODELS)


def check_models(models: str) -> str:
    if models not in MODEL_CHOICES:
        raise ParameterError(f"models must be one of {', '.join(MODEL_CHOICES)}, got {models!r}")
    return models


@dataclass(frozen=True)
class FullStep:
    """The ``full`` model's fit, its coefficients, its validation and its gates.

    validation is measured against the GPS course corrected for the water current the fit
    estimated on the out-and-back run (``current_corrected``): the full model's swing terms
    are fitted against that course, so the raw course would charge the current to the model.
    The current is assumed the same on the validation trial (same water, same day).
    """

    fit: object  # calibration.full.FullFit
    coefficients: CoefficientSet
    validation: ValidationMetrics | None
    validation_is_separate: bool
    gates: tuple[GateResult, ...]
    current_corrected: bool = True
    # The trial it was validated on (its course corrected for the current) and that trial's
    # heading reference: choose_model validates the paper's model on the same ones; and the
    # full coefficients' levelled field there, for the comparison with the champion.
    validation_target: object = field(default=None, repr=False, compare=False)
    heading_ref: HeadingReference | None = field(default=None, repr=False, compare=False)
    validation_field: LevelledField | None = field(default=None, repr=False, compare=False)

    @property
    def passed(self) -> bool:
        return all(g.passed for g in self.gates)

    def to_dict(self) -> dict:
        """The ``full_fit`` step's outputs: the fit, its validation and gates, the coefficients."""
        return {"fit": self.fit.to_dict(), "coefficients": self.coefficients.to_document_fields(),
                "validation": None if self.validation is None else self.validation.to_dict(),
                "validation_is_separate": self.validation_is_separate,
                "validation_course_corrected_for_current": self.current_corrected,
                "gates": [g.to_dict() for g in self.gates]}

    def quality(self) -> dict:
        return full_quality_section(self)


def full_quality_section(full: FullStep) -> dict:
    """The document's ``quality`` object for the ``full`` model."""
    fit = full.fit
    v = None if full.validation is None else full.validation.to_dict()
    sigmas = [s for _, s in fit.heading_sigma_by_sector_deg]
    return {
        "model": FULL,
        "full_fit_converged": bool(fit.converged),
        "full_fit_nfev": int(fit.nfev),
        "bias_at_rest": [float(x) for x in fit.bias],
        "site_total_nT": fit.site_total_nT,
        "site_vertical_nT": fit.site_vertical_nT,
        "current_north_mps": fit.current_north_mps,
        "current_east_mps": fit.current_east_mps,
        "gps_delay_s": fit.gps_delay_s,
        "blocks": {b.name: {"sigma": b.sigma, "rms": b.rms, "outlier_fraction": b.outlier_fraction, "unit": b.unit}
                   for b in fit.blocks},
        "predicted_heading_sigma_max_deg": max(sigmas) if sigmas else None,
        "predicted_heading_sigma_by_sector_deg": [{"sector_start_deg": s, "sigma_deg": x}
                                                  for s, x in fit.heading_sigma_by_sector_deg],
        "swing_residual_deg": None if fit.swing is None else fit.swing.residual_rms_deg,
        "validation_course_corrected_for_current": full.current_corrected,
        "current_channels_estimated": [c.name for c in getattr(fit, "current_comp", ())],
        "current_notes": [] if getattr(fit, "current_selection", None) is None else fit.current_selection.notes,
        "validation_heading_rms_deg": None if v is None else v["heading_rms_deg"],
        "validation_heading_max_deg": None if v is None else v["heading_max_deg"],
        "validation_total_rms_nT": None if v is None else v["total_rms_error_nT"],
        "gates_passed": full.passed,
        "gates": [g.to_dict() for g in full.gates],
    }


def validation_reference(trial, fit):
    """The trial whose GPS course the models are validated against: with the ``full`` fit,
    corrected for the water current it estimated (the heading, not the course over ground)."""
    if fit is None:
        return trial
    known = fit.course_through_water.trial_for(trial) if fit.course_through_water is not None else None
    return known if known is not None else current_corrected_course(trial, fit.current_north_mps,
                                                                     fit.current_east_mps)


def run_full_step(spin, out_and_back, validation_trial=None, *, track=None, fit_settings=None,
                  settings: CalibrationSettings | None = None, validation_track: TrackReference | None = None,
                  attitude: AttitudeTrig | None = None, run_attitude: AttitudeTrig | None = None) -> FullStep:
    """The ``full`` model: fit (calibration/full.py), validation and its gates.

    track : TrackReference of the out-and-back run (the back-stepping's, to reuse it)
    validation_track, attitude : TrackReference and AttitudeTrig of the separate validation trial
        (the attitude: of the run without one), to reuse them
    run_attitude : AttitudeTrig of the out-and-back run, to reuse it

    Raises CalibrationError when the trials cannot support the fit.
    """
    settings = settings or CalibrationSettings()
    fit = full_model.full_fit(spin, out_and_back, settings=fit_settings, track=track, attitude=run_attitude)
    coefficients = fit.coefficients()
    separate = validation_trial is not None
    target = validation_reference(validation_trial if separate else out_and_back, fit)
    heading_ref = heading_reference(target, coefficients.gps_delay_s)
    levelled = levelled_field(target, coefficients, attitude)
    metrics = validate(target, coefficients, validation_track if separate else track, heading_ref, field=levelled)
    gates = tuple(evaluate_full_gates(fit, metrics, separate, settings.gates))
    return FullStep(fit, coefficients, metrics, separate, gates, True, target, heading_ref, levelled)


@dataclass(frozen=True)
class ModelChoice:
    """Which model is published and why.

    metrics : model name → ValidationMetrics on the common reference (the GPS course corrected
    for the full fit's current when there is a full fit); gates_passed : model → bool.
    """

    chosen: str
    reason: str
    metrics: dict
    gates_passed: dict
    full_error: str | None = None
    models: str = "both"

    def to_dict(self) -> dict:
        """The ``choose_model`` step's outputs."""
        out = {"chosen": self.chosen, "reason": self.reason, "models": self.models, "full_error": self.full_error}
        for name in (AXIS_ALIGNED, FULL):
            m = self.metrics.get(name)
            if m is None:
                out[name] = None if name not in self.gates_passed else {"gates_passed": self.gates_passed[name]}
                continue
            d = m.to_dict()
            out[name] = {"heading_rms_deg": d["heading_rms_deg"], "heading_max_deg": d["heading_max_deg"],
                         "total_rms_error_nT": d["total_rms_error_nT"], "n_heading_samples": d["n_heading_samples"],
                         "heading_by_sector": d["heading_by_sector"],
                         "gates_passed": self.gates_passed.get(name)}
        return out


def _fmt_deg(v) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.2f}°"


def choose_model(*, paper_coefficients: CoefficientSet, paper_validation: ValidationMetrics | None,
                 paper_gates, full: FullStep | None, full_error: str | None = None, validation_target=None,
                 track=None, models: str = "both", paper_field: LevelledField | None = None) -> ModelChoice:
    """Choose the model to publish.

    Rule: a model whose gates all pass beats one whose gates fail; between models alike in
    that, the one that validates better (:func:`calibration.full.compare_models`: lower
    validation heading RMS, then |H| RMS, ties to the axis-aligned). Both are measured on the
    same reference: the validation trial (``validation_target``; the out-and-back run with its
    ``track`` when there is none) with its GPS course corrected for the full fit's current.
    Without a full fit (refused, or ``models="axis-aligned"``) the paper's model is chosen; with
    ``models="full"`` the full model is chosen whenever its fit succeeded.

    paper_field : the paper's model's :class:`calibration.validation.LevelledField` on the
    validation target's readings (its validation step's), when the caller has it: only the
    course it is measured against differs here.
    """
    check_models(models)
    paper_ok = all(g.passed for g in paper_gates)
    if full is None:
        why = (f"the full fit was refused ({full_error}); the paper's model is used alone" if full_error
               else f"models={models!r}: only the paper's model was fitted")
        metrics = {} if paper_validation is None else {AXIS_ALIGNED: paper_validation}
        return ModelChoice(AXIS_ALIGNED, why, metrics, {AXIS_ALIGNED: paper_ok}, full_error, models)
    paper_metrics = paper_validation
    if validation_target is not None:
        # The full step's corrected trial and heading reference, when it kept them (the same
        # trial: recomputing them is a pass over every sample for nothing).
        target = full.validation_target
        if target is None:
            target = validation_reference(validation_target, full.fit)
        paper_metrics = validate(target, paper_coefficients, track, full.heading_ref, field=paper_field)
    metrics = {AXIS_ALIGNED: paper_metrics, FULL: full.validation}
    passed = {AXIS_ALIGNED: paper_ok, FULL: full.passed}
    figures = (f"validation heading RMS {_fmt_deg(paper_metrics.heading_rms_deg)} (axis-aligned) against "
               f"{_fmt_deg(full.validation.heading_rms_deg)} (full), GPS course corrected for the "
               f"{np.hypot(full.fit.current_north_mps, full.fit.current_east_mps):.2f} m/s current; |H| RMS "
               f"{paper_metrics.total_rms_error_nT:.1f} against {full.validation.total_rms_error_nT:.1f} nT")
    if models == FULL:
        return ModelChoice(FULL, f"models='full': the full model is published; {figures}", metrics, passed,
                           None, models)
    candidates = [k for k in metrics if passed[k]] or list(metrics)
    chosen = compare_models({k: metrics[k] for k in candidates})
    if len(candidates) == 1:
        other = AXIS_ALIGNED if chosen == FULL else FULL
        why = f"{chosen}: the only model whose gates pass ({other} fails them); {figures}"
    else:
        verdict = "every gate passes for both" if paper_ok else "both fail gates"
        why = f"{chosen} validates better ({verdict}): {figures}"
    return ModelChoice(chosen, why, metrics, passed, None, models)


@dataclass(frozen=True)
class BothResult:
    """The paper's calibration, the full model's (or why it was refused) and the choice."""

    paper: CalibrationResult
    full: FullStep | None
    full_error: str | None
    choice: ModelChoice
    state: "MethodState | None" = field(default=None, repr=False, compare=False)  # what the steps computed

    @property
    def chosen(self) -> str:
        return self.choice.chosen

    @property
    def coefficients(self) -> CoefficientSet:
        return self.full.coefficients if self.chosen == FULL else self.paper.coefficients

    @property
    def gates(self) -> tuple[GateResult, ...]:
        return self.full.gates if self.chosen == FULL else self.paper.gates

    @property
    def passed(self) -> bool:
        return all(g.passed for g in self.gates)

    def quality(self) -> dict:
        q = self.full.quality() if self.chosen == FULL else self.paper.quality()
        q["model_choice"] = self.choice.to_dict()
        return q

    def to_record(self) -> dict:
        """The paper's step outputs plus ``full_fit`` and ``choose_model``, and the chosen
        model's ``coefficients``: those of :func:`run_record`."""
        record = {s.step: R.record_json(s.outputs) for s in run_record(self, vehicle_id="-").steps}
        return record if self.paper.current is None else dict(record, current_comp=self.paper.current)

    def document(self, *, vehicle_id: str, trials: dict, raw_units: str | None = None) -> dict:
        """The chosen model's docs/coefficient-document.md document (without version, status, created_at)."""
        return coefficient_document(vehicle_id=vehicle_id, coefficients=self.coefficients,
                                    reference=self.paper.backstep.reference, quality=self.quality(), trials=trials,
                                    raw_units=raw_units)


def calibrate_both(spin, out_and_back, validation_trial=None, settings: CalibrationSettings | None = None, *,
                   models: str = "both", fit_settings=None) -> BothResult:
    """Both models end to end, and the one to publish (issue 8): every step of
    :func:`method_steps` run by :func:`run_steps`.

    The paper's method (:data:`PAPER_STEPS`), then the ``full`` model (:func:`full_fit_step`,
    reusing the back-stepping's IGRF track), then :func:`choose_model`. A full fit the data
    cannot support (CalibrationError) leaves the paper's model alone, with the reason recorded.

    models : "both" (default), "axis-aligned" (the full fit is skipped) or "full" (published
        whenever its fit succeeds)
    fit_settings : FullFitSettings

    Raises CalibrationError when the paper's method cannot be computed from the data.
    """
    method = MethodSettings(settings or CalibrationSettings(), check_models(models), fit_settings)
    state = run_steps(method_steps(method), MethodState(MethodTrials(spin, out_and_back, validation_trial), method),
                      method)
    return state.both_result()


# --------------------------------------------------------------------------------------------
# The method as one ordered list of named steps (issue 14 item 2)
#
# Every step is a plain function ``(MethodState, MethodSettings) -> MethodState``: it reads what
# the steps before it computed and returns the state with its own result added. ``calibrate``,
# ``calibrate_both`` and the Prefect flow ``calibrate`` (at level swing) all run the same list; the flow
# runs each step as one task and records what :attr:`Step.inputs` and :attr:`Step.outputs` give.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MethodTrials:
    """The trials of one calibration (TrialData each; ``validation`` None without a separate one)."""

    calibration: object
    out_and_back: object
    validation: object = None

    @property
    def validation_is_separate(self) -> bool:
        return self.validation is not None

    @property
    def validation_target(self):
        """The trial the coefficients are validated on: the validation trial, else the run itself."""
        return self.out_and_back if self.validation is None else self.validation

    @cached_property
    def out_and_back_track(self) -> TrackReference:
        """The IGRF field along the out-and-back run (eq. 1; :func:`calibration.reference.reference_along_track`),
        computed on first use: the back-stepping, the full fit and the validations on the run share it."""
        return trial_track_reference(self.out_and_back)

    @cached_property
    def validation_track(self) -> TrackReference:
        """The IGRF field along :attr:`validation_target` (the run's own without a validation trial),
        computed on first use and shared by every validation on it and the champion comparison."""
        if self.validation is None:
            return self.out_and_back_track
        return trial_track_reference(self.validation)

    @cached_property
    def out_and_back_attitude(self) -> AttitudeTrig:
        """The roll and pitch trigonometry of the out-and-back run (eq. 23), computed on first use:
        the back-stepping and the validations on the run share it."""
        return AttitudeTrig.of_deg(self.out_and_back.roll_deg, self.out_and_back.pitch_deg)

    @cached_property
    def validation_attitude(self) -> AttitudeTrig:
        """The roll and pitch trigonometry of :attr:`validation_target` (eq. 23), computed on first
        use and shared by every validation on it (both models', the comparison with the champion)."""
        if self.validation is None:
            return self.out_and_back_attitude
        return AttitudeTrig.of_deg(self.validation.roll_deg, self.validation.pitch_deg)


@dataclass(frozen=True)
class MethodSettings:
    """What the whole method is told: the numerics' settings, the models to fit
    (:data:`MODEL_CHOICES`) and the full fit's settings (``FullFitSettings``, None for its defaults)."""

    calibration: CalibrationSettings = field(default_factory=CalibrationSettings)
    models: str = "both"
    fit_settings: object = None

    def __post_init__(self):
        check_models(self.models)


@dataclass(frozen=True)
class MethodState:
    """What the steps have computed so far; each step returns a copy with its result added.

    trials : the trials as given; fitted : the spin test and the run as fitted — compensated for
    the thruster currents when ``estimate_currents`` is asked (issue 16), else ``trials``.
    full_refusal : (exception type name, message) when the data could not support the full fit.
    validation_field : the paper's model's LevelledField on the validation target, from its
    validation step, for :func:`choose_model` (which measures it again against the course
    through the water) and the comparison with the champion.
    """

    trials: MethodTrials
    settings: MethodSettings = field(default_factory=MethodSettings)
    fitted: MethodTrials | None = None
    sphere: SphereStep | None = None
    current_comp: tuple = ()
    current: dict | None = None
    backstep: BackstepStep | None = None
    swing: SwingFit | None = None
    coefficients: CoefficientSet | None = None  # the paper's model
    validation: ValidationMetrics | None = None
    gates: tuple[GateResult, ...] = ()
    full: FullStep | None = None
    full_refusal: tuple[str, str] | None = None
    choice: ModelChoice | None = None
    validation_field: LevelledField | None = field(default=None, repr=False, compare=False)

    @property
    def full_error(self) -> str | None:
        """Why the full fit was refused ("Type: message"), None when it was not."""
        return None if self.full_refusal is None else f"{self.full_refusal[0]}: {self.full_refusal[1]}"

    def paper_result(self) -> CalibrationResult:
        """The paper's model as :func:`calibrate` returns it (after :data:`PAPER_STEPS`)."""
        return CalibrationResult(self.sphere, self.backstep, self.swing, self.coefficients, self.validation,
                                 self.trials.validation_is_separate, self.gates, self.current, self)

    def both_result(self) -> BothResult:
        """Both models and the choice, as :func:`calibrate_both` returns them (after every step)."""
        return BothResult(self.paper_result(), self.full, self.full_error, self.choice, self)


def sphere_step(state: MethodState, settings: MethodSettings) -> MethodState:
    """Step 1 (docs/method.md §4): the sphere fit on the spin test; with ``estimate_currents``, the
    thruster-current compensation estimated on it and the fit repeated on the compensated
    readings (the later paper steps then run on the compensated trials)."""
    spin, run = state.trials.calibration, state.trials.out_and_back
    sphere = run_sphere_step(spin, settings.calibration)
    comp, current = (), None
    if settings.calibration.estimate_currents:
        comp, current = _paper_current_comp(spin, run, sphere, settings.calibration)
        if comp:
            spin, run = compensated_trial(spin, comp), compensated_trial(run, comp)
            sphere = run_sphere_step(spin, settings.calibration)
    fitted = MethodTrials(spin, run, state.trials.validation)
    return replace(state, fitted=fitted, sphere=sphere, current_comp=comp, current=current)


def backstep_step(state: MethodState, settings: MethodSettings) -> MethodState:
    """Step 2 (docs/method.md §6): the legs and the back-stepping corrections from the sphere fit's b, s."""
    # The compensated run (issue 16) has the run's own track: only the readings differ.
    back = run_backstep_step(state.fitted.out_and_back, state.sphere.fit.bias, state.sphere.fit.scale,
                             settings.calibration, track=state.trials.out_and_back_track,
                             attitude=state.trials.out_and_back_attitude)
    return replace(state, backstep=back)


def swing_step(state: MethodState, settings: MethodSettings) -> MethodState:
    """Step 3 (docs/method.md §7): the swinging fit on the run with the back-stepped b, s."""
    back = state.backstep.result
    return replace(state, swing=run_swing_step(state.fitted.out_and_back, back.bias, back.scale, settings.calibration,
                                               attitude=state.trials.out_and_back_attitude))


def paper_coefficients(state: MethodState) -> CoefficientSet:
    """The paper's model from the back-stepping and the swing fit (and the current compensation)."""
    back, swing = state.backstep.result, state.swing
    return CoefficientSet(back.bias, back.scale, swing.terms, AXIS_ALIGNED, None, swing.gps_delay_s,
                          state.current_comp)


def validation_step(state: MethodState, settings: MethodSettings) -> MethodState:
    """Step 4 (docs/method.md §8): the paper's coefficients on the validation trial, or on the run's own
    surface segments (already compensated, with the back-stepping's track) when there is none."""
    coefficients = paper_coefficients(state)
    t = state.trials
    if t.validation_is_separate:
        target, applied, heading_ref = t.validation, coefficients, None
    else:
        # The swing fit's heading reference: the same trial (the paper's model has its delay).
        target, applied = state.fitted.out_and_back, coefficients.without_current_comp()
        heading_ref = state.swing.heading_ref
    levelled = levelled_field(target, applied, t.validation_attitude)
    metrics = validate(target, applied, t.validation_track, heading_ref, field=levelled)
    return replace(state, coefficients=coefficients, validation=metrics, validation_field=levelled)


def gates_step(state: MethodState, settings: MethodSettings) -> MethodState:
    """Step 5 (docs/method.md §8): the paper's model's quality gates."""
    gates = tuple(evaluate_gates(sphere=state.sphere.fit, backstep=state.backstep.result, swing=state.swing,
                                 validation=state.validation,
                                 validation_is_separate=state.trials.validation_is_separate,
                                 settings=settings.calibration.gates))
    return replace(state, gates=gates)


def full_fit_step(state: MethodState, settings: MethodSettings) -> MethodState:
    """The ``full`` model (issue 8) on the trials as given, reusing the back-stepping's IGRF
    track; a fit the data cannot support is recorded as ``full_refusal``, not raised."""
    t = state.trials
    try:
        full = run_full_step(t.calibration, t.out_and_back, t.validation, track=state.backstep.track,
                             fit_settings=settings.fit_settings, settings=settings.calibration,
                             validation_track=t.validation_track if t.validation_is_separate else None,
                             attitude=t.validation_attitude, run_attitude=t.out_and_back_attitude)
    except CalibrationError as e:
        return replace(state, full=None, full_refusal=(type(e).__name__, str(e)))
    return replace(state, full=full, full_refusal=None)


def choose_model_step(state: MethodState, settings: MethodSettings) -> MethodState:
    """The model to publish (:func:`choose_model`), both measured on the same reference."""
    t = state.trials
    choice = choose_model(paper_coefficients=state.coefficients, paper_validation=state.validation,
                          paper_gates=state.gates, full=state.full, full_error=state.full_error,
                          validation_target=t.validation_target,
                          track=t.validation_track, models=settings.models,
                          paper_field=state.validation_field)
    return replace(state, choice=choice)


# What each step records: its inputs (known before it runs, so a refusal records them too) and
# its outputs, as the typed records of calibration/record.py (read from the results' own
# ``to_dict``, so a result that no longer fits its record type fails here, where it is made).

def _sphere_inputs(state: MethodState, settings: MethodSettings) -> R.SphereInputs:
    spin = state.trials.calibration
    return R.SphereInputs(spin.trial_id, float(settings.calibration.min_excitation), int(spin.n_samples))


def _backstep_inputs(state: MethodState, settings: MethodSettings) -> R.BackstepInputs:
    run, fit = state.trials.out_and_back, state.sphere.fit
    return R.BackstepInputs(run.trial_id, tuple(map(float, fit.bias)), tuple(map(float, fit.scale)),
                            float(settings.calibration.tolerance_nT), int(settings.calibration.max_passes),
                            int(run.n_samples))


def _swing_inputs(state: MethodState, settings: MethodSettings) -> R.SwingInputs:
    back = state.backstep.result
    return R.SwingInputs(state.trials.out_and_back.trial_id, tuple(map(float, back.bias)),
                         tuple(map(float, back.scale)), float(settings.calibration.gps_delay_s),
                         bool(settings.calibration.estimate_gps_delay))


def _validation_inputs(state: MethodState, settings: MethodSettings) -> R.ValidationInputs:
    return R.ValidationInputs(state.trials.validation_target.trial_id, state.trials.validation_is_separate,
                              R.read_as(R.CoefficientsRecord, paper_coefficients(state).to_document_fields()))


def _gates_inputs(state: MethodState, settings: MethodSettings) -> R.GatesInputs:
    return R.GatesInputs(settings.calibration.gates)


def _full_inputs(state: MethodState, settings: MethodSettings) -> R.FullInputs:
    t = state.trials
    return R.FullInputs(t.calibration.trial_id, t.out_and_back.trial_id, t.validation_target.trial_id,
                        t.validation_is_separate)


def _choose_inputs(state: MethodState, settings: MethodSettings) -> R.ChoiceInputs:
    t = state.trials
    return R.ChoiceInputs(settings.models, t.validation_target.trial_id, t.validation_is_separate)


def _sphere_outputs(state: MethodState) -> R.SphereOutputs:
    return R.read_as(R.SphereOutputs, state.sphere.to_dict(), "sphere_fit")


def _backstep_outputs(state: MethodState) -> R.BackstepOutputs:
    return R.read_as(R.BackstepOutputs, state.backstep.to_dict(), "backstep")


def _swing_outputs(state: MethodState) -> R.SwingRecord:
    return R.read_as(R.SwingRecord, state.swing.to_dict(), "swing_fit")


def _validation_outputs(state: MethodState) -> R.ValidationRecord:
    return R.read_as(R.ValidationRecord, state.validation.to_dict(), "validation")


def _gates_outputs(state: MethodState) -> tuple[GateResult, ...]:
    return tuple(state.gates)


def _full_outputs(state: MethodState) -> R.FullOutputs | R.StepRefusal:
    if state.full is None:
        return R.StepRefusal(state.full_refusal[1], state.full_refusal[0])
    return R.read_as(R.FullOutputs, state.full.to_dict(), "full_fit")


def _choose_outputs(state: MethodState) -> R.ChoiceRecord:
    return R.read_as(R.ChoiceRecord, state.choice.to_dict(), "choose_model")


def _always(settings: MethodSettings) -> bool:
    return True


def _fits_full(settings: MethodSettings) -> bool:
    return settings.models != AXIS_ALIGNED


@dataclass(frozen=True)
class Step:
    """One named step of the method.

    run : (MethodState, MethodSettings) → MethodState, raising CalibrationError on a refusal
    inputs : what the step is given, recorded before it runs → its calibration.record type
    outputs : what it computed, recorded after → its calibration.record type
        (:data:`calibration.record.STEP_TYPES`; :func:`calibration.record.record_json` for JSON)
    applies : whether the step runs under the given settings (the full fit not with
        ``models="axis-aligned"``)
    """

    name: str
    run: object
    inputs: object
    outputs: object
    applies: object = _always


#: The paper's method (docs/method.md §4-8), in order.
PAPER_STEPS = (
    Step("sphere_fit", sphere_step, _sphere_inputs, _sphere_outputs),
    Step("backstep", backstep_step, _backstep_inputs, _backstep_outputs),
    Step("swing_fit", swing_step, _swing_inputs, _swing_outputs),
    Step("validation", validation_step, _validation_inputs, _validation_outputs),
    Step("gates", gates_step, _gates_inputs, _gates_outputs),
)

#: Every step of a calibration: the paper's method, the full model and the choice (issue 8).
STEPS = PAPER_STEPS + (
    Step("full_fit", full_fit_step, _full_inputs, _full_outputs, _fits_full),
    Step("choose_model", choose_model_step, _choose_inputs, _choose_outputs),
)


# --------------------------------------------------------------------------------------------
# The ``backstep`` level (issue 17): the method up to the back-stepping convergence, no swing
# --------------------------------------------------------------------------------------------

def backstep_level_coefficients(state: MethodState, settings: MethodSettings) -> CoefficientSet:
    """The back-stepped b, s without swing terms (all zero), and the current compensation."""
    back = state.backstep.result
    return CoefficientSet(back.bias, back.scale, model=AXIS_ALIGNED, gps_delay_s=settings.calibration.gps_delay_s,
                          current_comp=state.current_comp)


def backstep_level_validation_step(state: MethodState, settings: MethodSettings) -> MethodState:
    """Validation of the back-stepped coefficients (docs/method.md §8): on the validation trial,
    else on the run's own segments (with the back-stepping's track); the heading against GPS
    course wherever the target has it."""
    coefficients = backstep_level_coefficients(state, settings)
    t = state.trials
    if t.validation_is_separate:
        metrics = validate(t.validation, coefficients, t.validation_track, attitude=t.validation_attitude)
    else:
        metrics = validate(state.fitted.out_and_back, coefficients.without_current_comp(), t.validation_track,
                           attitude=t.validation_attitude)
    return replace(state, coefficients=coefficients, validation=metrics)


def backstep_level_gates_step(state: MethodState, settings: MethodSettings) -> MethodState:
    """The backstep level's gates (:func:`calibration.gates.evaluate_backstep_level_gates`)."""
    gates = tuple(evaluate_backstep_level_gates(sphere=state.sphere.fit, backstep=state.backstep.result,
                                                validation=state.validation,
                                                validation_is_separate=state.trials.validation_is_separate,
                                                settings=settings.calibration.gates))
    return replace(state, gates=gates)


def _backstep_level_validation_inputs(state: MethodState, settings: MethodSettings) -> R.ValidationInputs:
    return R.ValidationInputs(state.trials.validation_target.trial_id, state.trials.validation_is_separate,
                              R.read_as(R.CoefficientsRecord,
                                        backstep_level_coefficients(state, settings).to_document_fields()))


#: The ``backstep`` level's steps: the sphere fit and the back-stepping of :data:`PAPER_STEPS`,
#: then the validation and the gates of the back-stepped coefficients (no ``swing_fit``).
BACKSTEP_LEVEL_STEPS = (
    PAPER_STEPS[0],
    PAPER_STEPS[1],
    Step("validation", backstep_level_validation_step, _backstep_level_validation_inputs, _validation_outputs),
    Step("gates", backstep_level_gates_step, _gates_inputs, _gates_outputs),
)


def backstep_level_quality(state: MethodState) -> dict:
    """The document's ``quality`` of a backstep-level calibration (after :data:`BACKSTEP_LEVEL_STEPS`)."""
    bs, v = state.backstep.result, state.validation
    heading = v is not None and bool(v.n_heading_samples)
    vd = None if v is None else v.to_dict()
    return {
        "level": LevelName.BACKSTEP.value,
        "sphere_residual_nT": state.sphere.fit.residual_rms_nT,
        "excitation": dict(zip("xyz", state.sphere.fit.excitation)),
        "backstep_passes": len(bs.passes) - 1,
        "backstep_final_step_nT": bs.final_step_nT,
        "backstep_converged": bs.converged,
        "backstep_plausible": bs.plausible,
        "heading_validated": heading,
        "validation_heading_rms_deg": vd["heading_rms_deg"] if heading else None,
        "validation_heading_max_deg": vd["heading_max_deg"] if heading else None,
        "validation_total_rms_nT": None if v is None else v.total_rms_error_nT,
        "not_done": ["swing_fit"],
        "note": "spin test and out-and-back corrections: no swing against GPS course (swing terms zero); "
                + (f"heading checked against GPS course on trial {v.trial_id}" if heading
                   else "heading not checked: no straight surface running with GPS course on the validation target"),
        "gates_passed": all(g.passed for g in state.gates),
        "gates": [g.to_dict() for g in state.gates],
    }


def backstep_level_document(state: MethodState, *, vehicle_id: str, trials: dict,
                            raw_units: str | None = None) -> dict:
    """The backstep level's docs/coefficient-document.md document, ``level: "backstep"``
    (without version, status and created_at: the store's)."""
    return coefficient_document(vehicle_id=vehicle_id, coefficients=state.coefficients,
                                reference=state.backstep.reference, quality=backstep_level_quality(state),
                                trials=trials, raw_units=raw_units, level=LevelName.BACKSTEP)


def calibrate_backstep_level(spin, out_and_back, validation_trial=None,
                             settings: CalibrationSettings | None = None) -> MethodState:
    """The ``backstep`` level end to end (:data:`BACKSTEP_LEVEL_STEPS`): sphere fit →
    back-stepping → validation → gates. Returns the state (``coefficients``, ``gates``,
    ``validation``, ``backstep``…). Raises CalibrationError when a step cannot be computed."""
    method = MethodSettings(settings or CalibrationSettings(), AXIS_ALIGNED)
    return run_steps(BACKSTEP_LEVEL_STEPS, MethodState(MethodTrials(spin, out_and_back, validation_trial), method),
                     method)


def method_steps(settings: MethodSettings) -> tuple[Step, ...]:
    """The steps of :data:`STEPS` that run under these settings, in order."""
    return tuple(step for step in STEPS if step.applies(settings))


def run_steps(steps, state: MethodState, settings: MethodSettings) -> MethodState:
    """Run the steps in order, each on the state the one before returned.

    Raises the CalibrationError of the first step the data cannot support.
    """
    for step in steps:
        state = step.run(state, settings)
    return state


# --------------------------------------------------------------------------------------------
# The run record of a result (calibration/record.py): what the flow records, step by step
# --------------------------------------------------------------------------------------------

def recorded_steps(state: MethodState) -> tuple[Step, ...]:
    """The steps that computed this state, in order."""
    return tuple(s for s in method_steps(state.settings) if s.name in _COMPUTED and _COMPUTED[s.name](state))


_COMPUTED = {"sphere_fit": lambda s: s.sphere is not None, "backstep": lambda s: s.backstep is not None,
             "swing_fit": lambda s: s.swing is not None, "validation": lambda s: s.validation is not None,
             "gates": lambda s: s.sphere is not None and s.validation is not None,
             "full_fit": lambda s: s.full is not None or s.full_refusal is not None,
             "choose_model": lambda s: s.choice is not None}


def settings_record(settings: CalibrationSettings) -> R.SettingsRecord:
    return R.read_as(R.SettingsRecord, settings.to_dict(), "settings")


def run_record(result, *, vehicle_id: str, run_id: str = "local", created_at: str | None = None,
               input_key: str | None = None, version: int | None = None) -> R.RunRecord:
    """The run record of a :class:`CalibrationResult` or :class:`BothResult` computed by the
    steps — the same steps, inputs and outputs the flow records, then the ``coefficients``
    step — with the status the store would give it (``succeeded`` or ``rejected``)."""
    state = result.state
    if state is None:
        raise R.RecordError("run record: the result was not computed by the method's steps (no state)")
    settings = state.settings
    paper_only = isinstance(result, CalibrationResult)
    steps = [R.StepRecord(s.name, s.inputs(state, settings), s.outputs(state), seq=i + 1, duration_s=None)
             for i, s in enumerate(x for x in recorded_steps(state) if not paper_only or x in PAPER_STEPS)]
    t = state.trials
    trials = R.TrialIds(t.calibration.trial_id, t.out_and_back.trial_id,
                        None if t.validation is None else t.validation.trial_id)
    coefficients = R.read_as(R.CoefficientsRecord, result.coefficients.to_document_fields(), "coefficients")
    steps.append(R.StepRecord("coefficients", R.CoefficientsInputs(trials), coefficients, seq=len(steps) + 1))
    quality = result.quality()
    passed = all(g.passed for g in result.gates)
    return R.RunRecord(
        run_id=run_id, vehicle_id=vehicle_id, status="succeeded" if passed else "rejected",
        inputs=R.RunInputsRecord(trials),
        parameters=R.RunParameters(settings_record(settings.calibration), settings.models, input_key),
        metrics=R.read_as(R.RunMetrics, quality, "metrics"), steps=tuple(steps),
        passes=tuple(R.read_as(R.PassRecord, p.to_dict(), "passes") for p in state.backstep.result.passes),
        gates=tuple(result.gates), error=None, version=version, created_at=created_at)
