"""Issue 14 item 3: structured reasons — verdicts read codes and numbers, never messages.

Every message is reworded (reversed, so that no word such as "exceeds" or "converge" survives)
and every verdict must stay where it was: the gates' pass/fail and codes, the reasons a version
is rejected for, the refusal codes (the drift flag: tests/pipelines/test_reasons_drift.py). Old records (plain strings, gates with
``threshold``/``reason``) read through the one upgrade with the code ``legacy``.
"""

from __future__ import annotations

import dataclasses

import pytest

from calibration.errors import (CalibrationError, InsufficientExcitationError, LegDetectionError, NonRealFitError,
                                ParameterError, ReferenceDateError, SwingReferenceError)
from calibration.gates import GateResult, GateSettings, evaluate_gates, failed_gate_reasons, failed_gate_records
from calibration.method import CalibrationSettings, calibrate
from calibration.reasons import Reason, ReasonCode, upgrade_gate, upgrade_reason, upgrade_reasons
from calibration.simulate import TrialSettings, simulate_fleet_vehicle


def reworded(text: str) -> str:
    return "".join(reversed(text)).upper() + " (reworded)"


def reword_reason(r: Reason) -> Reason:
    return dataclasses.replace(r, message=reworded(r.message))


def reword_gate(g):
    return dataclasses.replace(g, message=reworded(g.message), causes=tuple(reword_reason(c) for c in g.causes))


def verdicts(gates) -> list[tuple]:
    return [(g.name, g.passed, g.code, g.value, g.limit, tuple(c.code for c in g.causes)) for g in gates]


@pytest.fixture(scope="module")
def failing():
    """A calibration whose back-stepping neither converges (1 pass, a 1e-6 nT tolerance) nor stays
    plausible (sz may barely move), on a site with an anomaly."""
    settings = TrialSettings(seed=6, site_anomaly_ned_nT=(150.0, -100.0, 300.0))
    sims = simulate_fleet_vehicle("AUV-T3", settings=settings, seed=6)
    return calibrate(sims.calibration.trial, sims.out_and_back.trial, sims.validation.trial,
                     CalibrationSettings(tolerance_nT=1e-6, max_passes=1))


def test_backstep_findings_carry_codes_values_and_limits(failing):
    back = failing.backstep.result
    codes = [r.code for r in back.reasons]
    assert codes[0] == ReasonCode.BACKSTEP_NOT_CONVERGED
    first = back.reasons[0]
    assert first.value == pytest.approx(abs(back.final_step_nT)) and first.limit == 1e-6
    gate = {g.name: g for g in failing.gates}["backstep_converged"]
    assert not gate.passed and [c.code for c in gate.causes] == ["backstep_not_converged"]
    assert gate.to_dict()["causes"][0]["code"] == "backstep_not_converged"
    assert "backstep_not_converged" in {r.code for r in failing.failed_reasons}


def test_rewording_every_message_moves_no_gate_verdict(failing):
    back = failing.backstep.result
    scrambled = dataclasses.replace(back, reasons=tuple(reword_reason(r) for r in back.reasons))
    assert all(a.message != b.message for a, b in zip(back.reasons, scrambled.reasons))
    kwargs = dict(sphere=failing.sphere.fit, swing=failing.swing, validation=failing.validation,
                  validation_is_separate=True, settings=GateSettings())
    before = evaluate_gates(backstep=back, **kwargs)
    after = evaluate_gates(backstep=scrambled, **kwargs)
    assert verdicts(after) == verdicts(before)
    assert any(not g.passed for g in before)  # the test means something: some gate fails
    # The reasons a version is rejected for, from reworded gates and from their stored records.
    gates = [reword_gate(g) for g in before]
    codes = [r.code for r in failed_gate_reasons(before)]
    assert [r.code for r in failed_gate_reasons(gates)] == codes
    assert [r["code"] for r in failed_gate_records([g.to_dict() for g in gates])] == codes
    assert all(g.passed for g in gates) == all(g.passed for g in before)


def test_implausible_backstep_is_told_by_code(failing):
    """A plausibility finding with a message that says "converge" is still a plausibility finding."""
    back = failing.backstep.result
    odd = Reason(ReasonCode.BACKSTEP_IMPLAUSIBLE_SZ, "did not converge (a misleading message)", 5.0, 2.0)
    implausible = dataclasses.replace(back, plausible=False, reasons=back.reasons + (odd,))
    gates = {g.name: g for g in evaluate_gates(sphere=failing.sphere.fit, backstep=implausible, swing=failing.swing,
                                               validation=failing.validation, validation_is_separate=True)}
    assert [c.code for c in gates["backstep_converged"].causes] == ["backstep_not_converged"]
    assert [c.code for c in gates["backstep_plausible"].causes][-1] == "backstep_implausible_sz"


@pytest.mark.parametrize("error, code", [
    (CalibrationError("x"), "calibration_refused"), (ParameterError("x"), "parameter_out_of_range"),
    (ReferenceDateError("x"), "reference_date_out_of_range"), (NonRealFitError("x"), "sphere_fit_not_real"),
    (LegDetectionError("x"), "legs_not_found"), (SwingReferenceError("x"), "swing_reference_too_short"),
    (InsufficientExcitationError("x", axis="z", excitation=0.01, min_excitation=0.2), "insufficient_excitation")])
def test_refusals_have_stable_codes_whatever_their_message(error, code):
    reason = error.reason("sphere_fit")
    assert reason.code == code and reason.message == "sphere_fit: x"
    assert type(error)(*error.args, **_kwargs(error)).reason().code == code
    assert code in set(ReasonCode)


def _kwargs(error) -> dict:
    if isinstance(error, InsufficientExcitationError):
        return {"axis": error.axis, "excitation": error.excitation, "min_excitation": error.limit}
    return {}


def test_excitation_refusal_carries_value_and_limit():
    reason = InsufficientExcitationError("z flat", axis="z", excitation=0.01, min_excitation=0.2).reason()
    assert (reason.value, reason.limit) == (0.01, 0.2)


def test_old_records_upgrade_once_with_the_legacy_code():
    assert upgrade_reason("heading RMS 2.4 deg exceeds 2 deg") == Reason("legacy", "heading RMS 2.4 deg exceeds 2 deg")
    current = {"code": "drift_total_rms", "message": "m", "value": 500.0, "limit": 400.0}
    assert upgrade_reason(current).to_dict() == current
    assert [r.code for r in upgrade_reasons(["a", current])] == ["legacy", "drift_total_rms"]
    assert upgrade_reasons(None) == []
    old_gate = {"name": "validation_heading_rms", "passed": False, "value": 3.0, "threshold": 2.0,
                "reason": "validation heading RMS 3 deg exceeds the limit 2 deg"}
    assert upgrade_gate(old_gate) == {"name": "validation_heading_rms", "passed": False, "code": "legacy",
                                      "message": old_gate["reason"], "value": 3.0, "limit": 2.0, "causes": []}
    assert failed_gate_records([old_gate]) == [{"code": "legacy", "message": "validation_heading_rms: "
                                                + old_gate["reason"], "value": 3.0, "limit": 2.0}]
    new_gate = GateResult("sphere_residual", True, 10.0, 400.0, "ok")
    assert upgrade_gate(new_gate.to_dict()) == new_gate.to_dict()


def test_a_reason_needs_a_code():
    with pytest.raises(ValueError, match="non-empty code"):
        Reason("", "message")
    with pytest.raises(ValueError, match="'code' and 'message'"):
        Reason.from_dict({"message": "no code"})
