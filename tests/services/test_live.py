"""Over real HTTP to a real uvicorn process: every role × endpoint case, uploads, revocation."""

from __future__ import annotations

import httpx
import pytest

from storage.store import Store


@pytest.fixture(scope="module")
def server(live):
    seed, srv = live
    with httpx.Client(base_url=srv.url, timeout=30) as http:
        yield seed, srv, http


# (method, path template, the role class it needs, body) — {run}, {trial}, {token} filled from the seed.
ENGINEER_ENDPOINTS = [
    ("GET", "/v1/trials", None), ("GET", "/v1/vehicles/AUV-01/trials", None), ("GET", "/v1/trials/{trial}", None),
    ("GET", "/v1/calibrations", None), ("GET", "/v1/vehicles/AUV-01/calibrations", None),
    ("GET", "/v1/calibrations/{run}", None), ("GET", "/v1/vehicles", None), ("GET", "/v1/vehicles/AUV-01/versions", None),
    ("GET", "/v1/vehicles/AUV-01/history", None), ("GET", "/v1/vehicles/AUV-01/audit", None),
    ("GET", "/v1/vehicles/AUV-01/drift-checks", None), ("GET", "/v1/fleet", None),
    ("GET", "/v1/vehicles/AUV-99/history/report", None), ("GET", "/v1/fleet/report", None),
    ("GET", "/v1/calibrations/run_0000000000000000/report", None),
    ("GET", "/v1/calibrations/run_0000000000000000/report/figures/convergence.png", None),
    ("POST", "/v1/vehicles/AUV-01/trials?kind=calibration", None),
    ("POST", "/v1/vehicles/AUV-01/calibrations", {"tolerance_nT": -1}),
    ("POST", "/v1/vehicles/AUV-01/coefficients/3/publish", {}),
    ("POST", "/v1/vehicles/AUV-01/coefficients/rollback", {}),
]
ADMIN_ENDPOINTS = [("GET", "/v1/tokens", None), ("POST", "/v1/tokens", {"role": "nobody"}),
                   ("DELETE", "/v1/tokens/tok_000000000000", None)]
OWN = [("GET", "/v1/vehicles/AUV-01/coefficients/latest", None), ("GET", "/v1/vehicles/AUV-01/coefficients/1", None)]
OTHER = [("GET", "/v1/vehicles/AUV-02/coefficients/latest", None), ("GET", "/v1/vehicles/AUV-02/coefficients/1", None),
         ("GET", "/v1/vehicles/AUV-03/coefficients/latest", None)]
ALL = ENGINEER_ENDPOINTS + ADMIN_ENDPOINTS + OWN + OTHER


def _call(http, seed, method, path, body, token: str | None):
    path = path.format(run=seed.run_id, trial=seed.trial_ids["calibration"], token=seed.token_ids["engineer"])
    headers = {} if token is None else {"Authorization": f"Bearer {token}"}
    if method == "POST" and body is None:
        headers["Content-Type"] = "text/csv"
    return http.request(method, path, headers=headers, json=body if body is not None else None,
                        content=b"" if body is None and method == "POST" else None)


def _not_denied(r):
    # The call passed authentication and authorisation (what it then answers is the endpoint's business).
    return r.status_code not in (401, 403)


@pytest.mark.parametrize("method,path,body", ALL)
@pytest.mark.parametrize("who", ["none", "garbage", "revoked", "malformed"])
def test_no_or_bad_or_revoked_token_is_401(server, method, path, body, who):
    seed, _, http = server
    token = {"none": None, "garbage": "mc_not-a-token", "revoked": seed.tokens["revoked"], "malformed": ""}[who]
    if who == "malformed":
        r = http.request(method, path.format(run=seed.run_id, trial="t_0000000000000000"),
                         headers={"Authorization": "Token abc"})
    else:
        r = _call(http, seed, method, path, body, token)
    assert r.status_code == 401, (r.status_code, r.text)
    assert r.headers["content-type"] == "application/problem+json"
    assert r.headers["www-authenticate"].startswith("Bearer")


