"""Issue 14 item 3: the API serves reasons as ``{code, message, value, limit}`` and filters by code.

Runs, drift checks and versions are stored through the real store (a real DuckDB catalog);
records written before codes existed are put into the catalog as they were stored then (plain
strings, gates with ``threshold``/``reason``) and must read with the code ``legacy``.
"""

from __future__ import annotations

import json

import pytest

from calibration.reasons import Reason
from storage.store import Store
from storage.errors import StoreError


def _gate(name, passed, code, message, value=None, limit=None, causes=()):
    return {"name": name, "passed": passed, "code": code, "message": message, "value": value, "limit": limit,
            "causes": [c.to_dict() for c in causes]}


def _ids(r, key: str = "run_id") -> list:
    assert r.status_code == 200, r.text
    return [x[key] for x in r.json()["data"]]


@pytest.fixture
def runs(fresh):
    """Three finished runs of AUV-01: one rejected for an implausible sz, one for its validation
    heading, one recorded before codes (its gate as then stored) — messages that mean nothing."""
    store = Store.open(fresh.home)
    made = {}
    sz = Reason("backstep_implausible_sz", "zzz", 3.1, 2.0)
    for name, gates in {
        "sz": [_gate("backstep_plausible", False, "backstep_plausible", "qqq", causes=(sz,)),
               _gate("validation_heading_rms", True, "validation_heading_rms", "www", 0.4, 2.0)],
        "heading": [_gate("validation_heading_rms", False, "validation_heading_rms", "eee", 2.5, 2.0)],
        "legacy": [],
    }.items():
        made[name] = store.runs.create("AUV-01", inputs={"trials": dict(fresh.trial_ids)}, parameters={})
        store.runs.finish(made[name], "rejected", metrics={}, gates=gates)
    old = {"name": "validation_heading_rms", "passed": False, "value": 2.5, "threshold": 2.0,
           "reason": "validation heading RMS 2.5 deg exceeds the limit 2 deg"}
    with store._catalog.exclusive() as con:
        con.execute("INSERT INTO gate_results VALUES (?, 1, ?, false, ?)",
                    [made["legacy"], old["name"], json.dumps(old)])
    return made


def test_runs_filter_by_reason_code(fresh, fresh_client, runs):
    auth = fresh.auth("engineer")
    assert _ids(fresh_client.get("/v1/calibrations?reason=backstep_implausible_sz", headers=auth)) == [runs["sz"]]
    # A passed gate of that code is no reason: only the run that failed it.
    assert _ids(fresh_client.get("/v1/vehicles/AUV-01/calibrations?reason=validation_heading_rms",
                                 headers=auth)) == [runs["heading"]]
    r = fresh_client.get("/v1/calibrations?reason=legacy", headers=auth)
    assert _ids(r) == [runs["legacy"]] and r.json()["count"] == 1
    assert _ids(fresh_client.get("/v1/calibrations?reason=backstep_plausible&status=rejected", headers=auth)) == [
        runs["sz"]]
    bad = fresh_client.get("/v1/calibrations?reason=exceeds", headers=auth)
    assert bad.status_code == 422 and bad.json()["errors"][0]["field"] == "query.reason"


def test_run_gates_are_typed_and_old_ones_read_as_legacy(fresh, fresh_client, runs):
    auth = fresh.auth("engineer")
    gates = fresh_client.get(f"/v1/calibrations/{runs['legacy']}", headers=auth).json()["gates"]
    assert gates == [{"code": "legacy", "message": "validation heading RMS 2.5 deg exceeds the limit 2 deg",
                      "value": 2.5, "limit": 2.0, "name": "validation_heading_rms", "passed": False, "causes": []}]
    plausible = fresh_client.get(f"/v1/calibrations/{runs['sz']}", headers=auth).json()["gates"][0]
    assert plausible["causes"] == [{"code": "backstep_implausible_sz", "message": "zzz", "value": 3.1, "limit": 2.0}]


