"""The API in-process (TestClient): documents, ETags, signatures, lists, publish/roll-back, errors."""

from __future__ import annotations

import json
import sys
import types

import pytest

from services.signing import load_public_key_pem, verify_document
from storage.store import Store

LATEST = "/v1/vehicles/AUV-01/coefficients/latest"


# ---- the hot path ----------------------------------------------------------------------------

def test_latest_is_the_signed_published_document_with_a_strong_etag(client, seeded):
    r = client.get(LATEST, headers=seeded.auth("vehicle1"))
    assert r.status_code == 200 and r.headers["content-type"] == "application/json"
    doc = r.json()
    assert doc["vehicle_id"] == "AUV-01" and doc["version"] == 2 and doc["status"] == "published"
    for name in ("bias", "scale", "swing_rad", "gps_delay_s", "reference_field", "quality", "trials", "created_at"):
        assert name in doc
    etag = r.headers["etag"]
    assert etag.startswith('"') and not etag.startswith("W/")
    import hashlib
    assert etag.strip('"') == hashlib.sha256(r.content).hexdigest()[:32]
    key = client.get("/v1/keys/signing").json()
    assert key["alg"] == "Ed25519" and doc["signature"]["key_id"] == key["key_id"]
    assert verify_document(doc, load_public_key_pem(key["public_key_pem"]))
    assert r.headers["x-coefficient-version"] == "2"


@pytest.mark.parametrize("form", ["{etag}", "W/{etag}", '"nope", {etag}', "*", ' {etag} , "x"'])
def test_if_none_match_forms_give_304_with_no_body(client, seeded, form):
    etag = client.get(LATEST, headers=seeded.auth("vehicle1")).headers["etag"]
    r = client.get(LATEST, headers={**seeded.auth("vehicle1"), "If-None-Match": form.format(etag=etag)})
    assert r.status_code == 304 and r.content == b"" and r.headers["etag"] == etag


def test_if_none_match_other_tag_gives_200(client, seeded):
    r = client.get(LATEST, headers={**seeded.auth("vehicle1"), "If-None-Match": '"0123"'})
    assert r.status_code == 200 and r.content


def test_never_published_vehicle_is_404_that_says_so(client, seeded):
    r = client.get("/v1/vehicles/AUV-03/coefficients/latest", headers=seeded.auth("vehicle3"))
    assert r.status_code == 404 and r.headers["content-type"] == "application/problem+json"
    assert "never had a published" in r.json()["detail"]


def test_given_version_and_rejected_ones_hidden_from_vehicles(client, seeded):
    r = client.get("/v1/vehicles/AUV-01/coefficients/1", headers=seeded.auth("vehicle1"))
    assert r.status_code == 200 and r.json()["status"] == "superseded" and r.json()["version"] == 1
    assert client.get("/v1/vehicles/AUV-01/coefficients/1",
                      headers={**seeded.auth("vehicle1"), "If-None-Match": r.headers["etag"]}).status_code == 304
    assert client.get("/v1/vehicles/AUV-01/coefficients/3", headers=seeded.auth("vehicle1")).status_code == 404
    r = client.get("/v1/vehicles/AUV-01/coefficients/3", headers=seeded.auth("engineer"))
    assert r.status_code == 200 and r.json()["status"] == "rejected"
    assert client.get("/v1/vehicles/AUV-01/coefficients/9", headers=seeded.auth("engineer")).status_code == 404


