"""Calibration levels (issue 17): how much of the method a coefficient version went through.

One table, :data:`LEVEL_TABLE`, says for each :class:`calibration.names.LevelName` what a
calibration at that level runs and makes — its steps (:class:`calibration.method.Step`, the same
step tuple over an immutable MethodState at every level), the trials it needs, the tag that keeps
its runs apart in the input key (idempotency), the models it fits, and the document it produces
(:meth:`Level.document`, built whole). A calibration, whoever starts it, looks its level up here:

- ``spin`` — the spin test only: the spherical fit against the IGRF intensity at the site
  (docs/method.md §4), its gates — what the motion determined per axis (the excitation) and the
  predicted heading σ. For tethered ROVs and vehicles without GPS, which can never run out and
  back under GPS course. No back-stepping, no swing terms.
- ``backstep`` — plus the out-and-back corrections (docs/method.md §6), validated and gated
  without the swing.
- ``swing`` — plus the swinging fit against GPS course (docs/method.md §7), the full model and the
  choice between them: the whole method.

A document without ``level`` (made before levels existed) went through the whole method:
``swing``. Levels are ordered; a vehicle's minimum level for automatic processing and the
vehicle client's lowest accepted level compare by :func:`level_rank`.

May import: numpy, the calibration package.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from calibration import method as M
from calibration.coefficients import AXIS_ALIGNED, CoefficientSet
from calibration.errors import CalibrationError
from calibration.gates import GateResult
from calibration.names import LEVELS, LevelName, TrialKind
from calibration.reference import ReferenceField

#: The level of the full method, and of every document made before levels existed.
FULL_METHOD_LEVEL = LevelName.SWING


class LevelError(CalibrationError, ValueError):
    """An unknown calibration level (code ``invalid_level``)."""

    code = "invalid_level"


def check_level(level) -> LevelName:
    """``level`` as a :class:`LevelName` if it is one of :data:`LEVELS`, else :class:`LevelError`."""
    if level not in LEVELS:
        raise LevelError(f"level must be one of {', '.join(LEVELS)}, got {level!r}")
    return LevelName(level)


def level_rank(level) -> int:
    """0 for ``spin``, 1 for ``backstep``, 2 for ``swing``."""
    return LEVELS.index(check_level(level))


def document_level(document: dict) -> str:
    """The level of a coefficient document (docs/coefficient-document.md) (``swing`` when it has none: made by the full method)."""
    return check_level((document or {}).get("level") or FULL_METHOD_LEVEL)


def predicted_heading_sigma_deg(residual_rms_nT: float, horizontal_nT: float) -> float:
    """Heading σ a spin-level calibration predicts [deg].

    An error δ in the level horizontal field perpendicular to it turns the heading by
    δ / Hh [rad]; the sphere fit's |H| residual RMS stands for δ (it includes the noise and
    every distortion the sphere does not model, which the back-stepping and swing would
    remove). ``residual_rms_nT`` [nT], ``horizontal_nT`` [nT].
    """
    if not (horizontal_nT > 0):
        raise CalibrationError(f"horizontal_nT must be > 0, got {horizontal_nT}")
    return float(math.degrees(residual_rms_nT / horizontal_nT))


@dataclass(frozen=True)
class SpinLevelSettings:
    """Thresholds of the spin level's gates.

    max_sphere_residual_nT : RMS of |H| − H0 on the spin test after the fit [nT]
    min_excitation : the smallest per-axis excitation for an axis to count as determined [-]
    max_predicted_heading_sigma_deg : the predicted heading σ [deg]
    """

    max_sphere_residual_nT: float = 400.0
    min_excitation: float = 0.15
    max_predicted_heading_sigma_deg: float = 1.0


def spin_level_gates(fit, reference, settings: SpinLevelSettings) -> tuple[GateResult, ...]:
    """The gates of a spin-level calibration: the sphere residual, every axis determined by the
    motion, and the predicted heading σ. ``fit`` a :class:`calibration.sphere.SphereFit`,
    ``reference`` the :class:`calibration.reference.ReferenceField` at the site."""
    sigma = predicted_heading_sigma_deg(fit.residual_rms_nT, reference.horizontal_nT)
    weakest = min(fit.excitation)
    axis = "xyz"[list(fit.excitation).index(weakest)]
    return (
        GateResult("sphere_residual", fit.residual_rms_nT <= settings.max_sphere_residual_nT, fit.residual_rms_nT,
                   settings.max_sphere_residual_nT,
                   f"|H| residual after the sphere fit {fit.residual_rms_nT:.1f} nT "
                   f"({'within' if fit.residual_rms_nT <= settings.max_sphere_residual_nT else 'above'} "
                   f"{settings.max_sphere_residual_nT:g} nT)"),
        GateResult("axes_determined", weakest >= settings.min_excitation, weakest, settings.min_excitation,
                   f"weakest axis {axis}: excitation {weakest:.2f} "
                   f"({'at least' if weakest >= settings.min_excitation else 'below'} {settings.min_excitation:g})"),
        GateResult("predicted_heading_sigma", sigma <= settings.max_predicted_heading_sigma_deg, sigma,
                   settings.max_predicted_heading_sigma_deg,
                   f"predicted heading sigma {sigma:.2f} deg from the sphere residual over Hh "
                   f"{reference.horizontal_nT:.0f} nT"),
    )


def spin_level_quality(fit, reference, gates, min_excitation: float) -> dict:
    """The document's ``quality`` of a spin-level calibration."""
    return {
        "level": LevelName.SPIN.value,
        "sphere_residual_nT": fit.residual_rms_nT,
        "excitation": dict(zip("xyz", fit.excitation)),
        "axes_determined": {a: bool(e >= min_excitation) for a, e in zip("xyz", fit.excitation)},
        "predicted_heading_sigma_deg": predicted_heading_sigma_deg(fit.residual_rms_nT, reference.horizontal_nT),
        "validation_heading_rms_deg": None,
        "not_done": ["backstep", "swing_fit"],  # step names (calibration.method.STEPS)
        "note": "spin test only: bias and scale against the IGRF intensity at the site; no out-and-back "
                "correction and no swing against GPS course",
        "gates_passed": all(g.passed for g in gates),
        "gates": [g.to_dict() for g in gates],
    }


