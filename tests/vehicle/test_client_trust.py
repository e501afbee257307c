"""Issue 25's attacks on the chain from the catalog to the vehicle, through a real ``magcal serve``
on loopback and a hostile party in the path (a small HTTP server on loopback that replays what it
captured): replay of an old signed document, a server freezing the vehicle with 304, a published
file edited on disk, and a server dripping one byte at a time."""

from __future__ import annotations

import json
import os
import socket
import threading
import time
import urllib.error
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from tests.vehicle.conftest import Server
from vehicle.client import EXIT_ROLLBACK_REFUSED, EXIT_STALE, VehicleClient, main

FIELDS = ("model", "bias", "scale", "swing_rad", "gps_delay_s", "soft_iron")
TTL_H = 0.002  # 7.2 s: the freshness statements of this module's server expire while a test waits


def _coefficients(vectors, case: int, **changes) -> dict:
    doc = {k: v for k, v in vectors["cases"][case]["document"].items() if k in FIELDS}
    doc.update(changes)
    return doc


@pytest.fixture(scope="module")
def fast_server(tmp_path_factory):
    """A real server whose freshness statements live TTL_H."""
    srv = Server(tmp_path_factory.mktemp("magcal-trust"))
    before = os.environ.get("MAGCAL_FRESHNESS_TTL_H")
    os.environ["MAGCAL_FRESHNESS_TTL_H"] = str(TTL_H)
    try:
        srv.start()
    finally:
        if before is None:
            os.environ.pop("MAGCAL_FRESHNESS_TTL_H", None)
        else:
            os.environ["MAGCAL_FRESHNESS_TTL_H"] = before
    yield srv
    srv.stop()


def _get(url: str, token: str, etag: str | None = None):
    headers = {"Authorization": f"Bearer {token}"}
    if etag:
        headers["If-None-Match"] = etag
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=5) as r:
            return r.status, r.read(), {k.lower(): v for k, v in r.headers.items()}
    except urllib.error.HTTPError as e:
        return e.code, e.read(), {k.lower(): v for k, v in e.headers.items()}


class _Replayer:
    """A party in the path answering every GET with what it captured (status, body, headers)."""

    def __init__(self, status: int, body: bytes, headers: dict):
        answer = (status, body, {k: v for k, v in headers.items()
                                 if k.lower() in ("etag", "magcal-freshness", "content-type")})

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self):
                self.send_response(answer[0])
                for k, v in answer[2].items():
                    self.send_header(k, v)
                self.send_header("Content-Length", str(len(answer[1])))
                self.end_headers()
                self.wfile.write(answer[1])

            def log_message(self, *args):
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture(scope="module")
def fleet(fast_server, vectors):
    from storage.store import Store
    store = Store.open(fast_server.home)
    store.versions.add("AUV-01", _coefficients(vectors, 0), status="published", input_key="k1")
    _, secret = store.tokens.create(role="vehicle", vehicle_id="AUV-01")
    with urllib.request.urlopen(fast_server.url + "/v1/keys/signing", timeout=5) as r:
        pem = json.loads(r.read())["public_key_pem"]
    return {"store": store, "token": secret, "pem": pem,
            "latest": fast_server.url + "/v1/vehicles/AUV-01/coefficients/latest"}


def _cli(url: str, fleet, tmp_path) -> tuple[int, dict]:
    key, token = tmp_path / "key.pem", tmp_path / "token"
    key.write_text(fleet["pem"])
    token.write_text(fleet["token"] + "\n")
    import contextlib
    import io
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["--url", url, "--vehicle", "AUV-01", "--token-file", str(token), "--public-key", str(key),
                     "--cache", str(tmp_path / "cache"), "--timeout", "3", "--json", "--quiet"])
    return code, json.loads(out.getvalue().strip().splitlines()[-1])


def test_a_replayed_old_document_is_refused_and_a_rollback_is_taken(fast_server, fleet, vectors, tmp_path):
    store = fleet["store"]
    captured = _get(fleet["latest"], fleet["token"])  # version 1, signed, captured while it was published
    assert captured[0] == 200 and json.loads(captured[1])["publication"]["sequence"] == 1
    store.versions.add("AUV-01", _coefficients(vectors, 0, bias=[-1800.0, 1400.0, -5100.0]), status="published",
                       input_key="k2")
    code, first = _cli(fast_server.url, fleet, tmp_path)
    assert (code, first["status"], first["version"]) == (0, "updated", 2)

    replayer = _Replayer(*captured)
    try:
        code, replayed = _cli(replayer.url, fleet, tmp_path)
    finally:
        replayer.close()
    assert code == EXIT_ROLLBACK_REFUSED == 3
    assert (replayed["status"], replayed["version"]) == ("rollback_refused", 2)
    assert "sequence 1" in replayed["reason"] and "than 2" in replayed["reason"]
    cached = json.loads((tmp_path / "cache" / "AUV-01.json").read_bytes())
    assert (cached["version"], cached["bias"]) == (2, [-1800.0, 1400.0, -5100.0])  # the cached document kept

    # A roll-back is a new publication with a higher sequence: taken.
    store.versions.rollback("AUV-01", 1, actor="test", reason="v2 steers badly")
    code, back = _cli(fast_server.url, fleet, tmp_path)
    assert (code, back["status"], back["version"], back["previous_version"]) == (0, "updated", 1, 2)
    assert json.loads((tmp_path / "cache" / "AUV-01.json").read_bytes())["publication"]["sequence"] == 3


