"""Issue 17 item 3 in the API and the CLI: one published document per magnetometer. A vehicle
with published versions for two sensors is served each with ``?sensor=``, refused (409, one line
naming both) without; roll-back, history, fleet and coefficients act on or show the sensor."""

from __future__ import annotations

import json

from service_helpers import magcal, make_client, one_line_error

from storage.store import Store

LATEST = "/v1/vehicles/AUV-01/coefficients/latest"


def _second_compass(fresh) -> tuple[dict, dict]:
    """AUV-01's seed has v2 published for its unnamed sensor; add v4, v5 for compass rm3100-b."""
    store = Store.open(fresh.home)
    doc = {k: v for k, v in store.versions.get("AUV-01", 2).items() if k not in ("version", "status", "created_at")}
    v4 = store.versions.add("AUV-01", dict(doc, sensor_id="rm3100-b", bias=[b + 5 for b in doc["bias"]]),
                            status="published", champion_version=None)
    v5 = store.versions.add("AUV-01", dict(doc, sensor_id="rm3100-b", bias=[b + 6 for b in doc["bias"]]),
                            status="published", champion_version=4)
    return v4, v5


def test_the_api_serves_each_sensor_and_refuses_to_guess(fresh):
    v4, v5 = _second_compass(fresh)
    assert (v4["version"], v4["status"], v5["version"], v5["status"]) == (4, "published", 5, "published")
    with make_client(fresh) as c:
        auth = fresh.auth("vehicle1")
        several = c.get(LATEST, headers=auth)
        assert several.status_code == 409
        detail = several.json()["detail"]
        assert "several magnetometers (default, rm3100-b)" in detail and "?sensor=" in detail and "\n" not in detail
        assert c.head(LATEST, headers=auth).status_code == 409
        named = c.get(LATEST + "?sensor=rm3100-b", headers=auth)
        assert named.status_code == 200 and named.json()["version"] == 5
        assert named.headers["X-Coefficient-Version"] == "5"
        assert c.get(LATEST + "?sensor=default", headers=auth).json()["version"] == 2
        assert c.get(LATEST + "?sensor=hmc-9", headers=auth).status_code == 404
        tag = named.headers["ETag"]
        assert c.get(LATEST + "?sensor=rm3100-b", headers=dict(auth, **{"If-None-Match": tag})).status_code == 304
        eng = fresh.auth("engineer")
        back = c.post("/v1/vehicles/AUV-01/coefficients/rollback", headers=eng,
                      json={"to_version": 4, "reason": "compass rm3100-b: back to v4"})
        assert back.status_code == 200 and back.json()["version"] == 4 and back.json()["sensor_id"] == "rm3100-b"
        assert c.get(LATEST + "?sensor=rm3100-b", headers=auth).json()["version"] == 4  # the cache follows the file
        assert c.get(LATEST + "?sensor=default", headers=auth).json()["version"] == 2   # the other sensor stays
        listed = c.get("/v1/vehicles/AUV-01/versions?sensor=rm3100-b", headers=eng).json()
        assert [(v["version"], v["status"]) for v in listed["data"]] == [(4, "published"), (5, "superseded")]
        assert {v["sensor_id"] for v in listed["data"]} == {"rm3100-b"} and listed["count"] == 2


def test_the_cli_names_the_sensor_in_coefficients_rollback_history_and_fleet(fresh):
    _second_compass(fresh)
    line = one_line_error(magcal("coefficients", "--vehicle", "AUV-01", home=fresh.home))
    assert "several magnetometers (default, rm3100-b)" in line and "--sensor ID" in line
    doc = json.loads(magcal("coefficients", "--vehicle", "AUV-01", "--sensor", "rm3100-b", home=fresh.home,
                            check=0).stdout)
    assert doc["version"] == 5
    magcal("rollback", "--vehicle", "AUV-01", "--sensor", "rm3100-b", "--reason", "redo the swing", home=fresh.home,
           check=0)
    store = Store.open(fresh.home)
    assert store.versions.latest_published("AUV-01", "rm3100-b")["version"] == 4
    assert store.versions.latest_published("AUV-01", "default")["version"] == 2
    history = json.loads(magcal("history", "--vehicle", "AUV-01", "--sensor", "rm3100-b", "--json",
                                home=fresh.home, check=0).stdout)
    assert [v["version"] for v in history["versions"]] == [4, 5]
    assert {e["sensor_id"] for e in history["events"] if e["event"] == "version_created"} == {"rm3100-b"}
    fleet = json.loads(magcal("fleet", "--json", home=fresh.home, check=0).stdout)
    rows = {(r["vehicle_id"], r["sensor_id"]): r["current_version"] for r in fleet}
    assert rows[("AUV-01", "default")] == 2 and rows[("AUV-01", "rm3100-b")] == 4
    table = magcal("fleet", home=fresh.home, check=0).stdout.splitlines()
    assert table[0].split()[:2] == ["vehicle", "sensor"]
    assert [line.split()[:3] for line in table[1:] if line.startswith("AUV-01")] == [
        ["AUV-01", "default", "2"], ["AUV-01", "rm3100-b", "4"]]


def test_a_real_comparison_goes_stale_when_an_engineer_rolls_back_before_it_is_stored(fresh):
    # fleet.publication compares with the version in service (v2); before the store adds the
    # challenger, an engineer rolls back to v1: the challenger must not replace v1 on that comparison.
    from calibration.coefficients import CoefficientSet
    from fleet.publication import champion_challenger
    from fleet.calibration_run import compared_with
    store = Store.open(fresh.home)
    champion = store.versions.latest_published("AUV-01")
    same = {k: v for k, v in champion.items() if k not in ("version", "status", "created_at")}
    outcome, comparison = champion_challenger(store, "AUV-01", same, CoefficientSet.from_document(same),
                                              dict(same["trials"]), store.trials.load, tolerance_deg=0.05,
                                              tolerance_nT=20.0)
    assert (outcome, comparison["champion_version"]) == ("published", 2)
    store.versions.rollback("AUV-01", 1, actor="eng", reason="v2 heads off on the mission")
    stored = store.versions.add("AUV-01", same, status=outcome, comparison=comparison,
                                **compared_with(outcome, comparison))
    assert stored["status"] == "candidate" and store.versions.latest_published("AUV-01")["version"] == 1
    assert store.versions.read_published("AUV-01")["version"] == 1
    [row] = [v for v in store.versions.list("AUV-01") if v["version"] == stored["version"]]
    assert row["reasons"][0]["code"] == "champion_changed"
