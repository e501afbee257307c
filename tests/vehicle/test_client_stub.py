"""vehicle.client against a stub HTTP server on loopback that misbehaves: a tampered body,
another vehicle's validly signed document, an unknown model, 5xx, oversize, truncation, a
redirect; and a corrupted cache file. In every case the verified cache stays in use."""

from __future__ import annotations

import copy
import http.server
import json
import threading

import pytest

from vehicle.client import MAX_DOCUMENT_BYTES, VehicleClient, canonical_bytes
from make_vectors import _sign
from make_vectors import test_key as _vector_key


class Stub:
    def __init__(self):
        self.status, self.body, self.headers, self.seen = 200, b"", {}, []
        stub = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                stub.seen.append(dict(self.headers))
                body = stub.body
                self.send_response(stub.status)
                for k, v in stub.headers.items():
                    self.send_header(k, v)
                if "Content-Length" not in stub.headers:
                    self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def serve(self, status=200, body=b"", **headers):
        self.status, self.body, self.headers = status, body, headers


@pytest.fixture
def stub():
    s = Stub()
    yield s
    s.httpd.shutdown()
    s.httpd.server_close()


@pytest.fixture
def signed(vectors):
    def make(case=0, **changes):
        doc = copy.deepcopy(vectors["cases"][case]["document"])
        doc.update(changes)
        return _sign(doc, _vector_key())
    return make


def _bytes(doc) -> bytes:
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()


@pytest.fixture
def primed(stub, signed, vectors, tmp_path):
    """A client whose cache holds AUV-01 version 7 (fetched from the stub)."""
    client = VehicleClient(stub.url, "AUV-01", "tok", vectors["public_key_pem"], tmp_path, timeout_s=2)
    stub.serve(200, _bytes(signed()), ETag='"v7"')
    r = client.sync()
    assert (r.status, r.version) == ("updated", 7)
    return client


def _assert_kept(result, why: str):
    assert (result.status, result.version) == ("cached", 7), result
    assert why in result.reason, result.reason
    assert result.document["bias"] == [-1865.0, 1385.0, -5171.0]


def test_etag_sent_and_304(primed, stub):
    stub.serve(304, ETag='"v7"')
    r = primed.sync()
    assert (r.status, r.http_status) == ("not_modified", 304)
    assert stub.seen[-1]["If-None-Match"] == '"v7"' and stub.seen[-1]["Authorization"] == "Bearer tok"


def test_tampered_document_refused(primed, stub, signed):
    doc = signed()
    doc["bias"][0] = -1000.0  # the proxy "fixes" the bias; the signature no longer matches
    stub.serve(200, _bytes(doc))
    _assert_kept(primed.sync(), "bad signature")
    stub.serve(200, _bytes({k: v for k, v in signed().items() if k != "signature"}))
    _assert_kept(primed.sync(), "not signed")


def test_other_vehicles_document_refused(primed, stub, signed):
    stub.serve(200, _bytes(signed(case=2)))  # validly signed, for AUV-03
    _assert_kept(primed.sync(), "for vehicle 'AUV-03'")


def test_unknown_model_and_unpublished_refused(primed, stub, signed):
    stub.serve(200, _bytes(signed(model="ellipsoid-v2", version=8)))
    _assert_kept(primed.sync(), "ellipsoid-v2")
    stub.serve(200, _bytes(signed(status="rejected", version=8)))
    _assert_kept(primed.sync(), "status")


def test_server_errors_and_broken_bodies(primed, stub, signed):
    stub.serve(503, b'{"detail":"maintenance"}')
    _assert_kept(primed.sync(), "server error (HTTP 503)")
    stub.serve(200, b"{" + b" " * (MAX_DOCUMENT_BYTES + 10) + b"}")
    _assert_kept(primed.sync(), "limit")
    body = _bytes(signed(version=8))
    stub.serve(200, body[:-40], **{"Content-Length": str(len(body))})  # link drops mid-body
    r = primed.sync()
    _assert_kept(r, "")
    assert "truncated" in r.reason or "broke" in r.reason, r.reason
    stub.serve(200, b"<html>captive portal</html>")
    _assert_kept(primed.sync(), "not valid JSON")
    stub.serve(302, b"", Location="http://198.51.100.1/steal")
    _assert_kept(primed.sync(), "redirect")


def test_wrong_key_refused(primed, stub, vectors):
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
    stub.serve(200, _bytes(_sign(dict(vectors["cases"][0]["document"], version=9), Ed25519PrivateKey.generate())))
    _assert_kept(primed.sync(), "key_id")


def test_corrupted_cache_not_used(primed, stub):
    path = primed.cache.document_path
    path.write_bytes(path.read_bytes().replace(b"-1865.0", b"-1865.5"))
    stub.serve(503)
    r = primed.sync()
    assert (r.status, r.document) == ("no_document", None)
    assert "refused: bad signature" in r.reason
    assert primed.current() is None
    assert "If-None-Match" not in stub.seen[-1]  # no tag claimed for a document we do not trust


def test_a_stale_etag_is_not_sent_for_a_replaced_document(primed, stub, signed):
    # A crash between the two renames: the document changed, the meta file did not.
    primed.cache.document_path.write_bytes(_bytes(signed(version=8)))
    stub.serve(304)
    primed.sync()
    assert "If-None-Match" not in stub.seen[-1]


def test_verified_bytes_are_what_the_cache_holds(primed, signed):
    body = primed.cache.document_path.read_bytes()
    assert body == _bytes(signed())  # the exact served bytes, signature included
    doc = json.loads(body)
    assert canonical_bytes(doc) == _bytes({k: v for k, v in doc.items() if k != "signature"})


def test_loop_mode_backs_off_and_stops(stub, signed, vectors, tmp_path):
    client = VehicleClient(stub.url, "AUV-01", "tok", vectors["public_key_pem"], tmp_path, timeout_s=2)
    stub.serve(503)
    stop, results = threading.Event(), []

    def on_result(r):
        results.append(r)
        if len(results) == 2:
            stub.serve(200, _bytes(signed()))
        if len(results) == 3:
            stop.set()
    last = client.run(60.0, stop, max_backoff_s=0.1, on_result=on_result)
    assert [r.status for r in results] == ["no_document", "no_document", "updated"]
    assert last.status == "updated"
