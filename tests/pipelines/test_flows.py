"""calibrate, ingest_trial, process_trial and drift_check through Prefect's real runtime."""

from __future__ import annotations

import json

import pytest

from calibration.simulate import (TrialSettings, axis_aligned_truth, simulate_mission, simulate_spin_test,
                                  vary_truth, write_trial_csv)
from calibration.method import STEPS
from pipelines.flows import calibrate, ingest_trial
from pipelines.flows import process_trial
from storage.store import Store

#: The steps a run of the whole method records (both models), then the version stored.
STEP_ORDER = tuple(step.name for step in STEPS) + ("coefficients",)



@pytest.fixture(scope="module")
def calibrated(tmp_path_factory, axis_aligned_set):
    """AUV-01 ingested through ingest_trial and calibrated once."""
    sims, files = axis_aligned_set
    home = str(tmp_path_factory.mktemp("home-e2e"))
    trials = {kind: ingest_trial(str(path), "AUV-01", kind, home=home) for kind, path in files.items()}
    outcome = calibrate("swing", "AUV-01", home=home)
    return home, sims, trials, outcome


def test_simulated_logs_in_published_version_out(calibrated, heading_rms_against_truth):
    home, sims, trials, outcome = calibrated
    assert outcome["status"] == "published", outcome["reasons"]
    assert outcome["version"] == 1 and not outcome["reused"]
    store = Store.open(home)
    served = store.versions.read_published("AUV-01")
    assert served["version"] == 1 and served["status"] == "published"
    assert served["trials"] == {k: t["trial_id"] for k, t in trials.items()}
    # The swing-corrected heading against the simulator's true heading on the separate validation trial.
    assert heading_rms_against_truth(served, sims.validation) < 0.3


def test_run_records_every_step_and_every_pass(calibrated):
    home, _, trials, outcome = calibrated
    run = Store.open(home).runs.get(outcome["run_id"])
    assert run["status"] == "succeeded" and run["version"] == 1
    assert [s["step"] for s in run["steps"]] == list(STEP_ORDER)
    steps = {s["step"]: s for s in run["steps"]}
    assert steps["sphere_fit"]["inputs"]["trial_id"] == trials["calibration"]["trial_id"]
    assert steps["sphere_fit"]["outputs"]["fit"]["bias"]
    backstep = steps["backstep"]["outputs"]["result"]
    assert len(run["passes"]) == len(backstep["passes"]) >= 1
    assert run["passes"][-1]["step_nT"] == pytest.approx(backstep["final_step_nT"])
    assert abs(backstep["final_step_nT"]) <= 20.0
    assert steps["validation"]["inputs"]["separate"] is True
    assert steps["validation"]["outputs"]["trial_id"] == trials["validation"]["trial_id"]
    assert all(g["passed"] for g in steps["gates"]["outputs"])
    # The full model validates better on this set (see the next test), so its under-way bias is published.
    assert steps["choose_model"]["outputs"]["chosen"] == "full"
    assert steps["coefficients"]["outputs"]["bias"] == steps["full_fit"]["outputs"]["fit"]["bias_underway"]
    assert steps["coefficients"]["outputs"]["bias"] != run["passes"][-1]["bias"]
    assert all(s["duration_s"] >= 0 for s in run["steps"])


def test_run_records_both_models_and_publishes_the_chosen_one(calibrated):
    home, _, trials, outcome = calibrated
    store = Store.open(home)
    run = store.runs.get(outcome["run_id"])
    steps = {s["step"]: s for s in run["steps"]}
    full = steps["full_fit"]["outputs"]
    assert len(full["fit"]["W"]) == 3 and full["fit"]["converged"]
    assert full["validation"]["trial_id"] == trials["validation"]["trial_id"]
    assert full["gates"] and all(g["passed"] for g in full["gates"])
    assert "covariance" in full["fit"] and full["fit"]["heading_sigma_by_sector_deg"]
    choice = steps["choose_model"]["outputs"]
    for name in ("axis-aligned", "full"):
        assert choice[name]["heading_rms_deg"] < 1.0 and choice[name]["gates_passed"] is True
    # What AUV-01's simulated set gives against the validation trial's course: about 0.36° for
    # the full model and 0.51° for the paper's, far apart beyond the 0.01° tie — so "full".
    assert choice["full"]["heading_rms_deg"] < choice["axis-aligned"]["heading_rms_deg"] - 0.1
    assert choice["chosen"] == "full" and "full validates better" in choice["reason"]
    served = store.versions.read_published("AUV-01")
    assert served["model"] == choice["chosen"] == outcome["model"]
    assert served["quality"]["model_choice"]["chosen"] == choice["chosen"]
    if choice["chosen"] == "full":
        assert len(served["soft_iron"]) == 3 and served["quality"]["model"] == "full"
        assert served["bias"] == full["fit"]["bias_underway"]
    assert run["parameters"]["models"] == "both"


