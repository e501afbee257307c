"""Many coefficient versions in one catalog transaction (``store.versions.add_many``, issue 28
item 3): numbered, superseded, audited and written as ``add`` does one by one; a refusal leaves
nothing — no row, no audit entry, no file — on both backends."""

from __future__ import annotations

import json

import pytest

from storage_helpers import document
from storage import InvalidDocumentError, StoreError
from storage.repair import check_store
from storage.repositories.versions import NewVersion


def files_under(store, folder: str) -> list[str]:
    root = store.home / folder
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*.json")) if root.exists() else []


def test_many_versions_in_one_call_are_numbered_superseded_and_audited(store):
    stored = store.versions.add_many([
        NewVersion("A", document(bias=(1, 0, 0)), "published", run_id="run-a1"),
        NewVersion("B", document(bias=(2, 0, 0)), "published"),
        NewVersion("A", document(bias=(3, 0, 0)), "published"),
        NewVersion("B", document(bias=(4, 0, 0)), "rejected",
                   reasons=[{"code": "sphere_residual", "message": "gate"}]),
        NewVersion("A", document(bias=(5, 0, 0)), "published"),
    ])
    assert [(d["vehicle_id"], d["version"], d["status"]) for d in stored] == [
        ("A", 1, "published"), ("B", 1, "published"), ("A", 2, "published"), ("B", 2, "rejected"),
        ("A", 3, "published")]
    assert [v["status"] for v in store.versions.list("A")] == ["superseded", "superseded", "published"]
    assert [v["status"] for v in store.versions.list("B")] == ["published", "rejected"]
    assert stored[4]["publication"]["sequence"] == 3  # the vehicle's third publication
    assert [(e["action"], e["version"], e["previous_version"]) for e in store.versions.audit_log("A")] == [
        ("publish", 1, None), ("publish", 2, 1), ("publish", 3, 2)]
    assert len(store.versions.audit_log("B")) == 1
    assert store.versions.read_published("A")["bias"] == [5, 0, 0]
    assert store.versions.read_published("B")["version"] == 1
    assert files_under(store, "versions") == ["A/audit.json", "A/v000001.json", "A/v000002.json", "A/v000003.json",
                                              "B/audit.json", "B/v000001.json", "B/v000002.json"]
    assert len(json.loads((store.home / "versions" / "A" / "audit.json").read_text())["entries"]) == 3
    assert check_store(store.home).ok


def test_one_call_and_one_version_at_a_time_store_the_same(store):
    store.versions.add("A", document(), status="published")
    store.versions.add("A", document(bias=(1, 2, 3)), status="published")
    store.versions.add_many([NewVersion("B", document(), "published"),
                             NewVersion("B", document(bias=(1, 2, 3)), "published")])
    strip = ("vehicle_id", "created_at", "status_changed_at", "document")
    a, b = ([{k: v for k, v in r.items() if k not in strip} for r in store.versions.list(x)] for x in "AB")
    assert a == b and len(a) == 2
    assert store.versions.read_published("A")["publication"]["sequence"] == \
        store.versions.read_published("B")["publication"]["sequence"] == 2


def test_an_input_key_given_again_gives_the_first_version(store):
    first = store.versions.add_many([NewVersion("A", document(), "published", input_key="k1"),
                                     NewVersion("A", document(bias=(9, 9, 9)), "published", input_key="k1"),
                                     NewVersion("A", document(bias=(7, 7, 7)), "published", input_key="k2")])
    assert [d["version"] for d in first] == [1, 1, 2]
    again = store.versions.add_many([NewVersion("A", document(bias=(8, 8, 8)), "published", input_key="k2")])
    assert again[0]["version"] == 2 and again[0]["bias"] == [7, 7, 7]
    assert len(store.versions.list("A")) == 2 and len(store.versions.audit_log("A")) == 2


def test_a_stale_comparison_in_the_same_call_keeps_the_version_a_candidate(store):
    stored = store.versions.add_many([NewVersion("A", document(), "published"),
                                      NewVersion("A", document(bias=(1, 1, 1)), "published", champion_version=None)])
    assert [d["status"] for d in stored] == ["published", "candidate"]  # compared with none; version 1 is now
    assert store.versions.read_published("A")["version"] == 1
    assert [c["version"] for c in store.versions.candidates("A")] == [2]


def test_a_refused_document_leaves_nothing(store):
    bad = {k: v for k, v in document().items() if k != "bias"}
    with pytest.raises(InvalidDocumentError):
        store.versions.add_many([NewVersion("A", document(), "published"), NewVersion("A", bad, "published")])
    with pytest.raises(StoreError, match="status must be"):
        store.versions.add_many([NewVersion("A", document(), "published"), NewVersion("A", document(), "served")])
    assert store.versions.list("A") == [] and store.versions.audit_log() == []
    assert store.list_vehicles() == []
    assert files_under(store, "versions") == [] and files_under(store, "published") == []
    assert store.versions.add_many([]) == []


def test_a_failure_inside_the_transaction_rolls_back_every_version(store):
    store.versions.add("A", document(), status="published")
    with pytest.raises(StoreError, match="comparison's outcome"):
        store.versions.add_many([
            NewVersion("A", document(bias=(1, 0, 0)), "published"),
            NewVersion("B", document(bias=(2, 0, 0)), "published"),
            NewVersion("B", document(bias=(3, 0, 0)), "candidate",
                       comparison={"outcome": "bogus", "champion_version": 1, "tolerance_deg": 0.5}),
        ])
    assert [v["version"] for v in store.versions.list("A")] == [1]
    assert store.versions.list("B") == [] and len(store.versions.audit_log()) == 1
    assert [v["vehicle_id"] for v in store.list_vehicles()] == ["A"]
    assert store.versions.read_published("A")["version"] == 1
    assert files_under(store, "versions") == ["A/audit.json", "A/v000001.json"]
    assert files_under(store, "published") == ["A.json"]
    assert check_store(store.home).ok
