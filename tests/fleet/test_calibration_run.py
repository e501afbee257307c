"""The run service without Prefect: one skeleton for every level, typed steps into the store,
documents built whole, a repeat reused, a refusal stored, an unexpected error marks the run failed.

A real store (DuckDB, Parquet) and the simulator's trials; nothing of Prefect is imported."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from calibration.errors import CalibrationError
from calibration.levels import LEVEL_TABLE, level_of
from calibration.method import MethodSettings
from calibration.names import LevelName
from calibration.simulate import simulate_fleet_vehicle, write_trial_csv
from fleet.calibration_run import CalibrationOutcome, CalibrationRequest, CalibrationRun
from fleet.errors import TrialMismatchError
from storage.store import Store


@pytest.fixture(scope="module")
def fleet_store(tmp_path_factory):
    """AUV-71's spin test, out-and-back run and validation trial in a real store."""
    folder = tmp_path_factory.mktemp("files")
    store = Store.open(tmp_path_factory.mktemp("home"))
    sims = simulate_fleet_vehicle("AUV-71", seed=11)
    trials = {}
    for kind, sim in zip(("calibration", "out_and_back", "validation"), sims):
        path = folder / f"{kind}.csv"
        write_trial_csv(path, sim.trial)
        trials[kind] = store.trials.ingest_file(path, vehicle_id="AUV-71", kind=kind).trial_id
    return store, sims, trials


def test_the_service_loads_without_prefect():
    code = "import sys, fleet.calibration_run, fleet.drift_check, fleet.trial_processing; print(sorted(" \
           "m for m in ('prefect', 'fastapi', 'uvicorn') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]"


def test_every_level_has_its_steps_and_tag():
    settings = MethodSettings()
    assert [s.name for s in LEVEL_TABLE[LevelName.SPIN].steps(settings)] == ["sphere_fit", "gates"]
    assert [s.name for s in LEVEL_TABLE[LevelName.BACKSTEP].steps(settings)] == ["sphere_fit", "backstep",
                                                                                "validation", "gates"]
    assert [s.name for s in LEVEL_TABLE[LevelName.SWING].steps(settings)] == [
        "sphere_fit", "backstep", "swing_fit", "validation", "gates", "full_fit", "choose_model"]
    # the input-key tags keep equal trials at two levels apart; the whole method's is the models asked for
    assert {level_of(n).key_tag("both") for n in LevelName} == {"spin-level", "backstep-level", "both"}
    assert [level_of(n).rank for n in ("spin", "backstep", "swing")] == [0, 1, 2]


def test_a_spin_level_run_records_typed_steps_and_a_whole_document(fleet_store):
    store, sims, trials = fleet_store
    lines = []

    class Log:  # the progress lines, as a flow's run logger would get them
        def info(self, msg, *args):
            lines.append(msg % args)
        warning = info

    outcome = CalibrationRun(store, Log()).run(CalibrationRequest("AUV-71", LevelName.SPIN))
    assert isinstance(outcome, CalibrationOutcome) and outcome.level is LevelName.SPIN
    assert outcome.status == "published" and outcome.version == 1 and not outcome.reused, outcome.reasons
    doc = store.versions.get("AUV-71", 1)
    # built whole: the run, the level and the sensor are in the document as stored
    assert doc["run_id"] == outcome.run_id and doc["level"] == "spin" and doc["sensor_id"] == "default"
    assert doc["trials"] == {"calibration": trials["calibration"]}
    np.testing.assert_allclose(doc["bias"], sims.calibration.truth.bias, atol=2.0)
    run = store.runs.get_record(outcome.run_id)
    assert [s.step for s in run.steps] == ["sphere_fit", "gates", "coefficients"]
    assert run.status == "succeeded" and run.version == 1 and run.level == "spin"
    assert run.steps[0].outputs.fit.n_samples == run.steps[0].inputs.n_samples > 0
    assert any(line.startswith("sphere_fit: done in") for line in lines)
    assert any("version 1 of AUV-71 (level spin) stored as published" in line for line in lines)


def test_the_same_inputs_again_are_reused_and_add_nothing(fleet_store):
    store, _, _ = fleet_store
    before = len(store.versions.list("AUV-71"))
    again = CalibrationRun(store).run(CalibrationRequest("AUV-71", "spin"))
    assert again.reused and again.version == 1 and again.status == "published"
    assert len(store.versions.list("AUV-71")) == before


