"""Quality gates: named pass/fail checks with reasons, deciding whether a calibration is served.

A calibration that fails any gate is stored as rejected with the failed gates' reasons and is
never served to the vehicle (docs/method.md §8). Each gate has a stable ``code``
(:class:`calibration.reasons.ReasonCode`); verdicts come from the numbers and the back-stepping's
codes, never from the messages.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from calibration.errors import check_positive
from calibration.reasons import Reason, ReasonCode, upgrade_gates


@dataclass(frozen=True)
class GateSettings:
    """Thresholds of the quality gates.

    max_sphere_residual_nT : RMS of |H| − H0 on the spin test after the sphere fit [nT]
    max_swing_residual_deg : RMS heading residual after the swing fit [deg]
    max_heading_rms_deg, max_heading_error_deg : validation heading against GPS course [deg]
    max_total_rms_nT : validation |H| against IGRF, RMS [nT]
    max_validation_step_nT : out-and-back step on the validation trial, where it has legs [nT]
    require_validation_trial : refuse to publish without a separate validation trial
    max_predicted_heading_sigma_deg : the ``full`` model's predicted heading standard deviation
        from its own parameter uncertainty, worst heading sector [deg]
    max_full_outlier_fraction : share of one block's residuals the ``full`` fit's robust loss
        down-weights as outliers [-]
    """

    max_sphere_residual_nT: float = 400.0
    max_swing_residual_deg: float = 2.0
    max_heading_rms_deg: float = 2.0
    max_heading_error_deg: float = 8.0
    max_total_rms_nT: float = 400.0
    max_validation_step_nT: float = 100.0
    require_validation_trial: bool = False
    max_predicted_heading_sigma_deg: float = 1.0
    max_full_outlier_fraction: float = 0.25

    def __post_init__(self):
        for name in ("max_sphere_residual_nT", "max_swing_residual_deg", "max_heading_rms_deg",
                     "max_heading_error_deg", "max_total_rms_nT", "max_validation_step_nT",
                     "max_predicted_heading_sigma_deg", "max_full_outlier_fraction"):
            check_positive(name, getattr(self, name))


@dataclass(frozen=True)
class GateResult:
    """One gate: its name, whether it passed, the measured value and the limit, its stable
    ``code`` and a ``message`` for people; ``causes`` are the findings behind a failed
    back-stepping gate (``backstep_not_converged``, ``backstep_implausible_sz``, …)."""

    name: str
    passed: bool
    value: float | None
    limit: float | None
    message: str
    code: str = ""
    causes: tuple[Reason, ...] = ()

    def __post_init__(self):
        if not self.code:  # every gate but the per-block outlier gates is coded by its name
            if self.name not in set(ReasonCode):
                raise ValueError(f"gate {self.name!r} needs a code: its name is not a calibration.reasons.ReasonCode")
            object.__setattr__(self, "code", ReasonCode(self.name).value)

    def as_reason(self) -> Reason:
        """This outcome as a reason (the message prefixed by the gate's name)."""
        return Reason(self.code, f"{self.name}: {self.message}", self.value, self.limit)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["causes"] = [c.to_dict() for c in self.causes]
        for key in ("value", "limit"):
            if isinstance(d[key], float) and not np.isfinite(d[key]):
                d[key] = None
        return d


def failed_gate_reasons(gates) -> list[Reason]:
    """Why a calibration is rejected: for each failed gate its causes where it has them (the
    back-stepping's findings), else the gate's own outcome."""
    out = []
    for g in gates:
        if not g.passed:
            out += list(g.causes) or [g.as_reason()]
    return out


def failed_gate_records(gates) -> list[dict]:
    """:func:`failed_gate_reasons` of stored gate records (a document's ``quality.gates``, old
    ones upgraded), as reason records."""
    out = []
    for g in upgrade_gates(gates):
        if not g["passed"]:
            out += g["causes"] or [Reason(g["code"], f"{g['name']}: {g['message']}", g["value"],
                                          g["limit"]).to_dict()]
    return out


def _at_most(name, value, threshold, what, unit, code: str = "") -> GateResult:
    if value is None or not np.isfinite(value):
        return GateResult(name, False, None, threshold, f"{what} could not be measured", code)
    ok = value <= threshold
    verb = "within" if ok else "exceeds"
    return GateResult(name, bool(ok), float(value), float(threshold),
                      f"{what} {value:.3g} {unit} {verb} the limit {threshold:g} {unit}", code)


def evaluate_gates(*, sphere, backstep, swing, validation, validation_is_separate: bool,
                   settings: GateSettings | None = None) -> list[GateResult]:
    """All gates for one calibration, in a fixed order.

    Parameters are the step results (``SphereFit``, ``BackstepResult``, ``SwingFit``,
    ``ValidationMetrics`` or None).
    """
    g = settings or GateSettings()
    gates = _sphere_and_backstep_gates(sphere, backstep, g)
    gates.append(_at_most("swing_residual", swing.residual_rms_deg, g.max_swing_residual_deg,
                          "heading residual after the swing fit", "deg"))
    return gates + _validation_gates(validation, validation_is_separate, g)


def evaluate_backstep_level_gates(*, sphere, backstep, validation, validation_is_separate: bool,
                                  settings: GateSettings | None = None) -> list[GateResult]:
    """The gates of a ``backstep``-level calibration (issue 17; docs/method.md §6, §8): those of
    :func:`evaluate_gates` that apply without the swing — the sphere residual, the back-stepping's
    convergence (the field-magnitude step at the turn within the tolerance) and plausibility, and
    the validation gates, the heading against GPS course only where the validation target has
    straight surface running with GPS course (a run without a course is validated on |H| alone,
    which the document's quality says). A separate validation trial is optional at this level
    ("on the validation trial when one exists"): ``require_validation_trial`` is the whole
    method's."""
    g = replace(settings or GateSettings(), require_validation_trial=False)
    return (_sphere_and_backstep_gates(sphere, backstep, g)
            + _validation_gates(validation, validation_is_separate, g, heading_required=False))


def _sphere_and_backstep_gates(sphere, backstep, g: GateSettings) -> list[GateResult]:
    gates = [_at_most("sphere_residual", sphere.residual_rms_nT, g.max_sphere_residual_nT,
                      "spin-test |H| residual after the sphere fit", "nT")]
    not_converged = tuple(r for r in backstep.reasons if r.code == ReasonCode.BACKSTEP_NOT_CONVERGED)
    gates.append(GateResult(
        "backstep_converged", bool(backstep.converged), float(abs(backstep.final_step_nT)), backstep.tolerance_nT,
        f"return-leg step {backstep.final_step_nT:.1f} nT after {len(backstep.passes) - 1} pass(es)"
        + ("" if backstep.converged else "".join("; " + r.message for r in not_converged)),
        causes=() if backstep.converged else not_converged))
    implausible = tuple(r for r in backstep.reasons if r.code != ReasonCode.BACKSTEP_NOT_CONVERGED)
    gates.append(GateResult("backstep_plausible", bool(backstep.plausible), None, None,
                            "coefficient changes are plausible" if backstep.plausible
                            else "; ".join(r.message for r in implausible),
                            causes=() if backstep.plausible else implausible))
    return gates


def _validation_gates(validation, validation_is_separate: bool, g: GateSettings,
                      heading_required: bool = True) -> list[GateResult]:
    """The gates on the validation trial, common to every model; ``heading_required`` False
    (the backstep level) leaves the heading gates out where there is no GPS course to measure."""
    gates = []
    if validation is None:
        gates.append(GateResult("validation_trial", not g.require_validation_trial, None, None,
                                "no validation trial was given" + (" and one is required" if g.require_validation_trial
                                                                   else "; not required")))
        return gates
    gates.append(GateResult(
        "validation_trial", validation_is_separate or not g.require_validation_trial, None, None,
        f"validated on trial {validation.trial_id or '(unnamed)'}"
        + ("" if validation_is_separate else " (the calibration run itself: no separate validation trial)")))
    if validation.n_heading_samples:
        gates.append(_at_most("validation_heading_rms", validation.heading_rms_deg, g.max_heading_rms_deg,
                              "validation heading RMS against GPS course", "deg"))
        gates.append(_at_most("validation_heading_max", validation.heading_max_deg, g.max_heading_error_deg,
                              "validation largest heading error against GPS course", "deg"))
    elif heading_required:
        gates.append(GateResult("validation_heading_rms", False, None, g.max_heading_rms_deg,
                                "the validation trial has no straight surface running with GPS course"))
    gates.append(_at_most("validation_total_rms", validation.total_rms_error_nT, g.max_total_rms_nT,
                          "validation |H| RMS against IGRF", "nT"))
    if np.isfinite(validation.step_nT):
        gates.append(_at_most("validation_step", abs(validation.step_nT), g.max_validation_step_nT,
                              "validation out-and-back step", "nT"))
    return gates


def evaluate_full_gates(fit, validation, validation_is_separate: bool,
                        settings: GateSettings | None = None) -> list[GateResult]:
    """All gates of the ``full`` model (calibration/full.py), in a fixed order.

    The fit's own checks — converged, every block's outlier share, the predicted heading
    sigma in its worst sector, the swing residual after it — then the same validation gates as
    the paper's model.

    Parameters
    ----------
    fit : FullFit
    validation : ValidationMetrics or None — the full coefficients on the validation trial
    validation_is_separate : the validation trial is not the out-and-back run itself
    settings : GateSettings
    """
    g = settings or GateSettings()
    gates = [GateResult("full_fit_converged", bool(fit.converged), float(fit.nfev), None,
                        f"least squares {'converged' if fit.converged else 'did NOT converge'} after {fit.nfev} "
                        f"evaluations (status {fit.status}: {fit.message})")]
    for b in fit.blocks:
        gates.append(_at_most(f"full_outliers_{b.name}", b.outlier_fraction, g.max_full_outlier_fraction,
                              f"share of {b.name} residuals down-weighted as outliers", "",
                              ReasonCode.FULL_OUTLIERS.value))
    sigmas = [s for _, s in fit.heading_sigma_by_sector_deg]
    worst = max(sigmas) if sigmas else float("nan")
    gates.append(_at_most("full_predicted_heading_sigma", worst, g.max_predicted_heading_sigma_deg,
                          "predicted heading sigma from the fit's uncertainty (worst sector)", "deg"))
    if fit.swing is not None:
        gates.append(_at_most("swing_residual", fit.swing.residual_rms_deg, g.max_swing_residual_deg,
                              "heading residual after the swing fit on the full model", "deg"))
    return gates + _validation_gates(validation, validation_is_separate, g)