def test_input_key_includes_the_models():
    from calibration.method import CalibrationSettings
    from fleet.run_inputs import input_key
    trials = {"calibration": "a", "out_and_back": "b"}
    keys = {input_key(trials, CalibrationSettings(), m) for m in ("both", "axis-aligned", "full")}
    assert len(keys) == 3


def test_a_refused_full_fit_publishes_the_papers_model(tmp_path, axis_aligned_set, monkeypatch):
    import calibration.full
    from calibration.errors import CalibrationError

    def refuse(*args, **kwargs):
        raise CalibrationError("the full fit gave a singular W; the trials do not determine the model")

    monkeypatch.setattr(calibration.full, "full_fit", refuse)
    _, files = axis_aligned_set
    home = str(tmp_path)
    for kind in ("calibration", "out_and_back"):
        ingest_trial(str(files[kind]), "AUV-21", kind, home=home)
    outcome = calibrate("swing", "AUV-21", home=home)
    assert outcome["status"] == "published" and outcome["model"] == "axis-aligned"
    run = Store.open(home).runs.get(outcome["run_id"])
    steps = {s["step"]: s["outputs"] for s in run["steps"]}
    assert [s["step"] for s in run["steps"]] == list(STEP_ORDER)
    assert "singular W" in steps["full_fit"]["error"]
    assert steps["choose_model"]["chosen"] == "axis-aligned" and "refused" in steps["choose_model"]["reason"]
    assert Store.open(home).versions.read_published("AUV-21")["model"] == "axis-aligned"


def test_rerun_on_same_inputs_adds_no_version(calibrated):
    home, _, _, first = calibrated
    again = calibrate("swing", "AUV-01", home=home)
    assert again["reused"] and again["version"] == first["version"] and again["run_id"] == first["run_id"]
    store = Store.open(home)
    assert len(store.versions.list("AUV-01")) == 1
    assert store.runs.list("AUV-01")[1] == 1
    # The automatic path agrees: the set was calibrated, nothing to do.
    out = process_trial(first["document"]["trials"]["calibration"], home=home)
    assert out["action"] == "already_calibrated" and out["version"] == 1


def test_artifacts_have_stable_keys(calibrated):
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import ArtifactFilter, ArtifactFilterKey

    with get_client(sync_client=True) as client:
        found = client.read_artifacts(artifact_filter=ArtifactFilter(key=ArtifactFilterKey(any_=[
            "calibration-auv-01", "backstep-auv-01"])))
    keys = {a.key for a in found}
    assert keys == {"calibration-auv-01", "backstep-auv-01"}
    markdown = next(a for a in found if a.key == "calibration-auv-01").data
    assert "| x |" in markdown and "published" in markdown


def test_yaw_only_spin_is_rejected_and_not_served(calibrated, tmp_path):
    home, sims, _, first = calibrated
    truth = axis_aligned_truth(vehicle_id="AUV-01")
    spin = simulate_spin_test(truth, TrialSettings(seed=8), yaw_only=True,
                              t0_s=float(sims.validation.trial.time_s[-1]) + 86400)
    path = tmp_path / "yaw-only.csv"
    write_trial_csv(path, spin.trial)
    record = ingest_trial(str(path), "AUV-01", "calibration", home=home)
    out = process_trial(record["trial_id"], home=home)
    assert out["action"] == "calibrated"
    assert out["calibration"]["status"] == "rejected"
    why = out["calibration"]["reasons"][0]
    assert why["code"] == "insufficient_excitation" and "z axis" in why["message"]
    assert why["message"].startswith("sphere_fit") and why["value"] < why["limit"]
    store = Store.open(home)
    run = store.runs.get(out["calibration"]["run_id"])
    assert run["status"] == "rejected" and "sphere_fit" in run["error"]
    assert [s["step"] for s in run["steps"]] == ["sphere_fit"] and "error" in run["steps"][0]["outputs"]
    # The vehicle keeps its last published version, in the catalog and in the served file.
    assert store.versions.latest_published("AUV-01")["version"] == first["version"]
    assert store.versions.read_published("AUV-01")["version"] == first["version"]
    rejected = store.versions.get("AUV-01", out["calibration"]["version"])
    assert rejected["status"] == "rejected" and "bias" not in rejected
    # It stays rejected: the same inputs again give the same rejected version.
    again = calibrate("swing", "AUV-01", calibration_trial=record["trial_id"], home=home)
    assert again["reused"] and again["status"] == "rejected" and again["version"] == rejected["version"]


def test_vehicle_with_only_a_rejected_run_is_served_nothing(tmp_path, axis_aligned_set):
    sims, files = axis_aligned_set
    home = str(tmp_path)
    spin = simulate_spin_test(axis_aligned_truth(vehicle_id="AUV-09"), TrialSettings(seed=9), yaw_only=True,
                              t0_s=float(sims.calibration.trial.time_s[0]))
    write_trial_csv(tmp_path / "spin.csv", spin.trial)
    ingest_trial(str(tmp_path / "spin.csv"), "AUV-09", "calibration", home=home)
    waiting = process_trial(Store.open(home).trials.list("AUV-09")[0][0].trial_id, home=home)
    assert waiting["action"] == "waiting" and "out_and_back" in waiting["reason"]
    ingest_trial(str(files["out_and_back"]), "AUV-09", "out_and_back", home=home)
    outcome = calibrate("swing", "AUV-09", home=home)
    assert outcome["status"] == "rejected"
    assert Store.open(home).versions.latest_published("AUV-09") is None
    assert Store.open(home).versions.read_published("AUV-09") is None