def test_a_server_freezing_the_vehicle_with_304_is_noticed_when_freshness_expires(fast_server, fleet, tmp_path):
    cache = tmp_path / "cache"
    client = VehicleClient(fast_server.url, "AUV-01", fleet["token"], fleet["pem"], cache, timeout_s=5)
    fresh = client.sync()
    assert fresh.status in ("updated", "not_modified") and fresh.fresh_until is not None
    etag = json.loads((cache / "AUV-01.meta.json").read_text())["etag"]
    frozen = _get(fleet["latest"], fleet["token"], etag)  # a 304 with its (valid, soon expired) statement
    assert frozen[0] == 304 and frozen[2].get("magcal-freshness")

    replayer = _Replayer(*frozen)
    try:
        frozen_client = VehicleClient(replayer.url, "AUV-01", fleet["token"], fleet["pem"], cache, timeout_s=5)
        assert frozen_client.sync().status == "not_modified"  # within the statement's life: nothing to tell
        deadline = time.monotonic() + 30
        result = frozen_client.sync()
        while result.status != "stale" and time.monotonic() < deadline:
            time.sleep(0.2)
            result = frozen_client.sync()
        assert result.status == "stale", result
        assert result.version == fresh.version and result.document is not None  # still steering with it
        assert "freshness expired" in result.reason
        code, out = _cli(replayer.url, fleet, tmp_path)  # the same cache, from the command line
        assert (code, out["status"], out["version"]) == (EXIT_STALE, "stale", fresh.version)
    finally:
        replayer.close()
    # The fleet says the vehicle is not fresh; the real server makes it fresh again.
    row = next(r for r in fleet["store"].fleet_summary() if r["vehicle_id"] == "AUV-01")
    assert row["fresh"] is False and row["fresh_until"] is not None
    again = client.sync()
    assert again.status == "not_modified" and again.fresh_until > result.fresh_until
    row = next(r for r in fleet["store"].fleet_summary() if r["vehicle_id"] == "AUV-01")
    assert row["fresh"] is True and row["publication_seq"] == json.loads(
        (cache / "AUV-01.json").read_bytes())["publication"]["sequence"]
    assert EXIT_STALE == 4  # documented in docs/coefficient-document.md


def test_a_published_file_edited_on_disk_is_not_served(fast_server, fleet, tmp_path):
    client = VehicleClient(fast_server.url, "AUV-01", fleet["token"], fleet["pem"], tmp_path, timeout_s=5)
    good = client.sync()
    assert good.status in ("updated", "not_modified")
    path = fast_server.home / "published" / "AUV-01.json"
    original = path.read_bytes()
    edited = dict(json.loads(original), version=999, bias=[0, 0, 0])
    path.write_text(json.dumps(edited))
    try:
        status, body, headers = _get(fleet["latest"], fleet["token"])
        assert status == 500 and headers["content-type"] == "application/problem+json"
        problem = json.loads(body)
        assert problem["code"] == "published_mismatch" and "999" in problem["detail"]
        assert "published_mismatch" in fast_server.log.read_text()
        kept = client.sync()
        assert (kept.status, kept.version) == ("cached", good.version) and kept.document["bias"] != [0, 0, 0]
    finally:
        path.write_bytes(original)
    assert client.sync().status == "not_modified"


def test_vehicle_sync_timeout_is_a_deadline_for_the_whole_exchange(fleet, tmp_path):
    """A server that accepts and then drips its answer one byte every 0.2 s (so no single read
    ever times out) must not hold vehicle-sync past --timeout."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(4)
    stop = threading.Event()

    def drip():
        conn, _ = listener.accept()
        with conn:
            for byte in b"HTTP/1.1 200 OK\r\nX-Slow: " + b"a" * 10_000:
                if stop.wait(0.2):
                    return
                try:
                    conn.sendall(bytes([byte]))
                except OSError:
                    return

    thread = threading.Thread(target=drip, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{listener.getsockname()[1]}"
    started = time.monotonic()
    try:
        code, out = _cli(url, fleet, tmp_path)  # --timeout 3
    finally:
        elapsed = time.monotonic() - started
        stop.set()
        listener.close()
    assert elapsed < 3 + 1.5, elapsed
    assert code == 3 and out["status"] == "no_document" and "timed out after 3 s" in out["reason"]


def test_a_published_file_behind_the_catalog_serves_the_catalogs_document(tmp_path):
    """Between a publication's commit and its file's rewrite the file is behind the catalog: the
    catalog's document is served (never the file's), and a file holding what the catalog never
    published is refused."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    from services.cache import PublishedDocumentCache, PublishedMismatch
    from storage.store import Store
    store = Store.open(tmp_path / "home")
    base = {"model": "axis-aligned", "bias": [1.0, 2.0, 3.0], "scale": [1.0, 1.0, 1.0]}
    store.versions.add("AUV-01", dict(base), status="published")
    path = store.versions.published_path("AUV-01")
    old_file = path.read_bytes()
    store.versions.add("AUV-01", dict(base, bias=[4.0, 5.0, 6.0]), status="published")
    cache = PublishedDocumentCache(store.home / "published", Ed25519PrivateKey.generate(),
                                   catalog_document=store.versions.latest_published)
    path.write_bytes(old_file)  # as a crash between the commit and the file's rewrite leaves it
    served = json.loads(cache.get("AUV-01").body)
    assert (served["version"], served["bias"], served["publication"]["sequence"]) == (2, [4.0, 5.0, 6.0], 2)
    path.write_text(json.dumps(dict(json.loads(old_file), version=999, bias=[0, 0, 0],
                                    publication={"sequence": 2, "published_at": "2026-12-22T00:00:00Z"})))
    with pytest.raises(PublishedMismatch, match="version 999"):
        cache.get("AUV-01")
