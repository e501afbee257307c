"""Issue 26 item 6: every error body of the API carries the refusal's stable ``code``, and the
``value`` refused and the ``limit`` it broke (null where the refusal has none), besides
``type``, ``title``, ``status``, ``detail`` and ``instance``.

Over real HTTP to a real uvicorn process (``python -m services.server`` on 127.0.0.1, as
``magcal serve`` runs it): the answers written below the application (the body guard's 401 and
413, the head cap's 431) are checked as well as the routes' own.
"""

from __future__ import annotations

import httpx
import pytest

from tests.services.conftest import LiveServer, copy_seed
from tests.services.test_api_limits import MB, _connect, _problem, _send_until_answered, _status

#: The upload limit of this module's server [MiB]: 16 KiB, so a small upload passes it.
UPLOAD_MB = 1 / 64


@pytest.fixture(scope="module")
def server(tmp_path_factory, template):
    seed = copy_seed(template, tmp_path_factory.mktemp("problem-codes") / "home")
    srv = LiveServer(seed.home, env={"MAGCAL_MAX_UPLOAD_MB": str(UPLOAD_MB)})
    try:
        with httpx.Client(base_url=srv.url, timeout=60) as http:
            yield seed, srv, http
    finally:
        srv.stop()


def problem(r: httpx.Response, status: int, code: str) -> dict:
    """The problem document of ``r``, checked to be one: its status, its media type, every member
    of the error model, and ``code``."""
    assert r.status_code == status, (r.status_code, r.text[:500])
    assert r.headers["content-type"] == "application/problem+json", r.headers
    body = r.json()
    assert {"type", "title", "status", "detail", "instance", "code", "value", "limit"} <= set(body), body
    assert body["status"] == status and body["code"] == code, body
    return body


def test_an_unknown_vehicle_is_unknown_vehicle_with_the_near_id(server):
    seed, _, http = server
    eng = seed.auth("engineer")
    body = problem(http.put("/v1/vehicles/AUV-1/min-level", json={"min_level": "spin", "reason": "no GPS"},
                            headers=eng), 404, "unknown_vehicle")
    assert body["value"] == "AUV-1" and body["limit"] is None
    assert body["detail"] == "no vehicle AUV-1 in the store at <store> (did you mean AUV-01?)", body
    # Starting a calibration refuses it the same way, before anything is looked up or started.
    body = problem(http.post("/v1/vehicles/auv-02/calibrations", json={}, headers=eng), 404, "unknown_vehicle")
    assert body["value"] == "auv-02" and "did you mean AUV-02?" in body["detail"], body


def test_no_token_and_a_bad_token_are_told_apart(server):
    seed, _, http = server
    missing = problem(http.get("/v1/trials"), 401, "token_missing")
    invalid = problem(http.get("/v1/trials", headers={"Authorization": "Bearer mc_not-a-token"}), 401, "token_invalid")
    revoked = problem(http.get("/v1/trials", headers=seed.auth("revoked")), 401, "token_invalid")
    for body in (missing, invalid, revoked):
        assert body["value"] is None and body["limit"] is None, body  # never the secret
    # A body's request is refused by the guard below the application, before the body is read: same model.
    guarded = problem(http.post("/v1/tokens", json={"role": "engineer"},
                                headers={"Authorization": "Bearer mc_not-a-token"}), 401, "token_invalid")
    assert guarded["instance"] == "/v1/tokens" and guarded["value"] is None, guarded


def test_a_token_of_the_wrong_role_or_vehicle_is_forbidden_with_what_it_asked(server):
    seed, _, http = server
    role = problem(http.get("/v1/trials", headers=seed.auth("vehicle1")), 403, "role_forbidden")
    assert role["value"] == "vehicle", role
    admin = problem(http.get("/v1/tokens", headers=seed.auth("engineer")), 403, "role_forbidden")
    assert admin["value"] == "engineer", admin
    other = problem(http.get("/v1/vehicles/AUV-02/coefficients/latest", headers=seed.auth("vehicle1")), 403,
                    "vehicle_forbidden")
    assert other["value"] == "AUV-02", other


