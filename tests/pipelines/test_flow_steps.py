"""Issue 14 item 2: one ordered list of steps run by the flow, and one owner of the input key."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.method import MethodSettings, calibrate_both, method_steps
from pipelines.flows import calibrate, ingest_trial
from pipelines.flows import process_trial
from fleet.run_inputs import RunInputs
from config.settings import get_settings
from storage.store import Store


@pytest.fixture
def models_axis_aligned(monkeypatch):
    monkeypatch.setenv("MAGCAL_MODELS", "axis-aligned")
    get_settings(fresh=True)
    yield
    monkeypatch.delenv("MAGCAL_MODELS")
    get_settings(fresh=True)


def test_axis_aligned_only_run_is_found_as_already_calibrated(tmp_path, axis_aligned_set, models_axis_aligned):
    _, files = axis_aligned_set
    home = str(tmp_path)
    trials = {kind: ingest_trial(str(files[kind]), "AUV-31", kind, home=home)["trial_id"]
              for kind in ("calibration", "out_and_back")}
    outcome = calibrate("swing", "AUV-31", home=home)
    assert outcome["model"] == "axis-aligned" and not outcome["reused"]
    store = Store.open(home)
    run = store.runs.get(outcome["run_id"])
    assert run["parameters"]["models"] == "axis-aligned"
    assert [s["step"] for s in run["steps"]] == [s.name for s in method_steps(MethodSettings(models="axis-aligned"))
                                                 ] + ["coefficients"]
    # The automatic processing asks the same question with the same key: nothing to do.
    out = process_trial(trials["out_and_back"], home=home)
    assert out["action"] == "already_calibrated" and out["version"] == outcome["version"]
    assert RunInputs.resolve(store, "AUV-31").key == run["parameters"]["input_key"]
    assert len(store.versions.list("AUV-31")) == 1


def test_the_flow_publishes_what_calibrate_both_computes(tmp_path, axis_aligned_set):
    """The flow runs the same steps as the numerics: the same coefficients to the last digit."""
    _, files = axis_aligned_set
    home = str(tmp_path)
    ids = {kind: ingest_trial(str(path), "AUV-32", kind, home=home)["trial_id"] for kind, path in files.items()}
    outcome = calibrate("swing", "AUV-32", home=home)
    store = Store.open(home)
    both = calibrate_both(*(store.trials.load(ids[k]) for k in ("calibration", "out_and_back", "validation")),
                          get_settings().calibration_settings(), models=get_settings().models)
    document = outcome["document"]
    assert document["model"] == both.chosen
    expected = both.coefficients.to_document_fields()
    np.testing.assert_array_equal(np.array(document["bias"], float), np.array(expected["bias"], float))
    run = store.runs.get(outcome["run_id"])
    steps = {s["step"]: s["outputs"] for s in run["steps"]}
    assert steps["choose_model"]["chosen"] == both.choice.chosen and steps["choose_model"]["reason"] == both.choice.reason
    assert steps["backstep"]["result"]["final_step_nT"] == pytest.approx(both.paper.backstep.result.final_step_nT,
                                                                        rel=0, abs=0)
