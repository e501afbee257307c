"""Issue 13 item 8: run errors without the server's paths, a damaged trial named in the report,
405 for GET on rollback, HEAD on the vehicles' hot path, a client hanging up mid-upload logged
in one line (real uvicorn)."""

from __future__ import annotations

import socket
import time

import httpx
import pytest

from storage.store import Store
from tests.services.conftest import LiveServer, copy_seed


def _corrupt_calibration_trial(seed) -> tuple[Store, str, str]:
    """Overwrite the stored spin-test file; a run that used it fails as the flow records it."""
    store = Store.open(seed.home)
    trial_id = seed.trial_ids["calibration"]
    path = store.trials.path(trial_id)
    path.write_bytes(b"PAR1" + b"\0" * 500)
    try:
        store.trials.load(trial_id)
    except Exception as e:  # the store's own message, with its absolute path
        message = str(e)
    else:
        pytest.fail("a corrupt trial file loaded")
    assert str(seed.home) in message
    run_id = store.runs.create("AUV-01", inputs={"trials": dict(seed.trial_ids)}, parameters={})
    # What pipelines.flows._fail_run records for an error in a step.
    store.runs.finish(run_id, "failed", metrics={"failed_step": "sphere_fit"}, gates=[],
                     error=f"sphere_fit: StoreError: {message}")
    return store, run_id, str(path.relative_to(seed.home))


def test_a_runs_error_carries_no_absolute_path(fresh, fresh_client):
    store, run_id, relative = _corrupt_calibration_trial(fresh)
    stored = store.runs.get(run_id)["error"]
    assert str(fresh.home) not in stored and relative in stored
    for r in (fresh_client.get(f"/v1/calibrations/{run_id}", headers=fresh.auth("engineer")),
              fresh_client.get("/v1/calibrations?status=failed", headers=fresh.auth("engineer"))):
        assert r.status_code == 200
        assert str(fresh.home) not in r.text and relative in r.text
    # A path outside the store is cut to its file name.
    other = store.runs.create("AUV-01", inputs={}, parameters={})
    store.runs.finish(other, "failed", metrics={}, gates=[],
                     error="FileNotFoundError: [Errno 2] No such file or directory: '/srv/inbox/AUV-01/spin.csv'")
    assert store.runs.get(other)["error"] == "FileNotFoundError: [Errno 2] No such file or directory: 'spin.csv'"


def test_a_damaged_trial_file_is_named_by_the_run_report(fresh, fresh_client, tmp_path):
    store, run_id, relative = _corrupt_calibration_trial(fresh)
    r = fresh_client.get(f"/v1/calibrations/{run_id}/report", headers=fresh.auth("engineer"))
    assert r.status_code == 200
    verdict = r.text[r.text.index('id="refusal"'):]
    verdict = verdict[:verdict.index("</div>")]
    assert "Damaged trial file" in verdict and "calibration trial" in verdict
    assert relative in verdict and "Restore the file from a backup" in verdict
    assert "no coefficients were produced" not in verdict
    assert str(fresh.home) not in r.text
    # magcal report renders the same page instead of failing on the damaged file.
    from services.cli.report import run_report_for
    html = run_report_for(store, run_id)
    assert "Damaged trial file" in html and relative in html
    assert "its data file is damaged" in html


def test_get_on_rollback_is_405(client, seeded):
    for method in ("GET", "HEAD", "PUT", "DELETE"):
        r = client.request(method, "/v1/vehicles/AUV-01/coefficients/rollback", headers=seeded.auth("engineer"))
        assert r.status_code == 405, (method, r.status_code, r.text)
        assert r.headers["allow"] == "POST"
    assert client.get("/v1/vehicles/AUV-01/coefficients/rollback",
                      headers=seeded.auth("engineer")).json()["title"] == "Method not allowed"
    # Versions still validate as before.
    assert client.get("/v1/vehicles/AUV-01/coefficients/0", headers=seeded.auth("engineer")).status_code == 422
    assert client.get("/v1/vehicles/AUV-01/coefficients/2", headers=seeded.auth("engineer")).status_code == 200