def test_a_parameter_out_of_its_bounds_names_the_value_and_the_bound(server):
    seed, _, http = server
    eng = seed.auth("engineer")
    body = problem(http.get("/v1/trials", params={"limit": 0}, headers=eng), 422, "invalid_request")
    assert (body["value"], body["limit"]) == (0, 1), body
    assert body["errors"][0]["field"] == "query.limit", body
    body = problem(http.get("/v1/trials", params={"limit": 501}, headers=eng), 422, "invalid_request")
    assert (body["value"], body["limit"]) == (501, 500), body
    body = problem(http.post("/v1/vehicles/AUV-01/calibrations", json={"tolerance_nT": -5}, headers=eng), 422,
                   "invalid_request")
    assert (body["value"], body["limit"]) == (-5, 0), body
    # Two fields wrong at once: each is in errors, and no single value or limit stands for them.
    body = problem(http.get("/v1/trials", params={"limit": 0, "offset": -1}, headers=eng), 422, "invalid_request")
    assert len(body["errors"]) == 2 and body["value"] is None and body["limit"] is None, body


def test_a_json_body_past_the_cap_is_body_too_large_with_its_length_and_the_limit(server):
    seed, _, http = server
    content = b'{"reason": "' + b"x" * (70 * 1024) + b'"}'
    body = problem(http.post("/v1/vehicles/AUV-01/coefficients/rollback", content=content,
                             headers={**seed.auth("engineer"), "Content-Type": "application/json"}),
                   413, "body_too_large")
    assert (body["value"], body["limit"]) == (len(content), 64 * 1024), body


def test_an_upload_past_its_limit_is_upload_too_large(server):
    seed, _, http = server
    content = b"time,mag_x,mag_y,mag_z\n" + b"0,1,2,3\n" * 4096  # 32 KiB > 16 KiB
    body = problem(http.post("/v1/vehicles/AUV-01/trials", params={"kind": "calibration"}, content=content,
                             headers={**seed.auth("engineer"), "Content-Type": "text/csv"}), 413, "upload_too_large")
    assert (body["value"], body["limit"]) == (len(content), int(UPLOAD_MB * 2**20)), body


def test_huge_headers_are_headers_too_large(server):
    _, srv, _ = server
    with _connect(srv) as s:  # a raw socket: the server answers and closes while the header still comes
        answer = _send_until_answered(s, b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: ", 4 * MB)
    assert _status(answer) == 431, (answer or b"")[:200]
    body = _problem(answer)
    assert body["code"] == "headers_too_large" and body["limit"] == 64 * 1024 and body["value"] is None, body


def test_store_refusals_keep_their_type_s_code(server):
    seed, _, http = server
    eng = seed.auth("engineer")
    body = problem(http.post("/v1/vehicles/AUV-011/trials", params={"kind": "calibration"}, content=b"time\n0\n",
                             headers={**eng, "Content-Type": "text/csv"}), 409, "vehicle_id_near_known")
    assert "AUV-01" in body["detail"], body
    body = problem(http.post("/v1/vehicles/AUV-01/trials", params={"kind": "calibration", "units": "furlongs"},
                             content=b"time\n0\n", headers={**eng, "Content-Type": "text/csv"}), 422, "invalid_units")
    assert body["value"] == "furlongs", body
    body = problem(http.post("/v1/vehicles/AUV-01/coefficients/2/publish", json={"reason": "again"}, headers=eng),
                   409, "conflict")
    assert "already the published one" in body["detail"], body
    problem(http.get("/v1/trials/t_0123456789abcdef", headers=eng), 404, "not_found")


def test_what_the_routes_answer_themselves_is_coded_too(server):
    seed, _, http = server
    body = problem(http.get("/v1/vehicles/AUV-03/coefficients/latest", headers=seed.auth("vehicle3")), 404,
                   "no_published_version")
    assert body["type"] == "/problems/no-published-version", body
    body = problem(http.get("/v1/vehicles/AUV-01/coefficients/latest", params={"sensor": "bad id!"},
                            headers=seed.auth("engineer")), 422, "invalid_sensor_id")
    assert body["value"] == "bad id!", body
    body = problem(http.post("/v1/vehicles/AUV-01/trials", params={"kind": "calibration"}, content=b"x",
                             headers={**seed.auth("engineer"), "Content-Type": "text/plain"}), 415,
                   "unsupported_media_type")
    assert body["value"] == "text/plain", body
    problem(http.get("/v1/no-such-thing", headers=seed.auth("engineer")), 404, "not_found")
    problem(http.get("/v1/vehicles/AUV-01/coefficients/rollback", headers=seed.auth("engineer")), 405,
            "method_not_allowed")
