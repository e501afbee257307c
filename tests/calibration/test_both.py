"""Both models fitted, validated and chosen between (calibration.method.calibrate_both, issue 8)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import calibration.full as full_module
from calibration.coefficients import AXIS_ALIGNED, FULL, CoefficientSet
from calibration.errors import CalibrationError, ParameterError
from calibration.gates import GateSettings, evaluate_full_gates
from calibration.method import calibrate, calibrate_both
from calibration.simulate import simulate_fleet_vehicle


def truth_rms_deg(sim, coefficients) -> float:
    """Corrected heading against the simulator's true heading on the under-way samples [deg]."""
    uw, t = sim.underway, sim.trial
    psi = coefficients.heading_deg(t.mag[uw], t.roll_deg[uw], t.pitch_deg[uw])
    err = (psi - sim.true_heading_deg[uw] + 180.0) % 360.0 - 180.0
    return float(np.sqrt(np.mean(err**2)))


@pytest.fixture(scope="module")
def steel():
    v = simulate_fleet_vehicle("AUV-02", preset="steel_hull", seed=0)
    return v, calibrate_both(v.calibration.trial, v.out_and_back.trial, v.validation.trial)


@pytest.fixture(scope="module")
def aligned():
    v = simulate_fleet_vehicle("AUV-01", preset="axis_aligned", seed=1)
    return v, calibrate_both(v.calibration.trial, v.out_and_back.trial, v.validation.trial)


def test_steel_hull_chooses_the_full_model_which_validates_better(steel):
    v, both = steel
    assert both.chosen == FULL and both.full is not None and both.full_error is None
    paper_m, full_m = both.choice.metrics[AXIS_ALIGNED], both.choice.metrics[FULL]
    # Against the same reference: the validation trial's GPS course corrected for the current.
    assert full_m.heading_rms_deg < 0.6 * paper_m.heading_rms_deg
    assert full_m.trial_id == paper_m.trial_id == v.validation.trial.trial_id
    assert both.passed and all(g.passed for g in both.full.gates)
    assert both.coefficients.model == FULL
    # And the choice is right against the truth, not only against the course.
    assert truth_rms_deg(v.validation, both.full.coefficients) < truth_rms_deg(v.validation, both.paper.coefficients) / 3
    assert "full" in both.choice.reason and "heading RMS" in both.choice.reason


def test_the_paper_result_is_calibrate_unchanged(steel):
    v, both = steel
    alone = calibrate(v.calibration.trial, v.out_and_back.trial, v.validation.trial)
    assert alone.coefficients == both.paper.coefficients
    assert alone.gates == both.paper.gates


def test_full_document_and_record(steel):
    _, both = steel
    doc = both.document(vehicle_id="AUV-02", trials={"calibration": "t1"})
    assert doc["model"] == FULL and len(doc["soft_iron"]) == 3
    w = np.asarray(doc["soft_iron"])
    np.testing.assert_allclose(doc["scale"], np.diag(np.linalg.inv(w)))
    assert doc["bias"] == list(both.full.fit.underway_bias)
    assert doc["quality"]["gates_passed"] is True
    assert doc["quality"]["model_choice"]["chosen"] == FULL
    assert doc["quality"]["predicted_heading_sigma_max_deg"] < 1.0
    assert CoefficientSet.from_document(doc) == both.full.coefficients
    record = both.to_record()
    assert {"full_fit", "choose_model"} <= set(record)
    assert record["choose_model"]["chosen"] == FULL
    assert record["choose_model"]["full"]["heading_rms_deg"] < record["choose_model"][AXIS_ALIGNED]["heading_rms_deg"]
    assert record["coefficients"]["model"] == FULL
    json.dumps(record)
    json.dumps(doc)


def test_axis_aligned_vehicle_records_the_reason_of_the_choice(aligned):
    v, both = aligned
    assert both.full is not None and set(both.choice.metrics) == {AXIS_ALIGNED, FULL}
    assert both.choice.reason and "heading RMS" in both.choice.reason
    # Both models describe this vehicle; neither is much worse than the other.
    rms = {k: m.heading_rms_deg for k, m in both.choice.metrics.items()}
    assert abs(rms[AXIS_ALIGNED] - rms[FULL]) < 0.5
    # What the data give on the choice's reference (the validation trial's GPS course): about
    # 0.36° for the full model against 0.51° for the paper's, apart by far more than the 0.01°
    # tie — so the full model is the expected choice, by its heading RMS, not by a tie-break.
    assert rms[FULL] < rms[AXIS_ALIGNED] - 0.1
    assert both.chosen == FULL and both.coefficients == both.full.coefficients
    assert both.passed
    # Against the simulator's truth both sit at the AHRS-noise floor: the margin above is the
    # reference's (the course), and the choice costs nothing.
    assert truth_rms_deg(v.validation, both.full.coefficients) < 0.1
    assert truth_rms_deg(v.validation, both.paper.coefficients) < 0.1


def test_full_fit_error_leaves_the_papers_model_alone(monkeypatch):
    v = simulate_fleet_vehicle("AUV-01", preset="axis_aligned", seed=1)

    def refuse(*args, **kwargs):
        raise CalibrationError("the trials do not determine the model")

    monkeypatch.setattr(full_module, "full_fit", refuse)
    both = calibrate_both(v.calibration.trial, v.out_and_back.trial, v.validation.trial)
    assert both.full is None and both.chosen == AXIS_ALIGNED
    assert "do not determine" in both.full_error and "refused" in both.choice.reason
    assert both.coefficients == both.paper.coefficients
    assert both.to_record()["full_fit"] == {"error": "the trials do not determine the model",
                                            "error_type": "CalibrationError"}
    assert both.full_error == "CalibrationError: the trials do not determine the model"
    assert both.document(vehicle_id="AUV-01", trials={})["model"] == AXIS_ALIGNED


def test_models_setting(aligned):
    v, _ = aligned
    only = calibrate_both(v.calibration.trial, v.out_and_back.trial, v.validation.trial, models=AXIS_ALIGNED)
    assert only.full is None and only.chosen == AXIS_ALIGNED and "models=" in only.choice.reason
    with pytest.raises(ParameterError, match="models must be one of"):
        calibrate_both(v.calibration.trial, v.out_and_back.trial, models="ellipsoid")


def test_full_gates_fail_on_a_tight_uncertainty_limit(steel):
    _, both = steel
    tight = GateSettings(max_predicted_heading_sigma_deg=1e-6, max_full_outlier_fraction=1e-6)
    gates = {g.name: g for g in evaluate_full_gates(both.full.fit, both.full.validation, True, tight)}
    assert not gates["full_predicted_heading_sigma"].passed
    assert not gates["full_outliers_spin_total"].passed
    assert gates["full_fit_converged"].passed and gates["validation_heading_rms"].passed
    json.dumps([g.to_dict() for g in gates.values()])