@pytest.fixture(scope="module")
def server(tmp_path_factory, template):
    seed = copy_seed(template, tmp_path_factory.mktemp("smaller") / "home")
    srv = LiveServer(seed.home)
    try:
        yield seed, srv
    finally:
        srv.stop()


def test_head_on_latest_answers_like_get_without_a_body(server):
    seed, srv = server
    with httpx.Client(base_url=srv.url, timeout=30) as http:
        path = "/v1/vehicles/AUV-01/coefficients/latest"
        get = http.get(path, headers=seed.auth("vehicle1"))
        head = http.head(path, headers=seed.auth("vehicle1"))
        assert get.status_code == head.status_code == 200
        assert head.content == b""
        for name in ("etag", "x-coefficient-version", "cache-control", "content-type"):
            assert head.headers[name] == get.headers[name], name
        assert int(head.headers["content-length"]) == len(get.content)
        cached = http.head(path, headers={**seed.auth("vehicle1"), "If-None-Match": get.headers["etag"]})
        assert cached.status_code == 304 and cached.headers["etag"] == get.headers["etag"]
        stale = http.head(path, headers={**seed.auth("vehicle1"), "If-None-Match": '"old"'})
        assert stale.status_code == 200
        # The same roles as GET.
        assert http.head(path).status_code == 401
        assert http.head("/v1/vehicles/AUV-02/coefficients/latest", headers=seed.auth("vehicle1")).status_code == 403
        assert http.head("/v1/vehicles/AUV-03/coefficients/latest", headers=seed.auth("vehicle3")).status_code == 404
    # The raw answer carries no body bytes.
    with socket.create_connection(("127.0.0.1", srv.port), timeout=10) as s:
        s.sendall(f"HEAD {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {seed.tokens['vehicle1']}\r\n"
                  "Connection: close\r\n\r\n".encode())
        raw = b""
        while chunk := s.recv(65536):
            raw += chunk
    head, _, body = raw.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 200") and body == b""


def _wait_for(what: str, condition, timeout_s: float = 30.0):
    """Poll ``condition`` until it gives something true, or fail naming ``what`` after the deadline."""
    deadline = time.monotonic() + timeout_s
    while not (found := condition()):
        assert time.monotonic() < deadline, f"timed out after {timeout_s:g} s waiting for {what}"
        time.sleep(0.05)
    return found


def test_a_client_hanging_up_mid_upload_is_one_log_line(server):
    seed, srv = server
    log_path = seed.home / "server.log"
    before = log_path.read_text(errors="replace")

    def new_log() -> str:
        return log_path.read_text(errors="replace")[len(before):]

    def upload_started() -> bool:
        for p in (seed.home / "tmp").glob("upload-*"):
            try:
                if p.stat().st_size > 0:
                    return True
            except FileNotFoundError:  # removed between the listing and the stat
                pass
        return False

    with socket.create_connection(("127.0.0.1", srv.port), timeout=10) as s:
        s.sendall(f"POST /v1/vehicles/AUV-01/trials?kind=calibration HTTP/1.1\r\nHost: x\r\n"
                  f"Authorization: Bearer {seed.tokens['engineer']}\r\nContent-Type: text/csv\r\n"
                  f"Content-Length: {10 * 2**20}\r\n\r\n".encode())
        s.sendall(b"time,mag_x\n" + b"1,2\n" * 100_000)
        # Hang up only once the server is mid-upload: its temporary file has some of the bytes.
        _wait_for("the upload's temporary file", upload_started)
    _wait_for("the disconnect line in the server log", lambda: "closed the connection" in new_log())
    # A request after it is logged once the hung-up one is wholly handled: nothing of it can follow.
    assert httpx.get(srv.url + "/healthz", timeout=10).status_code == 200
    new = _wait_for("the access line of the request after it", lambda: "/healthz" in new_log() and new_log())
    assert "Traceback" not in new and "unhandled error" not in new and "Exception in ASGI" not in new, new
    lines = [line for line in new.splitlines() if "closed the connection" in line]
    assert len(lines) == 1 and "POST /v1/vehicles/AUV-01/trials" in lines[0]
    # Nothing was stored and the upload's temporary file is gone.
    assert Store.open(seed.home).trials.list(vehicle_id="AUV-01")[1] == 3
    assert not list((seed.home / "tmp").glob("upload-*"))
