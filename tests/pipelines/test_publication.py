"""Issue 17, champion and challenger: a calibration that passes its gates replaces the version
in service only when it is not worse on the same data; else it is a `candidate` that an engineer
publishes or rejects with a reason. Real Prefect runs, real DuckDB catalog."""

from __future__ import annotations

import pytest

from calibration.simulate import (TrialSettings, axis_aligned_truth, simulate_fleet_vehicle, simulate_mission,
                                  write_trial_csv)
from pipelines.flows import calibrate, ingest_trial
from config.settings import get_settings
from storage.errors import ConflictError
from storage.store import Store

DAY_S = 86400.0


def _ingest_set(home, folder, vehicle_id: str, seed: int, day: int) -> dict:
    """A simulated spin/out-and-back/validation set of the same vehicle (same truth), ``day``
    days after the first, ingested; returns the trial ids by kind."""
    t0 = TrialSettings().start_epoch_s + 7 * 3600.0 + day * DAY_S
    sims = simulate_fleet_vehicle(vehicle_id, seed=seed, t0_s=t0)
    ids = {}
    for kind, sim in zip(("calibration", "out_and_back", "validation"), sims):
        path = folder / f"{vehicle_id}-{seed}-{kind}.csv"
        write_trial_csv(path, sim.trial)
        ids[kind] = ingest_trial(str(path), vehicle_id, kind, home=home)["trial_id"]
    return ids


def _calibrate(home, vehicle_id: str, models: str, monkeypatch) -> dict:
    monkeypatch.setenv("MAGCAL_MODELS", models)
    get_settings(fresh=True)
    try:
        return calibrate("swing", vehicle_id, home=home)
    finally:
        monkeypatch.delenv("MAGCAL_MODELS")
        get_settings(fresh=True)


@pytest.fixture(scope="module")
def c1(tmp_path_factory):
    """Vehicle c1: v1 full model published; v2 on a new set with both models (not worse: published);
    v3 on a third set with MAGCAL_MODELS=axis-aligned (worse: must be a candidate)."""
    mp = pytest.MonkeyPatch()
    folder = tmp_path_factory.mktemp("c1-files")
    home = str(tmp_path_factory.mktemp("c1-home"))
    try:
        sets, outcomes = [], []
        for n, (seed, models) in enumerate(((5, "both"), (6, "both"), (7, "axis-aligned"))):
            sets.append(_ingest_set(home, folder, "c1", seed, day=3 * n))
            outcomes.append(_calibrate(home, "c1", models, mp))
    finally:
        mp.undo()
    return home, sets, outcomes


def test_first_version_has_no_champion_and_is_published(c1):
    home, sets, (first, _, _) = c1
    assert first["status"] == "published" and first["version"] == 1 and first["model"] == "full"
    assert "champion_comparison" not in first["document"]["quality"]
    assert all(c["version"] != 1 for c in Store.open(home).versions.comparisons("c1"))  # no champion to compare with


def test_a_recalibration_as_good_replaces_the_champion(c1):
    home, sets, (_, second, _) = c1
    assert second["status"] == "published" and second["version"] == 2, second["reasons"]
    comparison = second["document"]["quality"]["champion_comparison"]
    assert comparison["champion_version"] == 1 and comparison["outcome"] == "published"
    validation = comparison["datasets"][0]
    assert validation["trial_id"] == sets[1]["validation"] and validation["kind"] == "validation"
    assert abs(validation["challenger"]["heading_rms_deg"] - validation["champion"]["heading_rms_deg"]) <= 0.05


