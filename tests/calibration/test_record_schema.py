"""Issue 14 item 1: the typed, versioned run record and its numbered upgrade."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from calibration.method import calibrate_both, run_record
from calibration.record import (SCHEMA_VERSION, ChoiceRecord, FullOutputs, PassRecord, RecordError, RunRecord,
                                StepRefusal, read_run_record, record_json, upgrade_v1_to_v2, upgraded)
from calibration.simulate import simulate_fleet_vehicle

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "run_record_v1.json"


@pytest.fixture(scope="module")
def v1() -> dict:
    """A run record as the store held it before the record was typed (commit 1052afb's flow)."""
    return json.loads(FIXTURE.read_text())


def test_a_version_1_record_is_read_through_the_upgrade(v1):
    assert "schema_version" not in v1
    record = read_run_record(v1)
    assert isinstance(record, RunRecord) and record.schema_version == SCHEMA_VERSION == 2
    assert [s.step for s in record.steps] == ["sphere_fit", "backstep", "swing_fit", "validation", "gates",
                                               "full_fit", "choose_model", "coefficients"]
    back = record.outputs("backstep")
    assert isinstance(back.result.passes[-1], PassRecord)
    assert back.result.final_step_nT == v1["steps"][1]["outputs"]["result"]["final_step_nT"]
    assert back.result.passes[-1].return_.total_nT == v1["passes"][-1]["return"]["total_nT"]
    assert isinstance(record.outputs("full_fit"), FullOutputs)
    assert record.outputs("full_fit").fit.bias_underway == tuple(v1["steps"][5]["outputs"]["fit"]["bias_underway"])
    choice = record.outputs("choose_model")
    assert isinstance(choice, ChoiceRecord) and choice.chosen == "full"
    assert choice.axis_aligned.heading_rms_deg == v1["steps"][6]["outputs"]["axis-aligned"]["heading_rms_deg"]
    assert record.metrics.model_choice == choice
    assert record.parameters.settings.gates.max_heading_rms_deg == 2.0
    assert len(record.gates) == len(v1["gates"]) and all(g.passed for g in record.gates)
    # Written back, the record is today's JSON plus its version.
    again = record_json(record)
    assert again["steps"][1]["outputs"] == v1["steps"][1]["outputs"]
    assert again["schema_version"] == 2


def test_the_upgrade_fills_what_older_version_1_records_lack(v1):
    old = copy.deepcopy(v1)
    del old["steps"][5]["outputs"]["fit"]["current_comp"], old["steps"][5]["outputs"]["fit"]["current_channels"]
    for p in old["steps"][1]["outputs"]["result"]["passes"] + old["passes"]:
        del p["notes"]
    # Read as version 2 it does not fit (its gates have no codes, its fit no current terms)...
    with pytest.raises(RecordError, match="lacks the field 'current_comp'|has fields its schema does not: reason, threshold"):
        read_run_record(dict(old, schema_version=2))
    up = upgrade_v1_to_v2(old)  # ...the numbered upgrade brings it forward
    assert up["schema_version"] == 2 and up["passes"][0]["notes"] == []
    record = read_run_record(old)
    assert record.outputs("full_fit").fit.current_comp == () and record.passes[0].notes == ()
    today = upgrade_v1_to_v2(v1)
    assert upgraded(today) == today  # a version-2 record is read as it is
    assert all(g["code"] == "legacy" and "limit" in g for g in today["gates"])


def test_a_renamed_or_mistyped_field_is_refused_naming_it(v1):
    renamed = copy.deepcopy(v1)
    renamed["steps"][2]["outputs"]["residual_deg"] = renamed["steps"][2]["outputs"].pop("residual_rms_deg")
    with pytest.raises(RecordError, match=r"steps\.swing_fit\.outputs.*residual_deg"):
        read_run_record(renamed)
    mistyped = copy.deepcopy(v1)
    mistyped["passes"][0]["step_nT"] = "12 nT"
    with pytest.raises(RecordError, match=r"passes\[0\]\.step_nT"):
        read_run_record(mistyped)
    with pytest.raises(RecordError, match="versions 1 to 2"):
        read_run_record(dict(v1, schema_version=3))


def test_the_numerics_produce_the_record_the_flow_stores():
    trials = [s.trial for s in simulate_fleet_vehicle("AUV-01", seed=5)]
    record = run_record(calibrate_both(*trials), vehicle_id="AUV-01", run_id="run_local")
    as_json = record_json(record)
    json.dumps(as_json, allow_nan=False)
    assert record_json(read_run_record(as_json)) == as_json
    assert record.metrics.model_choice.chosen == record.outputs("choose_model").chosen
    assert record.step("coefficients").inputs.trials.validation == trials[2].trial_id


def test_a_refused_full_fit_is_a_refusal_record(v1):
    refused = copy.deepcopy(v1)
    refused["steps"][5]["outputs"] = {"error": "the full fit gave a singular W", "error_type": "CalibrationError"}
    step = read_run_record(refused).step("full_fit")
    assert step.refused and step.outputs == StepRefusal("the full fit gave a singular W", "CalibrationError")
