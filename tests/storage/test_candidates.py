"""Issue 17 in the catalog, on both backends: a candidate version with its champion/challenger
comparison (stored, listed, in the history with its summary, in the fleet summary, rejected by
an engineer) and the per-vehicle minimum level set twice (the second replaces the first)."""

from __future__ import annotations

import pytest

from storage_helpers import document
from storage.errors import ConflictError


def _comparison(outcome: str) -> dict:
    return {"champion_version": 1, "outcome": outcome, "tolerance_deg": 0.05, "tolerance_nT": 20.0,
            "summary": f"worse than version 1 in service beyond 0.05 deg: {outcome}",
            "datasets": [{"trial_id": "t_0", "kind": "validation", "champion": {"heading_rms_deg": 0.1},
                          "challenger": {"heading_rms_deg": 0.3}}]}


def test_a_candidate_is_stored_listed_in_the_history_and_rejected(store):
    store.versions.add("V-1", document(), status="published")
    candidate = store.versions.add("V-1", document(bias=(1, 2, 3)), status="candidate",
                                  comparison=_comparison("candidate"),
                                  reasons=[{"code": "champion_challenger", "message": "worse than version 1"}])
    assert candidate["version"] == 2 and candidate["status"] == "candidate"
    assert store.versions.latest_published("V-1")["version"] == 1
    [listed] = store.versions.candidates("V-1")
    assert listed["version"] == 2 and listed["comparison"]["outcome"] == "candidate"
    [compared] = store.versions.comparisons("V-1")
    assert compared["champion_version"] == 1 and compared["data"]["datasets"][0]["trial_id"] == "t_0"
    events = [e for e in store.history("V-1") if e["event"] == "comparison"]
    assert len(events) == 1 and events[0]["status"] == "candidate" and events[0]["version"] == 2
    assert events[0]["detail"] == "worse than version 1 in service beyond 0.05 deg: candidate"
    [row] = [r for r in store.fleet_summary() if r["vehicle_id"] == "V-1"]
    assert [c["version"] for c in row["candidates"]] == [2]
    rejected = store.versions.reject("V-1", 2, actor="eng", reason="not better")
    assert rejected["status"] == "rejected" and store.versions.candidates("V-1") == []
    with pytest.raises(ConflictError, match="not a candidate"):
        store.versions.reject("V-1", 1, actor="eng", reason="no")


def test_the_minimum_level_is_set_and_replaced(store):
    store.versions.add("V-2", document(), status="published")
    assert store.versions.min_level("V-2")["min_level"] == "swing"
    store.versions.set_min_level("V-2", "spin", actor="eng", reason="no GPS")
    again = store.versions.set_min_level("V-2", "backstep", actor="eng2", reason="GPS fitted")
    assert again["min_level"] == "backstep" and again["set_by"] == "eng2"
    assert store.versions.min_level("V-2")["reason"] == "GPS fitted"