@pytest.mark.parametrize("method,path,body", ENGINEER_ENDPOINTS + ADMIN_ENDPOINTS)
def test_vehicle_token_on_engineer_and_admin_endpoints_is_403(server, method, path, body):
    seed, _, http = server
    r = _call(http, seed, method, path, body, seed.tokens["vehicle1"])
    assert r.status_code == 403 and r.headers["content-type"] == "application/problem+json"


@pytest.mark.parametrize("method,path,body", OTHER)
@pytest.mark.parametrize("who", ["vehicle1", "vehicle2", "vehicle3"])
def test_a_vehicle_never_reads_another_vehicle(server, method, path, body, who):
    seed, _, http = server
    own = {"vehicle1": "AUV-01", "vehicle2": "AUV-02", "vehicle3": "AUV-03"}[who]
    r = _call(http, seed, method, path, body, seed.tokens[who])
    if f"/{own}/" in path:
        assert _not_denied(r)
    else:
        assert r.status_code == 403


@pytest.mark.parametrize("method,path,body", OWN)
def test_vehicle_reads_its_own_coefficients(server, method, path, body):
    seed, _, http = server
    r = _call(http, seed, method, path, body, seed.tokens["vehicle1"])
    assert r.status_code == 200 and r.json()["vehicle_id"] == "AUV-01"


@pytest.mark.parametrize("method,path,body", ENGINEER_ENDPOINTS + OWN + OTHER)
@pytest.mark.parametrize("who", ["engineer", "admin"])
def test_engineer_and_admin_pass_engineer_endpoints(server, method, path, body, who):
    seed, _, http = server
    assert _not_denied(_call(http, seed, method, path, body, seed.tokens[who]))


@pytest.mark.parametrize("method,path,body", ADMIN_ENDPOINTS)
def test_engineer_on_token_admin_is_403_and_admin_passes(server, method, path, body):
    seed, _, http = server
    assert _call(http, seed, method, path, body, seed.tokens["engineer"]).status_code == 403
    assert _not_denied(_call(http, seed, method, path, body, seed.tokens["admin"]))


@pytest.mark.parametrize("path", ["/healthz", "/readyz", "/v1/keys/signing", "/openapi.json"])
def test_public_endpoints(server, path):
    assert server[2].get(path).status_code == 200


def test_revocation_takes_effect_at_the_next_request(server):
    seed, _, http = server
    admin = {"Authorization": f"Bearer {seed.tokens['admin']}"}
    new = http.post("/v1/tokens", json={"role": "vehicle", "vehicle_id": "AUV-01"}, headers=admin).json()
    mine = {"Authorization": f"Bearer {new['secret']}"}
    assert http.get("/v1/vehicles/AUV-01/coefficients/latest", headers=mine).status_code == 200
    assert http.delete(f"/v1/tokens/{new['token_id']}", headers=admin).status_code == 204
    assert http.get("/v1/vehicles/AUV-01/coefficients/latest", headers=mine).status_code == 401
    # Revoked by the CLI's path (the store directly, another process' way) works the same.
    other = http.post("/v1/tokens", json={"role": "engineer"}, headers=admin).json()
    auth = {"Authorization": f"Bearer {other['secret']}"}
    assert http.get("/v1/fleet", headers=auth).status_code == 200
    Store.open(seed.home).tokens.revoke(other["token_id"])
    assert http.get("/v1/fleet", headers=auth).status_code == 401


