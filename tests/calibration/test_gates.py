"""The validation heading gates (calibration/gates.py): each is fed its own figure.

``validation_heading_max`` judges the largest heading error against ``max_heading_error_deg``
and ``validation_heading_rms`` the RMS against ``max_heading_rms_deg``: a trial whose RMS is
fine but whose worst error is not (a bad sector) is refused by the max gate alone, and the
other way round. Feeding the RMS to the max gate (the mutation of issue 27) fails both tests.
Then every gate of a whole calibration (the paper's and the full model's) on simulated trials:
their order, the figure each is fed, their messages (the covering tests of ``make mutation``).
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from calibration.errors import ParameterError
from calibration.full import full_fit
from calibration.gates import (
    GateResult, GateSettings, _validation_gates, evaluate_backstep_level_gates, evaluate_full_gates, evaluate_gates,
    failed_gate_reasons,
)
from calibration.method import calibrate
from calibration.reasons import Reason, ReasonCode
from calibration.simulate import simulate_fleet_vehicle
from calibration.validation import ValidationMetrics


def _metrics(heading_rms_deg: float, heading_max_deg: float) -> ValidationMetrics:
    return ValidationMetrics(trial_id="val-1", n_samples=5000, total_mean_error_nT=3.0, total_rms_error_nT=40.0,
                             horizontal_mean_error_nT=2.0, vertical_mean_error_nT=1.0, step_nT=float("nan"),
                             heading_rms_deg=heading_rms_deg, heading_max_deg=heading_max_deg, heading_mean_deg=0.1,
                             n_heading_samples=3000, heading_by_sector=())


def _by_name(gates) -> dict:
    return {g.name: g for g in gates}


def test_a_large_worst_heading_error_fails_the_max_gate_alone():
    settings = GateSettings(max_heading_rms_deg=2.0, max_heading_error_deg=8.0)
    gates = _by_name(_validation_gates(_metrics(heading_rms_deg=1.1, heading_max_deg=9.5), True, settings))
    worst = gates["validation_heading_max"]
    assert (worst.passed, worst.value, worst.limit) == (False, 9.5, 8.0)
    assert "9.5 deg exceeds the limit 8 deg" in worst.message
    assert (gates["validation_heading_rms"].passed, gates["validation_heading_rms"].value) == (True, 1.1)
    codes = [r.code for r in failed_gate_reasons(gates.values())]
    assert codes == [ReasonCode.VALIDATION_HEADING_MAX.value]


def test_the_max_gate_passes_on_the_worst_error_while_the_rms_gate_fails():
    settings = GateSettings(max_heading_rms_deg=2.0, max_heading_error_deg=8.0)
    gates = _by_name(_validation_gates(_metrics(heading_rms_deg=3.0, heading_max_deg=6.5), True, settings))
    assert (gates["validation_heading_max"].passed, gates["validation_heading_max"].value) == (True, 6.5)
    assert (gates["validation_heading_rms"].passed, gates["validation_heading_rms"].value) == (False, 3.0)
    # On the limit is within it: the gate is "at most".
    at_limit = _by_name(_validation_gates(_metrics(1.0, 8.0), True, settings))["validation_heading_max"]
    assert at_limit.passed and at_limit.value == 8.0


# ---- the gates of whole calibrations (simulated trials): order, values, messages -------------

@pytest.fixture(scope="module")
def calibrated():
    v = simulate_fleet_vehicle("AUV-01", preset="axis_aligned", seed=1)
    paper = calibrate(v.calibration.trial, v.out_and_back.trial, v.validation.trial)
    fit = full_fit(v.calibration.trial, v.out_and_back.trial)
    return paper, fit


def test_the_paper_gates_in_order_with_their_figures(calibrated):
    paper, _ = calibrated
    gates = evaluate_gates(sphere=paper.sphere.fit, backstep=paper.backstep.result, swing=paper.swing,
                           validation=paper.validation, validation_is_separate=True)
    step = ["validation_step"] if math.isfinite(paper.validation.step_nT) else []
    assert [g.name for g in gates] == ["sphere_residual", "backstep_converged", "backstep_plausible", "swing_residual",
                                       "validation_trial", "validation_heading_rms", "validation_heading_max",
                                       "validation_total_rms", *step]
    by = _by_name(gates)
    assert all(g.passed for g in gates), [g.message for g in gates if not g.passed]
    assert by["sphere_residual"].value == paper.sphere.fit.residual_rms_nT
    assert by["swing_residual"].value == paper.swing.residual_rms_deg
    result = paper.backstep.result
    assert by["backstep_converged"].value == abs(result.final_step_nT)
    assert by["backstep_converged"].limit == result.tolerance_nT
    assert by["backstep_converged"].message == (f"return-leg step {result.final_step_nT:.1f} nT after "
                                                f"{len(result.passes) - 1} pass(es)")


def test_the_full_gates_in_order_with_their_figures(calibrated):
    paper, fit = calibrated
    gates = evaluate_full_gates(fit, paper.validation, True)
    names = [g.name for g in gates]
    blocks = [f"full_outliers_{b.name}" for b in fit.blocks]
    assert names[:1 + len(blocks) + 2] == ["full_fit_converged", *blocks, "full_predicted_heading_sigma",
                                           "swing_residual"]
    assert names[1 + len(blocks) + 2:] == [g.name for g in _validation_gates(paper.validation, True, GateSettings())]
    by = _by_name(gates)
    assert by["full_predicted_heading_sigma"].value == max(s for _, s in fit.heading_sigma_by_sector_deg)
    assert by["full_fit_converged"].passed is fit.converged and by["full_fit_converged"].value == fit.nfev
    for b in fit.blocks:
        assert by[f"full_outliers_{b.name}"].value == b.outlier_fraction
    # A tighter sigma limit fails that gate alone.
    tight = GateSettings(max_predicted_heading_sigma_deg=by["full_predicted_heading_sigma"].value / 2)
    failed = [g.name for g in evaluate_full_gates(fit, paper.validation, True, tight) if not g.passed]
    assert failed == ["full_predicted_heading_sigma"]


def test_a_gate_result_is_frozen():
    g = GateResult("validation_step", True, 1.0, 2.0, "fine")
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.passed = False


def test_the_validation_trial_gate_says_whether_one_is_required(calibrated):
    paper, _ = calibrated
    optional = _by_name(_validation_gates(None, False, GateSettings()))["validation_trial"]
    assert optional.passed and optional.message == "no validation trial was given; not required"
    required = _by_name(_validation_gates(None, False, GateSettings(require_validation_trial=True)))["validation_trial"]
    assert not required.passed and required.message == "no validation trial was given and one is required"
    # The backstep level never requires one, whatever the whole method's setting.
    gates = evaluate_backstep_level_gates(sphere=paper.sphere.fit, backstep=paper.backstep.result, validation=None,
                                          validation_is_separate=False,
                                          settings=GateSettings(require_validation_trial=True))
    assert _by_name(gates)["validation_trial"].passed


def test_the_default_limits_are_the_documented_ones():
    # What a calibration must meet unless configured: a changed default changes what is published,
    # so it is a deliberate change of this test too, never a slip.
    g = GateSettings()
    assert (g.max_sphere_residual_nT, g.max_swing_residual_deg, g.max_heading_rms_deg, g.max_heading_error_deg,
            g.max_total_rms_nT, g.max_validation_step_nT, g.require_validation_trial,
            g.max_predicted_heading_sigma_deg, g.max_full_outlier_fraction) == (
        400.0, 2.0, 2.0, 8.0, 400.0, 100.0, False, 1.0, 0.25)


@pytest.mark.parametrize("separate, required, passed", [(True, True, True), (True, False, True), (False, False, True),
                                                        (False, True, False)])
def test_the_validation_trial_gate_on_the_run_itself(separate, required, passed):
    gate = _by_name(_validation_gates(_metrics(1.0, 2.0), separate, GateSettings(require_validation_trial=required)))
    assert gate["validation_trial"].passed is passed
    assert gate["validation_trial"].message.endswith(
        "val-1" if separate else "val-1 (the calibration run itself: no separate validation trial)")


@pytest.mark.parametrize("value", [float("nan"), float("inf"), None])
def test_a_figure_that_could_not_be_measured_fails_its_gate_without_a_value(value):
    metrics = dataclasses.replace(_metrics(1.0, 2.0), total_rms_error_nT=value)
    gate = _by_name(_validation_gates(metrics, True, GateSettings()))["validation_total_rms"]
    assert (gate.passed, gate.value, gate.limit) == (False, None, 400.0)
    assert gate.message == "validation |H| RMS against IGRF could not be measured"


def test_the_full_fit_gate_says_whether_it_converged(calibrated):
    _, fit = calibrated
    gate = evaluate_full_gates(fit, None, False)[0]
    assert gate.message.startswith(f"least squares converged after {fit.nfev} evaluations")
    stalled = evaluate_full_gates(dataclasses.replace(fit, converged=False), None, False)[0]
    assert not stalled.passed and stalled.message.startswith(f"least squares did NOT converge after {fit.nfev}")


@pytest.mark.parametrize("name", ["max_sphere_residual_nT", "max_swing_residual_deg", "max_heading_rms_deg",
                                  "max_heading_error_deg", "max_total_rms_nT", "max_validation_step_nT",
                                  "max_predicted_heading_sigma_deg", "max_full_outlier_fraction"])
def test_every_limit_must_be_positive(name):
    with pytest.raises(ParameterError, match=f"{name} must be > 0, got -1"):
        GateSettings(**{name: -1.0})


def test_a_gate_record_has_no_nan_and_keeps_its_finite_figures():
    assert GateResult("validation_step", False, float("nan"), 100.0, "m").to_dict()["value"] is None
    d = GateResult("validation_step", True, 12.5, float("inf"), "m").to_dict()
    assert (d["value"], d["limit"], d["code"]) == (12.5, None, "validation_step")


def test_an_unnamed_validation_trial_is_said_so():
    metrics = dataclasses.replace(_metrics(1.0, 2.0), trial_id="")
    assert _by_name(_validation_gates(metrics, True, GateSettings()))["validation_trial"].message == (
        "validated on trial (unnamed)")


def test_the_backstep_level_gates_are_the_sphere_backstep_and_validation_gates(calibrated):
    paper, _ = calibrated
    gates = evaluate_backstep_level_gates(sphere=paper.sphere.fit, backstep=paper.backstep.result,
                                          validation=paper.validation, validation_is_separate=True)
    assert [g.name for g in gates] == ["sphere_residual", "backstep_converged", "backstep_plausible"] + [
        g.name for g in _validation_gates(paper.validation, True, GateSettings())]


def test_failed_backstep_gates_carry_the_findings_behind_them(calibrated):
    paper, _ = calibrated
    stalled = Reason(ReasonCode.BACKSTEP_NOT_CONVERGED.value, "the step grew after pass 3", 240.0, 100.0)
    odd = Reason(ReasonCode.BACKSTEP_IMPLAUSIBLE_SZ.value, "scale z changed by 40 %", 0.4, 0.2)
    result = dataclasses.replace(paper.backstep.result, converged=False, plausible=False, reasons=(stalled, odd))
    gates = _by_name(evaluate_backstep_level_gates(sphere=paper.sphere.fit, backstep=result, validation=None,
                                                   validation_is_separate=False))
    converged, plausible = gates["backstep_converged"], gates["backstep_plausible"]
    assert not converged.passed and converged.causes == (stalled,)
    assert converged.message.endswith("pass(es); the step grew after pass 3")
    assert not plausible.passed and plausible.causes == (odd,) and plausible.message == "scale z changed by 40 %"
    assert failed_gate_reasons(gates.values()) == [stalled, odd]
    fine = _by_name(evaluate_backstep_level_gates(sphere=paper.sphere.fit, backstep=paper.backstep.result,
                                                  validation=None, validation_is_separate=False))
    assert fine["backstep_plausible"].message == "coefficient changes are plausible"
    assert fine["backstep_converged"].causes == () and ";" not in fine["backstep_converged"].message


def test_without_gps_course_the_heading_gate_fails_unless_the_level_needs_none():
    metrics = dataclasses.replace(_metrics(1.0, 2.0), n_heading_samples=0)
    gate = _by_name(_validation_gates(metrics, True, GateSettings()))["validation_heading_rms"]
    assert (gate.passed, gate.value, gate.limit) == (False, None, 2.0)
    assert gate.message == "the validation trial has no straight surface running with GPS course"
    assert "validation_heading_rms" not in _by_name(_validation_gates(metrics, True, GateSettings(),
                                                                      heading_required=False))


def test_the_backstep_level_validates_a_run_without_gps_course_on_the_field_alone(calibrated):
    paper, _ = calibrated
    metrics = dataclasses.replace(_metrics(1.0, 2.0), n_heading_samples=0)
    three_passes = dataclasses.replace(paper.backstep.result, passes=paper.backstep.result.passes[:1] * 3)
    gates = _by_name(evaluate_backstep_level_gates(sphere=paper.sphere.fit, backstep=three_passes, validation=metrics,
                                                   validation_is_separate=True))
    assert "validation_heading_rms" not in gates and gates["validation_total_rms"].passed
    assert " after 2 pass(es)" in gates["backstep_converged"].message


def test_gate_settings_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        GateSettings().max_heading_rms_deg = 5.0