def test_publish_and_rollback_change_the_served_document_and_are_audited(fresh_client, fresh):
    c, eng = fresh_client, fresh.auth("engineer")
    before = c.get(LATEST, headers=fresh.auth("vehicle1"))
    r = c.post("/v1/vehicles/AUV-01/coefficients/3/publish", json={"reason": "reviewed: GPS glitch in validation"},
               headers=eng)
    assert r.status_code == 200 and r.json()["version"] == 3 and r.json()["status"] == "published"
    after = c.get(LATEST, headers={**fresh.auth("vehicle1"), "If-None-Match": before.headers["etag"]})
    assert after.status_code == 200 and after.json()["version"] == 3 and after.headers["etag"] != before.headers["etag"]
    r = c.post("/v1/vehicles/AUV-01/coefficients/rollback", json={"to_version": 1, "reason": "v3 drifts"}, headers=eng)
    assert r.status_code == 200 and r.json()["version"] == 1
    assert c.get(LATEST, headers=fresh.auth("vehicle1")).json()["version"] == 1
    audit = c.get("/v1/vehicles/AUV-01/audit", headers=eng).json()
    actions = [(a["action"], a["version"], a["reason"]) for a in audit["data"]]
    assert ("publish_reviewed", 3, "reviewed: GPS glitch in validation") in actions and ("rollback", 1, "v3 drifts") in actions
    assert all("test engineer" in a["actor"] and fresh.token_ids["engineer"] in a["actor"]
               for a in audit["data"] if a["action"] != "publish")
    # Conflicts and bad requests.
    assert c.post("/v1/vehicles/AUV-01/coefficients/1/publish", json={"reason": "x"}, headers=eng).status_code == 409
    r = c.post("/v1/vehicles/AUV-01/coefficients/rollback", json={"to_version": 1, "reason": "  "}, headers=eng)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.reason"
    assert c.post("/v1/vehicles/AUV-01/coefficients/rollback", json={"to_version": 99, "reason": "x"},
                  headers=eng).status_code == 404


# ---- engineers' lists ------------------------------------------------------------------------

def test_trials_pagination_and_time_filters(client, seeded):
    eng = seeded.auth("engineer")
    r = client.get("/v1/trials", params={"limit": 2}, headers=eng).json()
    assert r["count"] == 3 and len(r["data"]) == 2
    assert client.get("/v1/trials", params={"limit": 2, "offset": 2}, headers=eng).json()["data"][0]["trial_id"] \
        not in {t["trial_id"] for t in r["data"]}
    assert all("data_path" not in t for t in r["data"])
    assert client.get("/v1/trials", params={"since": "2100-01-01T00:00:00Z"}, headers=eng).json() == {"data": [], "count": 0}
    assert client.get("/v1/trials", params={"until": "2000-01-01"}, headers=eng).json()["count"] == 0
    assert client.get("/v1/vehicles/AUV-01/trials", params={"kind": "validation"}, headers=eng).json()["count"] == 1
    r = client.get("/v1/trials", params={"since": "yesterday"}, headers=eng)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "query.since"
    tid = seeded.trial_ids["calibration"]
    assert client.get(f"/v1/trials/{tid}", headers=eng).json()["kind"] == "calibration"


def test_unknown_trial_404_has_no_server_path(client, seeded):
    r = client.get("/v1/trials/t_0000000000000000", headers=seeded.auth("engineer"))
    assert r.status_code == 404 and str(seeded.home) not in r.text and "/tmp" not in r.text


def test_runs_list_and_detail_with_passes_and_gates(client, seeded):
    eng = seeded.auth("engineer")
    runs = client.get("/v1/calibrations", params={"vehicle_id": "AUV-01", "status": "succeeded"}, headers=eng).json()
    assert runs["count"] == 1 and runs["data"][0]["run_id"] == seeded.run_id
    assert client.get("/v1/vehicles/AUV-01/calibrations", headers=eng).json()["count"] == 1
    assert client.get("/v1/calibrations", params={"since": "2100-01-01"}, headers=eng).json()["count"] == 0
    run = client.get(f"/v1/calibrations/{seeded.run_id}", headers=eng).json()
    assert run["version"] == 2 and run["gates"] and all("passed" in g for g in run["gates"])
    assert isinstance(run["passes"], list) and [s["step"] for s in run["steps"]][:2] == ["sphere_fit", "backstep"]
    assert client.get("/v1/calibrations/run_0000000000000000", headers=eng).status_code == 404


