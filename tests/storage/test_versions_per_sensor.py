"""Issue 17 item 3 in the catalog, on both backends: one coefficient set per magnetometer. A
version belongs to (vehicle, sensor): numbers are one series per vehicle, each sensor has its own
published version, file, roll-back and audit; the champion the comparison used is checked inside
the transaction that stores the new version (``champion_changed``)."""

from __future__ import annotations

import json

import pytest

from storage_helpers import document
from storage.sensors import SensorRequiredError


def _comparison(champion: int) -> dict:
    return {"champion_version": champion, "outcome": "published", "tolerance_deg": 0.05, "tolerance_nT": 20.0,
            "summary": f"not worse than version {champion} beyond 0.05 deg",
            "datasets": [{"trial_id": "t_0", "kind": "validation", "champion": {"heading_rms_deg": 0.30},
                          "challenger": {"heading_rms_deg": 0.29}}]}


def test_each_magnetometer_has_its_own_published_version_file_and_rollback(store):
    v1 = store.versions.add("V-1", document(), status="published")                                 # unnamed sensor
    v2 = store.versions.add("V-1", document(bias=(1, 2, 3), sensor_id="1234"), status="published")  # compass 1234
    v3 = store.versions.add("V-1", document(bias=(4, 5, 6), sensor_id="1234"), status="published")
    assert [v["version"] for v in (v1, v2, v3)] == [1, 2, 3]  # one gap-free series per vehicle
    statuses = {v["version"]: (v["sensor_id"], v["status"]) for v in store.versions.list("V-1")}
    assert statuses == {1: ("default", "published"), 2: ("1234", "superseded"), 3: ("1234", "published")}
    assert store.versions.published_sensors("V-1") == ["1234", "default"]
    assert store.versions.latest_published("V-1", "1234")["bias"] == [4, 5, 6]
    assert store.versions.latest_published("V-1", "default")["version"] == 1
    with pytest.raises(SensorRequiredError, match=r"several magnetometers \(1234, default\)"):
        store.versions.latest_published("V-1")
    with pytest.raises(SensorRequiredError):
        store.versions.read_published("V-1")
    home = store.home
    assert json.loads((home / "published" / "V-1.json").read_text())["version"] == 1  # the layout before sensors
    assert json.loads((home / "published" / "V-1" / "1234.json").read_text())["version"] == 3
    assert store.versions.read_published("V-1", "1234")["version"] == 3

    back = store.versions.rollback("V-1", 2, actor="eng", reason="compass 1234: back to v2")
    assert back["status"] == "published" and back["sensor_id"] == "1234"
    assert store.versions.latest_published("V-1", "default")["version"] == 1  # the other sensor is untouched
    assert json.loads((home / "published" / "V-1" / "1234.json").read_text())["version"] == 2
    last = store.versions.audit_log("V-1")[-1]
    assert (last["action"], last["version"], last["previous_version"], last["sensor_id"]) == ("rollback", 2, 3, "1234")
    assert [v["version"] for v in store.versions.list("V-1", sensor_id="1234")] == [2, 3]
    fleet = {(r["vehicle_id"], r["sensor_id"]): r["current_version"] for r in store.fleet_summary()}
    assert fleet == {("V-1", "1234"): 2, ("V-1", "default"): 1}
    events = store.history("V-1", sensor_id="default")
    assert {e["version"] for e in events if e["event"] == "version_created"} == {1}


def test_a_comparison_made_against_a_champion_no_longer_in_service_never_publishes(store):
    store.versions.add("V-2", document(sensor_id="s-a"), status="published")                 # v1, the champion
    comparison = _comparison(champion=1)  # the challenger was compared with v1 ...
    store.versions.add("V-2", document(bias=(9, 9, 9), sensor_id="s-a"), status="published")  # ... then v2 is published
    stored = store.versions.add("V-2", document(bias=(1, 1, 1), sensor_id="s-a"), status="published",
                                comparison=comparison, champion_version=1)
    assert stored["version"] == 3 and stored["status"] == "candidate"
    assert store.versions.latest_published("V-2")["version"] == 2  # v2 stays in service
    [row] = [v for v in store.versions.list("V-2") if v["version"] == 3]
    assert [r["code"] for r in row["reasons"]] == ["champion_changed"]
    assert "compared with version 1" in row["reasons"][0]["message"] and "version 2 is in service" in \
        row["reasons"][0]["message"]
    [compared] = store.versions.comparisons("V-2")
    assert compared["outcome"] == "candidate" and compared["sensor_id"] == "s-a"
    assert compared["data"]["champion_changed"] == {"compared_with": 1, "in_service": 2}
    assert [c["version"] for c in store.versions.candidates("V-2")] == [3]
    # The same comparison against the version in service now publishes.
    fresh = store.versions.add("V-2", document(bias=(2, 2, 2), sensor_id="s-a"), status="published",
                               comparison=_comparison(champion=2), champion_version=2)
    assert fresh["status"] == "published" and store.versions.latest_published("V-2")["version"] == 4


def test_a_first_version_decided_without_champion_waits_when_one_appeared_meanwhile(store):
    store.versions.add("V-3", document(sensor_id="s-b"), status="published")  # published while the challenger ran
    stored = store.versions.add("V-3", document(bias=(1, 2, 3), sensor_id="s-b"), status="published",
                                champion_version=None)
    assert stored["status"] == "candidate" and store.versions.latest_published("V-3")["version"] == 1
    # Another sensor's version is no champion of this one: the first of sensor s-c is published.
    other = store.versions.add("V-3", document(sensor_id="s-c"), status="published", champion_version=None)
    assert other["status"] == "published" and store.versions.published_sensors("V-3") == ["s-b", "s-c"]