def test_etag_304_and_new_document_after_rollback_over_http(server):
    seed, _, http = server
    v = {"Authorization": f"Bearer {seed.tokens['vehicle2']}"}
    latest = "/v1/vehicles/AUV-02/coefficients/latest"
    # AUV-02 gets a second published version (the pipeline's way: the store, another process).
    store = Store.open(seed.home)
    v1 = store.versions.get("AUV-02", 1)
    document = {k: val for k, val in v1.items() if k not in ("version", "status", "created_at", "signature")}
    v2 = store.versions.add("AUV-02", dict(document, bias=[b + 2.0 for b in document["bias"]]), status="published")
    assert v2["version"] == 2
    first = http.get(latest, headers=v)
    assert first.status_code == 200 and first.json()["version"] == 2
    again = http.get(latest, headers={**v, "If-None-Match": first.headers["etag"]})
    assert again.status_code == 304 and again.content == b""
    # The engineer rolls back to version 1 over HTTP: the vehicle's old ETag now gets version 1's document.
    r = http.post("/v1/vehicles/AUV-02/coefficients/rollback", json={"to_version": 1, "reason": "v2 drifts"},
                  headers=_eng(seed))
    assert r.status_code == 200, r.text
    after = http.get(latest, headers={**v, "If-None-Match": first.headers["etag"]})
    assert after.status_code == 200 and after.headers["etag"] != first.headers["etag"]
    doc = after.json()
    assert doc["version"] == 1 and doc["status"] == "published" and doc["bias"] == v1["bias"]
    assert after.headers["x-coefficient-version"] == "1"
    # And the new ETag is the one that gives 304 now.
    assert http.get(latest, headers={**v, "If-None-Match": after.headers["etag"]}).status_code == 304


# ---- uploads -----------------------------------------------------------------------------------

def _eng(seed):
    return {"Authorization": f"Bearer {seed.tokens['engineer']}"}


def _n_trials(seed):
    return Store.open(seed.home).trials.list(limit=1)[1]


def test_upload_csv_raw_body_then_duplicate(server, tmp_path):
    seed, _, http = server
    from calibration.simulate import simulate_fleet_vehicle
    from tests.units_scaled_logs import write_in_units  # a log in nT reads the earth's field (issue 24)
    path = write_in_units(tmp_path / "val.csv", simulate_fleet_vehicle("AUV-09", seed=3).validation.trial, "nT")
    r = http.post("/v1/vehicles/AUV-09/trials", params={"kind": "validation", "units": "nT"},
                  content=path.read_bytes(), headers={**_eng(seed), "Content-Type": "text/csv"})
    assert r.status_code == 201, r.text
    trial = r.json()
    assert trial["vehicle_id"] == "AUV-09" and trial["kind"] == "validation" and trial["units"] == "nT"
    assert trial["created"] is True and r.headers["location"] == f"/v1/trials/{trial['trial_id']}"
    r = http.post("/v1/vehicles/AUV-09/trials", params={"kind": "validation"}, content=path.read_bytes(),
                  headers={**_eng(seed), "Content-Type": "text/csv"})
    assert r.status_code == 200 and r.json()["trial_id"] == trial["trial_id"] and r.json()["created"] is False
    assert http.get(f"/v1/trials/{trial['trial_id']}", headers=_eng(seed)).status_code == 200


def test_upload_parquet_raw_body(server):
    seed, _, http = server
    r = http.post("/v1/vehicles/AUV-10/trials", params={"kind": "calibration"},
                  content=seed.files["parquet"].read_bytes(),
                  headers={**_eng(seed), "Content-Type": "application/vnd.apache.parquet"})
    assert r.status_code == 201, r.text
    assert r.json()["n_rows"] > 1000


def test_upload_multipart(server, tmp_path):
    seed, _, http = server
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv
    path = tmp_path / "oab.csv"
    write_trial_csv(path, simulate_fleet_vehicle("AUV-11", seed=5).out_and_back.trial)
    with open(path, "rb") as fh:
        r = http.post("/v1/vehicles/AUV-11/trials", params={"kind": "out_and_back"},
                      files={"file": ("oab run 1.csv", fh, "text/csv")}, headers=_eng(seed))
    assert r.status_code == 201, r.text
    assert r.json()["source_name"].startswith("oab") and r.json()["kind"] == "out_and_back"
    r = http.post("/v1/vehicles/AUV-11/trials", params={"kind": "out_and_back"}, data={"x": "1"},
                  files={"other": ("a.csv", b"time\n", "text/csv")}, headers=_eng(seed))
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.file"