def test_fleet_vehicles_versions_history_drift(client, seeded):
    eng = seeded.auth("engineer")
    fleet = client.get("/v1/fleet", headers=eng).json()
    assert {v["vehicle_id"]: v["current_version"] for v in fleet["data"]} == {"AUV-01": 2, "AUV-02": 1}
    assert client.get("/v1/vehicles", headers=eng).json()["count"] == 2
    versions = client.get("/v1/vehicles/AUV-01/versions", headers=eng).json()
    assert [(v["version"], v["status"]) for v in versions["data"]] == [(1, "superseded"), (2, "published"), (3, "rejected")]
    assert [v["created_status"] for v in versions["data"]] == ["published", "published", "rejected"]
    events = client.get("/v1/vehicles/AUV-01/history", headers=eng).json()["data"]
    assert {"trial_ingested", "run", "version_created"} <= {e["event"] for e in events}
    assert client.get("/v1/vehicles/AUV-01/drift-checks", headers=eng).json() == {"data": [], "count": 0}


# ---- tokens ----------------------------------------------------------------------------------

def test_tokens_create_list_revoke(fresh_client, fresh):
    c, admin = fresh_client, fresh.auth("admin")
    r = c.post("/v1/tokens", json={"role": "vehicle", "vehicle_id": "AUV-02", "label": "sub 2"}, headers=admin)
    assert r.status_code == 201 and r.json()["secret"].startswith("mc_")
    new = r.json()
    assert c.get("/v1/vehicles/AUV-02/coefficients/latest",
                 headers={"Authorization": f"Bearer {new['secret']}"}).status_code == 200
    listing = c.get("/v1/tokens", headers=admin)
    assert listing.status_code == 200 and new["secret"] not in listing.text
    assert "sha256" not in listing.text and "secret" not in listing.text
    assert c.delete(f"/v1/tokens/{new['token_id']}", headers=admin).status_code == 204
    assert c.get("/v1/vehicles/AUV-02/coefficients/latest",
                 headers={"Authorization": f"Bearer {new['secret']}"}).status_code == 401
    assert c.delete("/v1/tokens/tok_000000000000", headers=admin).status_code == 404
    r = c.post("/v1/tokens", json={"role": "engineer", "vehicle_id": "AUV-02"}, headers=admin)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.vehicle_id"
    r = c.post("/v1/tokens", json={"role": "root"}, headers=admin)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.role"


# ---- uploads (in-process; the live tests cover them over real HTTP) ----------------------------

def test_upload_triggers_automatic_processing(fresh_client, fresh, monkeypatch):
    calls = []
    fake = types.ModuleType("pipelines.automation")
    fake.on_trials_ingested = lambda home, trial_ids: calls.extend((home, t) for t in trial_ids)
    monkeypatch.setitem(sys.modules, "pipelines.automation", fake)
    data = fresh.files["parquet"].read_bytes()
    r = fresh_client.post("/v1/vehicles/AUV-01/trials", params={"kind": "calibration"}, content=data,
                          headers={**fresh.auth("engineer"), "Content-Type": "application/vnd.apache.parquet"})
    assert r.status_code == 201, r.text
    assert calls == [(fresh.home, r.json()["trial_id"])]
    r2 = fresh_client.post("/v1/vehicles/AUV-01/trials", params={"kind": "calibration"}, content=data,
                           headers={**fresh.auth("engineer"), "Content-Type": "application/vnd.apache.parquet"})
    assert r2.status_code == 200 and r2.json()["created"] is False and len(calls) == 1


def test_upload_to_an_id_one_edit_from_a_known_vehicle_needs_new_vehicle(fresh_client, fresh, monkeypatch):
    from storage.store import Store

    fake = types.ModuleType("pipelines.automation")
    fake.on_trials_ingested = lambda home, trial_ids: None
    monkeypatch.setitem(sys.modules, "pipelines.automation", fake)
    data = fresh.files["parquet"].read_bytes()
    headers = {**fresh.auth("engineer"), "Content-Type": "application/vnd.apache.parquet"}
    before = [v["vehicle_id"] for v in Store.open(fresh.home).list_vehicles()]
    assert "AUV-02" in before and "AUV-022" not in before
    r = fresh_client.post("/v1/vehicles/AUV-022/trials", params={"kind": "mission"}, content=data, headers=headers)
    assert r.status_code == 409, r.text
    assert "one edit from the known AUV-02" in r.json()["detail"] and "new_vehicle=true" in r.json()["detail"]
    assert [v["vehicle_id"] for v in Store.open(fresh.home).list_vehicles()] == before
    r = fresh_client.post("/v1/vehicles/AUV-022/trials", params={"kind": "mission", "new_vehicle": "true"},
                          content=data, headers=headers)
    assert r.status_code == 201, r.text
    assert "AUV-022" in [v["vehicle_id"] for v in Store.open(fresh.home).list_vehicles()]


