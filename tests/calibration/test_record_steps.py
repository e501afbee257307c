"""Issue 14 item 2: the method as one ordered list of named steps."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.method import (PAPER_STEPS, STEPS, MethodSettings, MethodState, MethodTrials, calibrate,
                                calibrate_both, method_steps, run_steps)
from calibration.record import record_json
from calibration.simulate import simulate_fleet_vehicle


@pytest.fixture(scope="module")
def trials():
    sims = simulate_fleet_vehicle("AUV-01", seed=5)
    return tuple(s.trial for s in sims)


def test_the_steps_in_order():
    assert [s.name for s in STEPS] == ["sphere_fit", "backstep", "swing_fit", "validation", "gates", "full_fit",
                                       "choose_model"]
    assert STEPS[:len(PAPER_STEPS)] == PAPER_STEPS
    assert [s.name for s in method_steps(MethodSettings(models="axis-aligned"))] == [
        "sphere_fit", "backstep", "swing_fit", "validation", "gates", "choose_model"]
    assert method_steps(MethodSettings(models="full")) == STEPS


def test_calibrate_is_the_paper_steps_run_in_order(trials):
    spin, run, validation = trials
    state = run_steps(PAPER_STEPS, MethodState(MethodTrials(spin, run, validation)), MethodSettings())
    result = calibrate(spin, run, validation)
    assert state.choice is None and state.full is None
    np.testing.assert_array_equal(state.coefficients.bias, result.coefficients.bias)
    assert state.validation.heading_rms_deg == result.validation.heading_rms_deg
    assert [g.to_dict() for g in state.gates] == [g.to_dict() for g in result.gates]


def test_each_step_records_json_ready_inputs_and_outputs(trials):
    import json
    spin, run, validation = trials
    settings = MethodSettings()
    state = MethodState(MethodTrials(spin, run, validation))
    for step in STEPS:
        inputs = step.inputs(state, settings)
        state = step.run(state, settings)
        json.dumps({"inputs": record_json(inputs), "outputs": record_json(step.outputs(state))}, allow_nan=False)
    both = calibrate_both(spin, run, validation)
    assert state.choice.chosen == both.chosen and state.choice.reason == both.choice.reason
    assert record_json(step.outputs(state)) == both.choice.to_dict()