def test_c1_axis_aligned_after_full_is_a_candidate_not_published(c1):
    home, sets, (_, second, third) = c1
    assert third["version"] == 3 and third["status"] == "candidate", third["reasons"]
    assert third["model"] == "axis-aligned"
    store = Store.open(home)
    served = store.versions.read_published("c1")
    assert served["version"] == 2 and served["model"] == "full"  # the champion stays in service
    assert store.versions.latest_published("c1")["version"] == 2
    comparison = third["document"]["quality"]["champion_comparison"]
    assert comparison["champion_version"] == 2 and comparison["outcome"] == "candidate"
    assert comparison["champion_model"] == "full" and comparison["challenger_model"] == "axis-aligned"
    [validation] = comparison["datasets"]  # no mission log yet: the validation trial only
    assert validation["trial_id"] == sets[2]["validation"]
    # Both on the same data with the same reference: the paper's model is ~0.15° worse than full.
    assert validation["challenger"]["heading_rms_deg"] > validation["champion"]["heading_rms_deg"] + 0.05
    assert validation["challenger"]["n_heading_samples"] == validation["champion"]["n_heading_samples"] > 0
    assert third["reasons"][0]["code"] == "champion_challenger"  # structured reasons (code, message)
    assert "worse than version 2" in third["reasons"][0]["message"]
    # Recorded in the catalog, the history and the fleet summary.
    recorded = {c["version"]: c for c in store.versions.comparisons("c1")}
    assert recorded[3]["outcome"] == "candidate" and recorded[3]["champion_version"] == 2
    assert recorded[2]["outcome"] == "published"
    events = [e for e in store.history("c1") if e["event"] == "comparison"]
    assert [(e["version"], e["status"]) for e in events] == [(2, "published"), (3, "candidate")]
    assert "worse than version 2" in events[1]["detail"]
    [fleet] = [v for v in store.fleet_summary() if v["vehicle_id"] == "c1"]
    assert fleet["current_version"] == 2 and [c["version"] for c in fleet["candidates"]] == [3]
    assert fleet["candidates"][0]["comparison"]["outcome"] == "candidate"


def test_a_candidate_is_published_or_rejected_by_hand_with_a_reason(c1, tmp_path):
    import shutil
    home, _, _ = c1
    copy = tmp_path / "home"
    shutil.copytree(home, copy)  # the module's store stays as the other tests expect it
    store = Store.open(copy)
    with pytest.raises(ConflictError, match="not a candidate"):
        store.versions.reject("c1", 2, actor="eng", reason="no")
    rejected = store.versions.reject("c1", 3, actor="eng", reason="the full model is better")
    assert rejected["status"] == "rejected" and store.versions.read_published("c1")["version"] == 2
    assert store.versions.audit_log("c1")[-1]["action"] == "reject"
    published = store.versions.publish("c1", 3, actor="eng", reason="reviewed: the new compass mount")
    assert published["status"] == "published" and store.versions.read_published("c1")["version"] == 3
    assert store.versions.get("c1", 2)["status"] == "superseded"
    last = store.versions.audit_log("c1")[-1]
    assert (last["action"], last["version"], last["previous_version"]) == ("publish_reviewed", 3, 2)


def test_the_latest_mission_log_is_compared_too(c1, tmp_path):
    """With a mission log the comparison uses it as a second data set, same reference."""
    import shutil
    from fleet.publication import champion_challenger
    from calibration.coefficients import CoefficientSet
    home, sets, (_, _, third) = c1
    copy = tmp_path / "home"
    shutil.copytree(home, copy)
    t0 = TrialSettings().start_epoch_s + 20 * DAY_S
    mission = simulate_mission(axis_aligned_truth(vehicle_id="c1"), TrialSettings(seed=41), n_lanes=2,
                               lane_length_m=600.0, dive_s=200.0, surface_s=60.0, t0_s=t0)
    write_trial_csv(tmp_path / "mission.csv", mission.trial)
    store = Store.open(copy)
    mission_id = store.trials.ingest_file(tmp_path / "mission.csv", vehicle_id="c1", kind="mission").trial_id
    document = third["document"]
    outcome, comparison = champion_challenger(store, "c1", document, CoefficientSet.from_document(document),
                                              sets[2], store.trials.load, tolerance_deg=0.05, tolerance_nT=20.0)
    assert [d["kind"] for d in comparison["datasets"]] == ["validation", "mission"]
    assert comparison["datasets"][1]["trial_id"] == mission_id
    assert comparison["datasets"][1]["champion"]["heading_rms_deg"] is not None
    assert outcome == "candidate"
    # A generous tolerance lets the same challenger through.
    outcome, _ = champion_challenger(store, "c1", document, CoefficientSet.from_document(document), sets[2],
                                     store.trials.load, tolerance_deg=5.0, tolerance_nT=20.0)
    assert outcome == "published"