def test_start_calibration(fresh_client, fresh, monkeypatch):
    calls = []
    fake = types.ModuleType("pipelines.automation")
    fake.start_calibration = lambda home, vehicle_id, trials, tol, level: calls.append(
        (vehicle_id, sorted(trials), tol, level)) or "run_x"
    monkeypatch.setitem(sys.modules, "pipelines.automation", fake)
    eng = fresh.auth("engineer")
    r = fresh_client.post("/v1/vehicles/AUV-01/calibrations", json={"tolerance_nT": 15}, headers=eng)
    assert r.status_code == 202 and r.json()["run_id"] == "run_x"
    assert calls == [("AUV-01", ["calibration", "out_and_back", "validation"], 15.0, "swing")]  # the trials checked
    r = fresh_client.post("/v1/vehicles/AUV-02/calibrations", headers=eng)
    assert r.status_code == 404 and "no calibration" in r.json()["detail"]
    wrong = {"calibration": fresh.trial_ids["validation"]}
    r = fresh_client.post("/v1/vehicles/AUV-01/calibrations", json={"trials": wrong}, headers=eng)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.trials.calibration"


def test_start_calibration_without_a_worker_is_503_and_starts_nothing(fresh_client, fresh):
    """No worker serves the store (no Prefect server here): the request is refused with its code
    and creates no run — the calibration is not run in the API's process instead (the reasons:
    pipelines/submission.py). On a running ``magcal up`` the same request is 202 and the worker
    calibrates: tests/services/test_up_submitted.py."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    from storage.store import Store

    eng = fresh.auth("engineer")
    runs_before = Store.open(fresh.home).runs.list(vehicle_id="AUV-01")
    with temporary_settings(restore_defaults={PREFECT_API_URL}):
        r = fresh_client.post("/v1/vehicles/AUV-01/calibrations", json={"tolerance_nT": 19.5}, headers=eng)
    assert r.status_code == 503 and r.headers["content-type"] == "application/problem+json", r.text
    body = r.json()
    assert body["code"] == "worker_unavailable" and body["type"] == "/problems/worker-unavailable"
    assert body["detail"] == ("calibration of AUV-01 not started: no worker serves <store>: PREFECT_API_URL is unset; "
                              "start `magcal up` on this store, or `magcal worker` with PREFECT_API_URL set")
    assert Store.open(fresh.home).runs.list(vehicle_id="AUV-01") == runs_before
    # A bad request is still its own refusal first, worker or not.
    r = fresh_client.post("/v1/vehicles/AUV-02/calibrations", headers=eng)
    assert r.status_code == 404 and "no calibration" in r.json()["detail"]


# ---- reports -----------------------------------------------------------------------------------

def test_run_report_and_figure(client, seeded):
    eng = seeded.auth("engineer")
    r = client.get(f"/v1/calibrations/{seeded.run_id}/report", headers=eng)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html") and "<html" in r.text.lower()
    r = client.get(f"/v1/calibrations/{seeded.run_id}/report/figures/convergence.png", headers=eng)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png" and r.content[:8] == b"\x89PNG\r\n\x1a\n"
    r = client.get(f"/v1/calibrations/{seeded.run_id}/report/figures/nothing.png", headers=eng)
    assert r.status_code == 404 and "convergence" in r.json()["detail"]


@pytest.mark.parametrize("path", ["/v1/vehicles/AUV-01/history/report", "/v1/fleet/report"])
def test_history_and_fleet_reports(client, seeded, path):
    r = client.get(path, headers=seeded.auth("engineer"))
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html"), r.text[:500]
    assert "AUV-01" in r.text


# ---- the error model ---------------------------------------------------------------------------

def _is_problem(r, status):
    body = r.json()
    assert r.status_code == status and r.headers["content-type"] == "application/problem+json"
    assert {"type", "title", "status", "detail", "instance"} <= set(body) and body["status"] == status
    return body


def test_problem_details_everywhere(client, seeded):
    eng = seeded.auth("engineer")
    _is_problem(client.get("/no/such/route"), 404)
    _is_problem(client.delete("/healthz"), 405)
    _is_problem(client.put(LATEST, headers=seeded.auth("vehicle1")), 405)
    b = _is_problem(client.get("/v1/trials"), 401)
    assert client.get("/v1/trials").headers["www-authenticate"].startswith("Bearer")
    _is_problem(client.get("/v1/trials", headers={"Authorization": "Basic abc"}), 401)
    _is_problem(client.get("/v1/tokens", headers=eng), 403)
    assert client.get("/v1/vehicles/..%2F..%2Fetc/coefficients/latest", headers=eng).status_code in (404, 422)
    b = _is_problem(client.get("/v1/vehicles/bad$id/trials", headers=eng), 422)
    assert b["errors"][0]["field"] == "path.vehicle_id"
    b = _is_problem(client.get("/v1/trials", params={"limit": 10_000, "offset": -1}, headers=eng), 422)
    assert {e["field"] for e in b["errors"]} == {"query.limit", "query.offset"}
    b = _is_problem(client.post("/v1/vehicles/AUV-01/coefficients/rollback", content=b"{not json",
                                headers={**eng, "Content-Type": "application/json"}), 422)
    assert b["errors"][0]["field"].startswith("body")
    _is_problem(client.post("/v1/vehicles/AUV-01/trials", params={"kind": "calibration"}, content=b"x",
                            headers={**eng, "Content-Type": "image/png"}), 415)


def test_unhandled_error_is_a_generic_500_without_internals(seeded, caplog):
    from tests.services.conftest import make_client

    with make_client(seeded) as c:
        def boom(*a, **k):
            raise RuntimeError(f"secret internals at {seeded.home}/catalog.duckdb")
        c.app.state.store.fleet_summary = boom
        r = c.get("/v1/fleet", headers=seeded.auth("engineer"))
    body = _is_problem(r, 500)
    assert "internals" not in r.text and str(seeded.home) not in r.text and "Traceback" not in r.text
    assert body["detail"] == "an internal error occurred; it has been logged"
    assert "secret internals" in caplog.text  # logged server-side


def test_openapi_documents_problem_json_and_security(client):
    spec = client.get("/openapi.json").json()
    op = spec["paths"]["/v1/vehicles/{vehicle_id}/coefficients/latest"]["get"]
    assert "application/problem+json" in op["responses"]["404"]["content"]
    assert "application/problem+json" in op["responses"]["422"]["content"]
    assert "304" in op["responses"] and op["security"]
    assert "HTTPValidationError" not in spec["components"]["schemas"]
    upload = spec["paths"]["/v1/vehicles/{vehicle_id}/trials"]["post"]
    assert {"text/csv", "application/vnd.apache.parquet", "multipart/form-data"} <= set(upload["requestBody"]["content"])


def test_health_and_readiness(client, seeded):
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").json()["status"] == "ready"


def test_readiness_fails_when_the_store_is_gone(seeded):
    from tests.services.conftest import make_client

    with make_client(seeded) as c:
        c.app.state.store.runs.list = lambda **k: (_ for _ in ()).throw(OSError("gone"))
        r = c.get("/readyz")
    assert r.status_code == 503 and r.headers["content-type"] == "application/problem+json"


def test_hot_path_reads_no_catalog(seeded, monkeypatch):
    """The latest document comes from the materialised file and memory, never DuckDB."""
    from tests.services.conftest import make_client

    with make_client(seeded) as c:
        import duckdb
        monkeypatch.setattr(duckdb, "connect", lambda *a, **k: (_ for _ in ()).throw(AssertionError("DuckDB used")))
        for _ in range(3):
            assert c.get(LATEST, headers=seeded.auth("vehicle1")).status_code == 200
