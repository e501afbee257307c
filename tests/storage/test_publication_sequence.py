"""Issue 25: every publication event of a vehicle takes the next number of one monotonic
publication sequence, recorded in the catalog (migration 014) and carried by the served document
with the time it was published (runs on the DuckDB file and on PostgreSQL)."""

from __future__ import annotations

import json

from storage_helpers import document


def _publication(doc: dict) -> tuple[int, str]:
    return doc["publication"]["sequence"], doc["publication"]["published_at"]


def test_publish_reviewed_publish_and_rollback_each_take_a_higher_sequence(store):
    v1 = store.versions.add("A", document(), status="published")
    v2 = store.versions.add("A", document(bias=(1, 2, 3)), status="published")
    store.versions.add("A", document(bias=(4, 5, 6)), status="rejected",
                       reasons=[{"code": "sphere_residual", "message": "gate"}])
    v3 = store.versions.publish("A", 3, actor="alice", reason="reviewed")
    back = store.versions.rollback("A", 1, actor="bob", reason="v3 steers badly")
    assert [_publication(d)[0] for d in (v1, v2, v3, back)] == [1, 2, 3, 4]
    assert back["version"] == 1 and back["publication"]["published_at"].endswith("Z")
    assert back["publication"]["published_at"] >= v3["publication"]["published_at"]
    # The served file, the catalog's published document and the audit agree on it.
    served = store.versions.read_published("A")
    assert served == store.versions.latest_published("A") and _publication(served)[0] == 4
    assert [e.get("publication_seq") for e in store.versions.audit_log("A")] == [1, 2, 3, 4]
    audit_file = json.loads(store.versions.audit_record_path("A").read_text())
    assert [e["publication_seq"] for e in audit_file["entries"]] == [1, 2, 3, 4]
    # A superseded version fetched by number carries no publication: only the published one does.
    assert "publication" not in store.versions.get("A", 2)


def test_the_sequence_is_per_vehicle_and_a_rejected_version_takes_none(store):
    store.versions.add("A", document(), status="published")
    rejected = store.versions.add("A", document(), status="rejected", reasons=[{"code": "x", "message": "x"}])
    b = store.versions.add("B", document(), status="published")
    a2 = store.versions.add("A", document(bias=(1, 1, 1)), status="published")
    assert "publication" not in rejected
    assert _publication(b)[0] == 1 and _publication(a2)[0] == 2


def test_an_idempotent_rerun_returns_the_published_document_with_its_publication(store):
    first = store.versions.add("A", document(), status="published", input_key="k")
    again = store.versions.add("A", document(), status="published", input_key="k")
    assert again["version"] == first["version"] and again["publication"] == first["publication"]