def test_drift_checks_and_versions_filter_by_code_and_read_old_text(fresh, fresh_client):
    store = Store.open(fresh.home)
    trial = fresh.trial_ids["validation"]
    flagged = store.drift.record("AUV-01", trial, 2, {"heading_rms_deg": 4.0}, True,
                                       [Reason("drift_heading_rms", "xxx", 4.0, 2.0)])
    store.drift.record("AUV-01", trial, 2, {"heading_rms_deg": 0.2}, False, [])
    with store._catalog.exclusive() as con:
        old = con.execute("INSERT INTO drift_checks (vehicle_id, trial_id, version, metrics, flagged, reasons, "
                          "checked_at) VALUES ('AUV-01', ?, 2, '{}', true, ?, now()) RETURNING id",
                          [trial, json.dumps(["heading RMS 3.0 deg exceeds 2 deg"])]).fetchone()[0]
        con.execute("UPDATE coefficient_versions SET reasons = ? WHERE vehicle_id = 'AUV-01' AND version = 1",
                    [json.dumps(["an old rejection"])])
    auth = fresh.auth("engineer")
    r = fresh_client.get("/v1/vehicles/AUV-01/drift-checks?reason=drift_heading_rms", headers=auth)
    assert _ids(r, "id") == [flagged] and r.json()["data"][0]["reasons"] == [
        {"code": "drift_heading_rms", "message": "xxx", "value": 4.0, "limit": 2.0}]
    r = fresh_client.get("/v1/vehicles/AUV-01/drift-checks?reason=legacy", headers=auth)
    assert _ids(r, "id") == [old] and r.json()["data"][0]["reasons"][0]["code"] == "legacy"
    assert fresh_client.get("/v1/vehicles/AUV-01/drift-checks", headers=auth).json()["count"] == 3
    # The seeded v3 was rejected for its validation heading; v1's reasons are the old text.
    assert _ids(fresh_client.get("/v1/vehicles/AUV-01/versions?reason=validation_heading_rms", headers=auth), "version") == [3]
    versions = fresh_client.get("/v1/vehicles/AUV-01/versions?reason=legacy", headers=auth).json()["data"]
    assert [(v["version"], v["reasons"][0]["message"]) for v in versions] == [(1, "an old rejection")]
    fleet = {v["vehicle_id"]: v for v in fresh_client.get("/v1/fleet", headers=auth).json()["data"]}
    assert fleet["AUV-01"]["last_drift_reasons"][0]["code"] in ("legacy", "drift_heading_rms")


def test_the_store_refuses_reasons_without_a_code(fresh):
    store = Store.open(fresh.home)
    with pytest.raises(StoreError, match="a reason must be a calibration.reasons.Reason"):
        store.drift.record("AUV-01", fresh.trial_ids["validation"], 2, {}, True, ["heading drifted"])
    run_id = store.runs.create("AUV-01", inputs={}, parameters={})
    with pytest.raises(StoreError, match="a gate outcome needs 'name', 'passed', 'code' and 'message'"):
        store.runs.finish(run_id, "rejected", metrics={}, gates=[{"name": "g", "passed": False}])


def test_openapi_types_every_reason(fresh_client):
    schemas = fresh_client.get("/openapi.json").json()["components"]["schemas"]
    reason = schemas["ReasonPublic"]["properties"]
    assert set(reason) == {"code", "message", "value", "limit"}
    assert set(schemas["GatePublic"]["properties"]) == {"code", "message", "value", "limit", "name", "passed", "causes"}

    def items_ref(schema: str, field: str) -> str:
        prop = schemas[schema]["properties"][field]
        options = prop.get("anyOf", [prop])
        return next(o["items"]["$ref"] for o in options if o.get("type") == "array")

    assert items_ref("RunDetailPublic", "gates").endswith("/GatePublic")
    for schema, field in (("DriftCheckPublic", "reasons"), ("VersionPublic", "reasons"),
                          ("FleetEntryPublic", "last_drift_reasons")):
        assert items_ref(schema, field).endswith("/ReasonPublic"), schema
