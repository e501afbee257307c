"""``remove_vehicle`` (issue 27): everything of a vehicle created by mistake goes, audited; a
vehicle in service is refused and nothing changes."""

from __future__ import annotations

import pytest

from calibration.record import StepRecord

from storage_helpers import Store, document, trial_columns, write_csv
from storage import ConflictError, NotFoundError, StoreError
from storage.repair import check_store
from storage.vehicle_removal import NO_VERSION, REMOVE_ACTION, remove_vehicle


def _vehicle_with_everything(store, tmp_path, vehicle_id: str, *, published: bool, seed: int = 0) -> list[str]:
    ids = [store.trials.ingest_file(write_csv(tmp_path / f"{vehicle_id}-{kind}.csv",
                                              trial_columns(300, seed=seed + i)),
                                    vehicle_id=vehicle_id, kind=kind).trial_id
           for i, kind in enumerate(("calibration", "out_and_back"))]
    run_id = store.runs.create(vehicle_id, inputs={"trials": ids}, parameters={"tolerance_nT": 20})
    store.runs.record_step(run_id, StepRecord("sphere_fit", {}, {"fit": {}}, duration_s=0.1))
    store.runs.finish(run_id, "rejected", metrics={}, gates=[{"name": "g", "passed": False, "code": "sphere_residual",
                                                              "message": "too large"}])
    store.versions.add(vehicle_id, document(), status="rejected", run_id=run_id,
                       reasons=[{"code": "sphere_residual", "message": "too large"}])
    if published:
        store.versions.add(vehicle_id, document(bias=(1, 2, 3)), status="published")
    store.drift.record(vehicle_id, ids[0], None, {"heading_rms_deg": 1.0}, False, [])
    return ids


def test_a_vehicle_made_by_mistake_is_removed_with_all_its_rows_and_files(store, tmp_path):
    kept = _vehicle_with_everything(store, tmp_path, "AUV-02", published=True)
    ids = _vehicle_with_everything(store, tmp_path, "AUV-022", published=False, seed=10)
    files = [store.trials.files.local_path(store.trials.get(t).data_path) for t in ids]
    assert all(f.exists() for f in files)
    removal = remove_vehicle(store, "AUV-022", actor="alice", reason="typo of AUV-02")
    assert (removal.trials, removal.runs, removal.versions, removal.drift_checks) == (2, 1, 1, 1)
    assert [v["vehicle_id"] for v in store.list_vehicles()] == ["AUV-02"]
    assert store.trials.list(vehicle_id="AUV-022")[1] == 0 and store.runs.list(vehicle_id="AUV-022")[1] == 0
    assert store.versions.list("AUV-022") == [] and store.drift.list("AUV-022")[1] == 0
    assert not any(f.exists() for f in files)
    assert not list((store.home / "versions" / "AUV-022").glob("v*.json"))
    last = store.versions.audit_log("AUV-022")[-1]
    assert (last["action"], last["actor"], last["version"], last["reason"]) == (
        REMOVE_ACTION, "alice", NO_VERSION, "typo of AUV-02")
    # the other vehicle is untouched, and catalog and files agree
    assert store.trials.list(vehicle_id="AUV-02")[1] == len(kept) and len(store.versions.list("AUV-02")) == 2
    report = check_store(store.home)
    assert report.ok, [f.line() for f in report.findings]


def test_a_vehicle_in_service_is_not_removed_and_nothing_changes(store, tmp_path):
    _vehicle_with_everything(store, tmp_path, "AUV-02", published=True)
    before = (store.trials.list(vehicle_id="AUV-02")[1], store.versions.list("AUV-02"), store.versions.audit_log("AUV-02"))
    with pytest.raises(ConflictError, match=r"vehicle AUV-02 has published coefficients \(v2\): a vehicle in service"):
        remove_vehicle(store, "AUV-02", actor="alice", reason="oops")
    assert (store.trials.list(vehicle_id="AUV-02")[1], store.versions.list("AUV-02"),
            store.versions.audit_log("AUV-02")) == before
    with pytest.raises(NotFoundError, match="no vehicle AUV-09"):
        remove_vehicle(store, "AUV-09", actor="alice", reason="oops")
    with pytest.raises(StoreError, match="needs the reason"):
        remove_vehicle(store, "AUV-02", actor="alice", reason=" ")


def test_a_vehicle_with_an_active_token_is_not_removed(store, tmp_path):
    _vehicle_with_everything(store, tmp_path, "AUV-05", published=False)
    token = store.tokens.create("vehicle", vehicle_id="AUV-05")
    with pytest.raises(ConflictError, match="active API token"):
        remove_vehicle(store, "AUV-05", actor="alice", reason="oops")
    assert [v["vehicle_id"] for v in store.list_vehicles()] == ["AUV-05"]
    assert token