def test_the_whole_method_records_every_step_and_its_passes(fleet_store):
    store, _, trials = fleet_store
    outcome = CalibrationRun(store).run(CalibrationRequest("AUV-71", LevelName.SWING, tolerance_nT=20.0))
    assert outcome.level is LevelName.SWING and outcome.version == 2 and outcome.passes
    run = store.runs.get(outcome.run_id)
    assert [s["step"] for s in run["steps"]] == ["sphere_fit", "backstep", "swing_fit", "validation", "gates",
                                                "full_fit", "choose_model", "coefficients"]
    # the backstep step's passes are stored beside the steps, with it
    assert [p["step_nT"] for p in run["passes"]] == [p["step_nT"] for p in outcome.passes]
    assert run["parameters"]["level"] == "swing" and outcome.document["trials"] == trials


def test_a_refused_step_is_a_rejected_version_with_its_reason(fleet_store, monkeypatch):
    store, _, _ = fleet_store
    service = CalibrationRun(store)
    real_run_step = service.run_step

    def refusing(run_id, step, state, settings):
        if step.name == "backstep":
            raise CalibrationError("no out-and-back legs found in the run")
        return real_run_step(run_id, step, state, settings)

    monkeypatch.setattr(service, "run_step", refusing)
    outcome = service.run(CalibrationRequest("AUV-71", LevelName.BACKSTEP, tolerance_nT=25.0))
    assert outcome.status == "rejected" and outcome.document["model"] is None
    assert outcome.document["quality"]["failed_step"] == "backstep" and outcome.document["level"] == "backstep"
    assert store.runs.get(outcome.run_id)["status"] == "rejected"
    assert outcome.reasons[0]["message"].endswith("no out-and-back legs found in the run")


def test_an_unexpected_error_marks_the_run_failed_and_goes_on_up(fleet_store, monkeypatch):
    store, _, _ = fleet_store
    service = CalibrationRun(store)
    monkeypatch.setattr(service, "load", lambda inputs: (_ for _ in ()).throw(MemoryError("out of memory")))
    before = {r["run_id"] for r in store.runs.list(vehicle_id="AUV-71", limit=100)[0]}
    with pytest.raises(MemoryError):
        service.run(CalibrationRequest("AUV-71", LevelName.BACKSTEP, tolerance_nT=30.0))
    [new] = [r for r in store.runs.list(vehicle_id="AUV-71", limit=100)[0] if r["run_id"] not in before]
    assert new["status"] == "failed" and new["error"] == "load_trials: MemoryError: out of memory"


def test_a_trial_of_another_vehicle_is_a_coded_refusal(fleet_store):
    store, _, trials = fleet_store
    with pytest.raises(TrialMismatchError, match="belongs to vehicle AUV-71, not AUV-72") as refused:
        CalibrationRun(store).run(CalibrationRequest("AUV-72", LevelName.SPIN, trials["calibration"]))
    assert refused.value.code == "trial_mismatch" and refused.value.status == 422


def test_the_champion_comparison_on_the_run_s_own_target_equals_deriving_it_again(fleet_store):
    """The data set the run service hands the champion/challenger comparison (its validation
    target with the course through the water, the track, attitude, heading reference and the
    models' levelled fields) gives every coefficient set the figures the comparison would
    derive itself from the trial as loaded."""
    from calibration.method import MethodState, MethodTrials, method_steps, run_steps
    from calibration.names import TrialKind
    from calibration.swing import heading_reference
    from fleet.calibration_run import comparison_trials
    from fleet.publication import ComparisonTrial, _prepared_for, heading_and_total_rms

    store, _, trials = fleet_store
    loaded = store.trials.load_set(trials)
    settings = MethodSettings()
    run_trials = MethodTrials(loaded[TrialKind.CALIBRATION], loaded[TrialKind.OUT_AND_BACK],
                              loaded[TrialKind.VALIDATION])
    state = run_steps(method_steps(settings), MethodState(run_trials, settings), settings)
    dataset = {"trial_id": trials["validation"], "kind": "validation"}
    current = (state.full.fit.current_north_mps, state.full.fit.current_east_mps)
    for corrected_for in (current, None):  # the full model's document names a current; the paper's does not
        prepared = _prepared_for(comparison_trials(state), dataset, corrected_for)
        derived = ComparisonTrial.of(loaded[TrialKind.VALIDATION], dataset, corrected_for)
        assert prepared is not None and prepared.current_mps == derived.current_mps
        for coefficients in (state.full.coefficients, state.coefficients):
            assert prepared.field_of(coefficients) is not None  # both models' fields are reused
            ref = heading_reference(prepared.trial, coefficients.gps_delay_s, given=prepared.heading_ref)
            reused = heading_and_total_rms(prepared.trial, coefficients, prepared.track, ref, prepared.attitude,
                                           prepared.field_of(coefficients))
            assert reused == heading_and_total_rms(derived.trial, coefficients, derived.track)