# --------------------------------------------------------------------------------------------
# The spin level as a step list: the sphere fit alone, then its own gates
# --------------------------------------------------------------------------------------------

def spin_gate_settings(settings: M.MethodSettings) -> SpinLevelSettings:
    """The spin level's thresholds from the run's settings (MAGCAL_* gates)."""
    c = settings.calibration
    return SpinLevelSettings(max_sphere_residual_nT=c.gates.max_sphere_residual_nT, min_excitation=c.min_excitation,
                             max_predicted_heading_sigma_deg=c.gates.max_predicted_heading_sigma_deg)


def spin_sphere_step(state: M.MethodState, settings: M.MethodSettings) -> M.MethodState:
    """The sphere fit on the spin test (docs/method.md §4), without the thruster-current
    estimate of the whole method (which needs the out-and-back run)."""
    sphere = M.run_sphere_step(state.trials.calibration, settings.calibration)
    return replace(state, fitted=state.trials, sphere=sphere)


def spin_gates_step(state: M.MethodState, settings: M.MethodSettings) -> M.MethodState:
    """The spin level's coefficients (the sphere's bias and scale, no swing terms) and its gates
    (:func:`spin_level_gates`)."""
    fit = state.sphere.fit
    coefficients = CoefficientSet(tuple(fit.bias), tuple(fit.scale), model=AXIS_ALIGNED,
                                  gps_delay_s=settings.calibration.gps_delay_s)
    gates = spin_level_gates(fit, state.sphere.reference, spin_gate_settings(settings))
    return replace(state, coefficients=coefficients, gates=gates)


#: The ``spin`` level's steps: the sphere fit (recorded as the method's ``sphere_fit``) and its gates.
SPIN_LEVEL_STEPS = (
    M.Step("sphere_fit", spin_sphere_step, M.PAPER_STEPS[0].inputs, M.PAPER_STEPS[0].outputs),
    M.Step("gates", spin_gates_step, M.PAPER_STEPS[4].inputs, M.PAPER_STEPS[4].outputs),
)


# --------------------------------------------------------------------------------------------
# The table of levels
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LevelResult:
    """What a finished calibration at a level made: the coefficients to store, the gates that
    decide them, the document's ``quality`` and the reference field it names."""

    coefficients: CoefficientSet
    gates: tuple[GateResult, ...]
    quality: dict
    reference: ReferenceField

    @property
    def passed(self) -> bool:
        return all(g.passed for g in self.gates)