def test_drift_check_flags_changed_sensor(calibrated, tmp_path):
    home, sims, _, first = calibrated
    t0 = float(sims.validation.trial.time_s[-1]) + 2 * 86400
    same = simulate_mission(axis_aligned_truth(vehicle_id="AUV-01"), TrialSettings(seed=31), n_lanes=2,
                            lane_length_m=600.0, dive_s=200.0, surface_s=60.0, t0_s=t0)
    changed = simulate_mission(vary_truth(axis_aligned_truth(vehicle_id="AUV-01"), 3, bias_sd=600.0),
                               TrialSettings(seed=32), n_lanes=2, lane_length_m=600.0, dive_s=200.0, surface_s=60.0,
                               t0_s=t0 + 86400)
    results = {}
    for name, sim in (("same", same), ("changed", changed)):
        write_trial_csv(tmp_path / f"{name}.csv", sim.trial)
        record = ingest_trial(str(tmp_path / f"{name}.csv"), "AUV-01", "mission", home=home)
        out = process_trial(record["trial_id"], home=home)
        assert out["action"] == "drift_checked"
        results[name] = out["drift"]
    assert not results["same"]["flagged"], results["same"]["reasons"]
    assert results["same"]["metrics"]["heading_rms_deg"] < 1.0
    assert results["changed"]["flagged"] and {r["code"] for r in results["changed"]["reasons"]} & {
        "drift_heading_rms", "drift_total_rms"}
    checks, total = Store.open(home).drift.list("AUV-01")
    assert total == 2 and {c["flagged"] for c in checks} == {True, False}
    assert all(c["version"] == first["version"] for c in checks)


def test_ingest_trial_refuses_bad_file_without_retrying(tmp_path):
    from storage.errors import IngestError
    bad = tmp_path / "bad.csv"
    bad.write_text("time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg\n1.0,abc,2,3,0,0,36.5,49.7\n")
    with pytest.raises(IngestError, match="mag_x"):
        ingest_trial(str(bad), "AUV-05", "calibration", home=str(tmp_path / "home"))
    assert Store.open(tmp_path / "home").trials.list()[1] == 0


def test_unknown_vehicle_is_a_clear_error(tmp_path):
    from storage.errors import NotFoundError
    with pytest.raises(NotFoundError, match="no calibration"):
        calibrate("swing", "AUV-77", home=str(tmp_path))


def test_outcome_is_json_ready(calibrated):
    home, _, trials, outcome = calibrated
    # JSON types only: a tuple or a numpy array would not come back equal (or not at all).
    assert json.loads(json.dumps(outcome)) == outcome
    assert {"vehicle_id", "run_id", "version", "status", "reasons", "document", "reused", "model"} <= set(outcome)
    assert outcome["model"] == outcome["document"]["model"]
    assert (outcome["vehicle_id"], outcome["version"], outcome["status"], outcome["reasons"], outcome["reused"]) == (
        "AUV-01", 1, "published", [], False)
    store = Store.open(home)
    assert store.runs.get(outcome["run_id"])["version"] == 1
    # The document is the stored version 1, byte for byte but its current status (a later test may supersede it).
    stored = store.versions.get("AUV-01", 1)
    assert {k: v for k, v in outcome["document"].items() if k != "status"} == {
        k: v for k, v in stored.items() if k != "status"}
    assert outcome["document"]["trials"] == {k: t["trial_id"] for k, t in trials.items()}


def test_on_trial_ingested_without_a_worker_is_refused_and_the_trial_kept(tmp_path, axis_aligned_set):
    """No worker serves the store: the processing is not started anywhere (not in this process,
    not in a detached one: pipelines/submission.py says why), and says so with its code."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    from pipelines.automation import on_trial_ingested
    from pipelines.flows import ingest_path
    from pipelines.submission import WorkerUnavailableError

    _, files = axis_aligned_set
    ids = [ingest_path(tmp_path, files[k], vehicle_id="AUV-13", kind=k)["trial_id"] for k in ("calibration", "out_and_back")]
    with temporary_settings(restore_defaults={PREFECT_API_URL}), pytest.raises(WorkerUnavailableError) as raised:
        on_trial_ingested(tmp_path, ids[-1])
    assert raised.value.code == "worker_unavailable" and f"trial(s) {ids[-1]} stored but not processed" in str(raised.value)
    store = Store.open(tmp_path)
    assert store.trials.get(ids[-1]).kind == "out_and_back" and store.versions.list("AUV-13") == []
    assert store.runs.list(vehicle_id="AUV-13") == ([], 0) and not (tmp_path / "logs").exists()
