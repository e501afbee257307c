"""Coefficient versions, publish and roll-back, the published file, runs, drift checks, tokens."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.record import StepRecord

from storage_helpers import document
from storage import ConflictError, InvalidDocumentError, NotFoundError, StoreError
from storage.store import hash_secret


def test_versions_are_numbered_per_vehicle(store):
    a1 = store.versions.add("A", document(), status="published", run_id="run_" + "0" * 16)
    a2 = store.versions.add("A", document(), status="rejected", reasons=[{"code": "swing_residual", "message": "swing residual too large"}])
    b1 = store.versions.add("B", document(), status="published")
    assert (a1["version"], a2["version"], b1["version"]) == (1, 2, 1)
    assert a1["vehicle_id"] == "A" and a1["status"] == "published" and a1["created_at"].endswith("Z")
    assert store.versions.latest_published("A")["version"] == 1  # a rejected version is not served
    assert [r["message"] for r in store.versions.list("A")[1]["reasons"]] == ["swing residual too large"]


def test_publishing_supersedes_and_writes_the_file(store):
    store.versions.add("A", document(), status="published")
    store.versions.add("A", document(bias=(1, 2, 3)), status="published")
    assert [v["status"] for v in store.versions.list("A")] == ["superseded", "published"]
    served = store.versions.read_published("A")
    assert served["version"] == 2 and served["bias"] == [1, 2, 3] and served["status"] == "published"
    assert json.loads(store.versions.published_path("A").read_text()) == served
    assert store.versions.get("A", 1)["status"] == "superseded"  # the current status is served


def test_publish_reviewed_and_rollback(store):
    store.versions.add("A", document(), status="published")
    store.versions.add("A", document(bias=(5, 5, 5)), status="rejected", reasons=[{"code": "sphere_residual", "message": "gate"}])
    doc = store.versions.publish("A", 2, actor="alice", reason="reviewed: the gate was too strict")
    assert doc["status"] == "published" and store.versions.read_published("A")["version"] == 2
    back = store.versions.rollback("A", 1, actor="bob", reason="heading error on the mission")
    assert back["version"] == 1 and back["status"] == "published"
    assert [v["status"] for v in store.versions.list("A")] == ["published", "superseded"]
    assert store.versions.read_published("A")["version"] == 1
    log = store.versions.audit_log("A")
    assert [(e["action"], e["actor"], e["version"], e["previous_version"]) for e in log] == [
        ("publish", "pipeline", 1, None), ("publish_reviewed", "alice", 2, 1), ("rollback", "bob", 1, 2)]
    assert log[-1]["reason"] == "heading error on the mission" and log[-1]["acted_at"].endswith("Z")
    # The stored documents are immutable: version 2 still has its own bias.
    assert store.versions.get("A", 2)["bias"] == [5, 5, 5]


def test_a_move_forward_is_a_publish_and_the_created_status_stays(store):
    """Issue 27: ``rollback`` to a version newer than the published one is audited as a
    publish; the versions list and the history keep the status each version was created with."""
    for _ in range(3):
        store.versions.add("A", document(), status="published")
    store.versions.add("A", document(), status="rejected")
    store.versions.rollback("A", 1, actor="bob", reason="v3 heads off")
    store.versions.rollback("A", 2, actor="bob", reason="v2 was fine after all")
    assert [(e["action"], e["version"], e["previous_version"]) for e in store.versions.audit_log("A")[-2:]] == [
        ("rollback", 1, 3), ("publish", 2, 1)]
    listed = store.versions.list("A")
    assert [(v["created_status"], v["status"]) for v in listed] == [
        ("published", "superseded"), ("published", "published"), ("published", "superseded"), ("rejected", "rejected")]
    created = {e["version"]: e["status"] for e in store.history("A") if e["event"] == "version_created"}
    assert created == {1: "published", 2: "published", 3: "published", 4: "rejected"}


def test_publish_and_rollback_refusals(store):
    store.versions.add("A", document(), status="published")
    store.versions.add("A", document(), status="rejected")
    with pytest.raises(ConflictError, match="already the published one"):
        store.versions.rollback("A", 1, "bob", "why")
    with pytest.raises(ConflictError, match="use publish_version"):
        store.versions.rollback("A", 2, "bob", "why")
    with pytest.raises(NotFoundError, match="no coefficient version 9"):
        store.versions.publish("A", 9, "bob", "why")
    with pytest.raises(StoreError, match="needs a reason"):
        store.versions.publish("A", 2, "bob", " ")
    with pytest.raises(StoreError, match="needs the actor"):
        store.versions.publish("A", 2, "", "why")
    store.versions.publish("A", 2, "bob", "ok")
    with pytest.raises(ConflictError, match="use rollback"):
        store.versions.publish("A", 1, "bob", "why")


def test_invalid_documents(store):
    with pytest.raises(InvalidDocumentError, match="'scale' must be > 0"):
        store.versions.add("A", document(scale=(1, 0, 1)), status="published")
    with pytest.raises(InvalidDocumentError, match="'bias' must be 3 finite numbers"):
        store.versions.add("A", document(bias=(1, float("nan"), 1)), status="published")
    bad = store.versions.add("A", {"error": "no fit"}, status="rejected")
    with pytest.raises(InvalidDocumentError):
        store.versions.publish("A", bad["version"], "bob", "try")
    assert store.versions.read_published("A") is None and store.versions.latest_published("A") is None


def test_input_key_makes_reruns_idempotent(store):
    first = store.versions.add("A", document(), status="published", input_key="k1")
    again = store.versions.add("A", document(bias=(0, 0, 0)), status="published", input_key="k1")
    assert again == first and len(store.versions.list("A")) == 1
    assert store.versions.find_by_input_key("A", "k1")["version"] == 1
    assert store.versions.find_by_input_key("A", "k2") is None


def test_runs(store):
    run_id = store.runs.create("A", {"trials": ["t_0123456789abcdef"]}, {"tolerance_nT": 20.0})
    assert store.runs.get(run_id)["status"] == "running"
    store.runs.record_step(run_id, StepRecord("sphere_fit", {"n": 100}, {"bias": np.array([1.0, 2.0, 3.0])},
                                              duration_s=0.25))
    # a backstep step's passes are kept beside the steps, recorded with it
    store.runs.record_step(run_id, StepRecord("backstep", {}, {"result": {"passes": [
        {"pass": 1, "step_nT": 600.0}, {"pass": 2, "step_nT": 15.0}]}}, duration_s=0.5))
    store.runs.finish(run_id, "succeeded", {"heading_rms_deg": np.float32(0.5), "bad": float("nan")},
                     [{"name": "step", "passed": True, "value": 15.0, "code": "backstep_converged", "message": "ok"}],
                     version=1)
    run = store.runs.get(run_id)
    assert [s["step"] for s in run["steps"]] == ["sphere_fit", "backstep"]
    assert run["steps"][0]["outputs"] == {"bias": [1.0, 2.0, 3.0]} and run["steps"][0]["duration_s"] == 0.25
    assert [p["step_nT"] for p in run["passes"]] == [600.0, 15.0]
    assert run["gates"] == [{"name": "step", "passed": True, "value": 15.0, "limit": None, "code": "backstep_converged",
                             "message": "ok", "causes": []}]
    assert run["metrics"] == {"heading_rms_deg": 0.5, "bad": None} and run["version"] == 1
    with pytest.raises(ConflictError, match="already finished"):
        store.runs.finish(run_id, "failed", {}, [])
    other = store.runs.create("B", {}, {})
    store.runs.finish(other, "failed", {}, [], error="no out-and-back legs")
    runs, total = store.runs.list(status="failed")
    assert total == 1 and runs[0]["error"] == "no out-and-back legs"
    assert store.runs.list(vehicle_id="A")[1] == 1
    assert store.runs.list(since="2100-01-01")[1] == 0
    assert store.runs.list(limit=1, offset=1)[0][0]["run_id"] in (run_id, other)
    with pytest.raises(NotFoundError):
        store.runs.get("run_" + "f" * 16)


def test_drift_checks(store):
    first = store.drift.record("A", "t_0123456789abcdef", 1, {"field_rms_nT": 120.0}, False, [])
    second = store.drift.record("A", "t_0123456789abcdef", 1, {"field_rms_nT": 900.0}, True, [{"code": "drift_total_rms", "message": "drift"}])
    assert second > first
    checks, total = store.drift.list("A")
    assert total == 2 and checks[0]["flagged"] and [r["code"] for r in checks[0]["reasons"]] == ["drift_total_rms"]


def test_tokens(store):
    token_id, secret = store.tokens.create("vehicle", "AUV-01", label="sub 1")
    admin_id, admin_secret = store.tokens.create("admin")
    assert secret.startswith("mc_") and len(secret) > 40
    snapshot = store.tokens.read_snapshot()["tokens"]
    assert snapshot[hash_secret(secret)] == {"token_id": token_id, "role": "vehicle", "vehicle_id": "AUV-01"}
    assert secret not in store.tokens.snapshot_path.read_text()
    store.tokens.revoke(token_id)
    assert hash_secret(secret) not in store.tokens.read_snapshot()["tokens"]
    assert hash_secret(admin_secret) in store.tokens.read_snapshot()["tokens"]
    tokens = {t["token_id"]: t for t in store.tokens.list()}
    assert not tokens[token_id]["active"] and tokens[admin_id]["active"] and tokens[token_id]["label"] == "sub 1"
    with pytest.raises(StoreError, match="needs a vehicle_id"):
        store.tokens.create("vehicle")
    with pytest.raises(StoreError, match="role must be one of"):
        store.tokens.create("root")
    with pytest.raises(NotFoundError):
        store.tokens.revoke("tok_000000000000")


def test_published_file_is_rematerialised_on_open(store):
    store.versions.add("A", document(), status="published")
    store.versions.published_path("A").unlink()
    store.tokens.snapshot_path.unlink()
    from storage.store import Store
    reopened = Store.open(store.home)
    assert reopened.versions.read_published("A")["version"] == 1
    assert reopened.tokens.read_snapshot() == {"tokens": {}}