def _spin_result(state: M.MethodState) -> LevelResult:
    sphere = state.sphere
    quality = spin_level_quality(sphere.fit, sphere.reference, state.gates, state.settings.calibration.min_excitation)
    return LevelResult(state.coefficients, tuple(state.gates), quality, sphere.reference)


def _backstep_result(state: M.MethodState) -> LevelResult:
    return LevelResult(state.coefficients, tuple(state.gates), M.backstep_level_quality(state),
                       state.backstep.reference)


def _swing_result(state: M.MethodState) -> LevelResult:
    both = state.both_result()
    return LevelResult(both.coefficients, tuple(both.gates), both.quality(), both.paper.backstep.reference)


@dataclass(frozen=True)
class Level:
    """One calibration level: what a calibration at it runs and what it makes.

    name : the level (:class:`calibration.names.LevelName`)
    steps : (MethodSettings) → the steps it runs, in order (the step tuple of calibration.method)
    trial_kinds : the trial kinds it calibrates from (``validation`` optional where named)
    key_tag : (the models asked for) → the models part of its runs' input key, so equal trials
        calibrated at two levels are two calibrations, and a repeat at one level is recognised
    models : the models it fits; None: what MAGCAL_MODELS asks (the whole method only)
    takes_tolerance : whether the back-stepping tolerance is one of its settings
    result : (the state after its steps) → its :class:`LevelResult`
    went_through : what its versions went through, in words (the CLI's summary, the reports)
    """

    name: LevelName
    steps: Callable[[M.MethodSettings], tuple[M.Step, ...]]
    trial_kinds: tuple[str, ...]
    key_tag: Callable[[str], str]
    models: str | None
    takes_tolerance: bool
    result: Callable[[M.MethodState], LevelResult]
    went_through: str

    @property
    def rank(self) -> int:
        return level_rank(self.name)

    @property
    def needs_out_and_back(self) -> bool:
        return TrialKind.OUT_AND_BACK in self.trial_kinds

    def method_settings(self, calibration: M.CalibrationSettings, models: str) -> M.MethodSettings:
        """What its steps are told: the numerics' settings and its models (the level's own, else ``models``)."""
        return M.MethodSettings(calibration, self.models or models)

    def document(self, state: M.MethodState, *, vehicle_id: str, trials: dict, raw_units: str | None,
                 sensor_id: str | None = None, run_id: str | None = None) -> dict:
        """Its coefficient document (docs/coefficient-document.md), whole: every field but the
        store's (version, status, created_at)."""
        made = self.result(state)
        return M.coefficient_document(vehicle_id=vehicle_id, coefficients=made.coefficients, reference=made.reference,
                                    quality=made.quality, trials=trials, raw_units=raw_units, level=self.name,
                                    sensor_id=sensor_id, run_id=run_id)


#: Every level, by name: the one place a level's steps, key tag and document are said.
LEVEL_TABLE: dict[LevelName, Level] = {
    LevelName.SPIN: Level(
        LevelName.SPIN, lambda settings: SPIN_LEVEL_STEPS, (TrialKind.CALIBRATION,), lambda models: "spin-level",
        AXIS_ALIGNED, False, _spin_result,
        "the spin test only: no out-and-back correction, no swing against GPS course"),
    LevelName.BACKSTEP: Level(
        LevelName.BACKSTEP, lambda settings: M.BACKSTEP_LEVEL_STEPS,
        (TrialKind.CALIBRATION, TrialKind.OUT_AND_BACK, TrialKind.VALIDATION), lambda models: "backstep-level",
        AXIS_ALIGNED, True, _backstep_result,
        "spin test and out-and-back corrections: no swing against GPS course"),
    LevelName.SWING: Level(
        LevelName.SWING, M.method_steps, (TrialKind.CALIBRATION, TrialKind.OUT_AND_BACK, TrialKind.VALIDATION),
        lambda models: models, None, True, _swing_result,
        "the whole method (spin test, out-and-back corrections, swing against GPS course)"),
}


def level_of(name) -> Level:
    """The :class:`Level` of a level name (:class:`LevelError` for an unknown one)."""
    return LEVEL_TABLE[check_level(name)]


__all__ = ["LEVELS", "LevelName", "Level", "LevelResult", "LEVEL_TABLE", "level_of", "SPIN_LEVEL_STEPS",
           "spin_gate_settings", "FULL_METHOD_LEVEL", "LevelError", "check_level", "level_rank", "document_level",
           "predicted_heading_sigma_deg", "SpinLevelSettings", "spin_level_gates", "spin_level_quality"]
