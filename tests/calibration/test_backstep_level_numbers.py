"""Issue 17, the ``backstep`` level in numbers (no Prefect): on a simulated trial set whose spin
site has a pier anomaly (so the sphere fit leaves a field-magnitude step at the turn), the
back-stepping brings the step below the paper's 20 nT, and the backstep-level coefficients
(no swing terms) head no better than the whole method's on the same validation trial."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.method import (BACKSTEP_LEVEL_STEPS, backstep_level_document, calibrate,
                                calibrate_backstep_level)
from calibration.coefficients import CoefficientSet
from calibration.simulate import TrialSettings, simulate_fleet_vehicle

#: The paper's back-stepping tolerance on the return-leg step (Table 6) [nT].
PAPER_STEP_NT = 20.0


def _heading_rms_against_truth_deg(coefficients: CoefficientSet, sim) -> float:
    heading = coefficients.heading_deg(sim.trial.mag, sim.trial.roll_deg, sim.trial.pitch_deg)
    err = (heading - sim.true_heading_deg + 180.0) % 360.0 - 180.0
    return float(np.sqrt(np.mean(err**2)))


@pytest.fixture(scope="module")
def anomaly_set():
    settings = TrialSettings(seed=3, site_anomaly_ned_nT=(150.0, -100.0, 300.0))
    sims = simulate_fleet_vehicle("AUV-B1", settings=settings, seed=3)
    backstep = calibrate_backstep_level(sims.calibration.trial, sims.out_and_back.trial, sims.validation.trial)
    swing = calibrate(sims.calibration.trial, sims.out_and_back.trial, sims.validation.trial)
    return sims, backstep, swing


def test_back_stepping_removes_the_step_at_the_turn(anomaly_set):
    _, state, _ = anomaly_set
    passes = state.backstep.result.passes
    print(f"step at the turn: {passes[0].step_nT:.2f} nT after the sphere fit, "
          f"{state.backstep.result.final_step_nT:.2f} nT after {len(passes) - 1} pass(es); |H| error on the legs "
          f"{passes[0].total_error_nT:.1f} → {passes[-1].total_error_nT:.1f} nT")
    # The anomaly at the spin site scales the sphere fit: |H| is off on the legs; back-stepping corrects it.
    assert abs(passes[0].total_error_nT) > 100.0 and abs(passes[-1].total_error_nT) < PAPER_STEP_NT
    assert len(passes) >= 2
    assert abs(state.backstep.result.final_step_nT) < PAPER_STEP_NT and state.backstep.result.converged
    # The back-stepped coefficients on the separate validation trial: no step at its turn either.
    assert abs(state.validation.step_nT) < PAPER_STEP_NT
    assert [s.name for s in BACKSTEP_LEVEL_STEPS] == ["sphere_fit", "backstep", "validation", "gates"]
    assert state.swing is None and state.coefficients.swing_rad == {k: 0.0 for k in "ABCDE"}


def test_a_backstep_level_document_heads_no_better_than_a_swing_level_one(anomaly_set):
    sims, state, swing = anomaly_set
    doc = backstep_level_document(state, vehicle_id="AUV-B1", trials={"calibration": "c", "out_and_back": "o"})
    q = doc["quality"]
    assert doc["level"] == "backstep" and q["level"] == "backstep" and q["not_done"] == ["swing_fit"]
    assert q["heading_validated"] is True and q["validation_heading_rms_deg"] == pytest.approx(
        state.validation.heading_rms_deg)
    assert {g["name"] for g in q["gates"]} >= {"sphere_residual", "backstep_converged", "backstep_plausible",
                                                "validation_heading_rms", "validation_step"}
    assert "swing_residual" not in {g["name"] for g in q["gates"]}
    backstep_truth = _heading_rms_against_truth_deg(state.coefficients, sims.validation)
    swing_truth = _heading_rms_against_truth_deg(swing.coefficients, sims.validation)
    print(f"validation heading RMS against GPS course: backstep {q['validation_heading_rms_deg']:.3f} deg, "
          f"swing {swing.validation.heading_rms_deg:.3f} deg; against the true heading: backstep "
          f"{backstep_truth:.3f} deg, swing {swing_truth:.3f} deg")
    assert q["validation_heading_rms_deg"] >= swing.validation.heading_rms_deg
    assert backstep_truth >= swing_truth
    # The same bias and scale as the whole method's (the swing acts on the heading only).
    np.testing.assert_allclose(state.coefficients.scale, swing.coefficients.scale, rtol=1e-9)