def test_bad_csv_is_422_with_the_ingest_message_and_nothing_stored(server):
    seed, _, http = server
    before = _n_trials(seed)
    lines = seed.files["validation"].read_text().splitlines()[:8]
    header = lines[0].split(",")
    row = lines[5].split(",")
    row[header.index("mag_y")] = "abc"
    lines[5] = ",".join(row)
    r = http.post("/v1/vehicles/AUV-12/trials", params={"kind": "validation", "source_name": "bad.csv"},
                  content=("\n".join(lines) + "\n").encode(), headers={**_eng(seed), "Content-Type": "text/csv"})
    assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json"
    detail = r.json()["detail"]
    assert detail.startswith("bad.csv:") and "'mag_y'" in detail and "data row 5" in detail and "abc" in detail
    assert str(seed.home) not in r.text
    assert _n_trials(seed) == before
    assert [p.name for p in (seed.home / "tmp").iterdir() if p.name.startswith("upload-")] == []
    r = http.post("/v1/vehicles/AUV-12/trials", params={"kind": "validation"}, content=b"",
                  headers={**_eng(seed), "Content-Type": "text/csv"})
    assert r.status_code == 422 and _n_trials(seed) == before


def test_upload_refusals(server):
    seed, _, http = server
    r = http.post("/v1/vehicles/AUV-12/trials", params={"kind": "validation"}, content=b"{}",
                  headers={**_eng(seed), "Content-Type": "application/json"})
    assert r.status_code == 415
    r = http.post("/v1/vehicles/AUV-12/trials", params={"kind": "spin"}, content=b"x",
                  headers={**_eng(seed), "Content-Type": "text/csv"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "query.kind"


def test_too_large_upload_is_413_and_nothing_stored(tmp_path, template):
    from tests.services.conftest import LiveServer, copy_seed

    seed = copy_seed(template, tmp_path / "home")
    srv = LiveServer(seed.home, env={"MAGCAL_MAX_UPLOAD_MB": "0.5"})
    try:
        data = seed.files["calibration"].read_bytes()
        assert len(data) > 2**19
        with httpx.Client(base_url=srv.url, timeout=30) as http:
            r = http.post("/v1/vehicles/AUV-13/trials", params={"kind": "calibration"}, content=data,
                          headers={**_eng(seed), "Content-Type": "text/csv"})
            assert r.status_code == 413 and "0.5 MiB" in r.json()["detail"]

            def chunks():  # no Content-Length: the limit is enforced while streaming
                for i in range(0, len(data), 65536):
                    yield data[i:i + 65536]
            r = http.post("/v1/vehicles/AUV-13/trials", params={"kind": "calibration"}, content=chunks(),
                          headers={**_eng(seed), "Content-Type": "text/csv"})
            assert r.status_code == 413
            r = http.post("/v1/vehicles/AUV-13/trials", params={"kind": "calibration"},
                          files={"file": ("big.csv", data, "text/csv")}, headers=_eng(seed))
            assert r.status_code == 413
            assert http.get("/healthz").status_code == 200
        assert Store.open(seed.home).trials.list(vehicle_id="AUV-13")[1] == 0
    finally:
        srv.stop()
    log = (seed.home / "server.log").read_text()
    for secret in seed.tokens.values():
        assert secret not in log


def test_tokens_never_appear_in_the_server_log(server):
    seed, srv, http = server
    http.get("/v1/fleet", headers=_eng(seed))
    http.get("/v1/fleet", headers={"Authorization": "Bearer mc_wrong-secret-xyz"})
    srv.log.flush()
    log = (seed.home / "server.log").read_text()
    assert "GET /v1/fleet" in log
    assert "mc_wrong-secret-xyz" not in log
    for secret in seed.tokens.values():
        assert secret not in log
