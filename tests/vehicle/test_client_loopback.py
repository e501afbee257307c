"""vehicle.client against a real ``magcal serve`` on loopback (issue 10's scenario, in order)."""

from __future__ import annotations

import json
import urllib.request

import pytest

from vehicle.client import VehicleClient, main

FIELDS = ("model", "bias", "scale", "swing_rad", "gps_delay_s", "soft_iron")


def _coefficients(vectors, case: int, **changes) -> dict:
    doc = {k: v for k, v in vectors["cases"][case]["document"].items() if k in FIELDS}
    doc.update(changes)
    return doc


@pytest.fixture(scope="module")
def fleet(server, vectors):
    from storage.store import Store
    store = Store.open(server.home)
    v1 = store.versions.add("AUV-01", _coefficients(vectors, 0), status="published", input_key="k1")
    store.versions.add("AUV-02", _coefficients(vectors, 2), status="published", input_key="k2")
    _, secret_a = store.tokens.create(role="vehicle", vehicle_id="AUV-01")
    _, secret_b = store.tokens.create(role="vehicle", vehicle_id="AUV-02")
    with urllib.request.urlopen(server.url + "/v1/keys/signing", timeout=5) as r:
        pem = json.loads(r.read())["public_key_pem"]
    return {"store": store, "v1": v1, "a": secret_a, "b": secret_b, "pem": pem}


def test_fetch_304_publish_rollback_and_outage(server, fleet, vectors, tmp_path):
    store = fleet["store"]
    client = VehicleClient(server.url, "AUV-01", fleet["a"], fleet["pem"], tmp_path, timeout_s=5)

    first = client.sync()
    assert (first.status, first.version, first.http_status, first.reason) == ("updated", 1, 200, None)
    assert first.coefficients.bias == tuple(vectors["cases"][0]["document"]["bias"])
    assert (tmp_path / "AUV-01.json").exists() and json.loads((tmp_path / "AUV-01.meta.json").read_text())["etag"]

    second = client.sync()
    assert (second.status, second.version, second.http_status) == ("not_modified", 1, 304)

    store.versions.add("AUV-01", _coefficients(vectors, 0, bias=[-1800.0, 1400.0, -5100.0]), status="published",
                      input_key="k1b")
    third = client.sync()
    assert (third.status, third.version, third.previous_version) == ("updated", 2, 1)
    assert third.document["bias"] == [-1800.0, 1400.0, -5100.0]
    assert client.sync().status == "not_modified"

    store.versions.rollback("AUV-01", 1, actor="test", reason="v2 steers badly")
    back = client.sync()
    assert (back.status, back.version, back.previous_version) == ("updated", 1, 2)  # an older number, legitimately
    assert back.document["bias"] == vectors["cases"][0]["document"]["bias"]

    # A new client process (a reboot) starts from the cache and still gets 304.
    rebooted = VehicleClient(server.url, "AUV-01", fleet["a"], fleet["pem"], tmp_path)
    assert rebooted.current()["version"] == 1
    assert rebooted.sync().http_status == 304

    server.stop()
    try:
        down = client.sync()
        assert (down.status, down.version) == ("cached", 1)
        assert "connection" in down.reason and "cached version 1" in down.reason
        assert down.document["bias"] == vectors["cases"][0]["document"]["bias"]
        # Once, from the command line: exit 1 = cached document in use.
        key = tmp_path / "key.pem"
        key.write_text(fleet["pem"])
        token = tmp_path / "token"
        token.write_text(fleet["a"] + "\n")
        assert main(["--url", server.url, "--vehicle", "AUV-01", "--token-file", str(token), "--public-key",
                     str(key), "--cache", str(tmp_path), "--timeout", "2"]) == 1
    finally:
        server.start()
    assert client.sync().status == "not_modified"


def test_another_vehicles_document_or_token_is_refused(server, fleet, tmp_path):
    # B's token asking for A's document: the server refuses it; A's cache, if any, stays.
    client = VehicleClient(server.url, "AUV-01", fleet["b"], fleet["pem"], tmp_path)
    r = client.sync()
    assert r.status == "no_document" and r.http_status in (401, 403, 404), r
    assert "HTTP 40" in r.reason


def test_first_sync_without_link_has_no_document(fleet, tmp_path):
    from tests.vehicle.conftest import free_port
    client = VehicleClient(f"http://127.0.0.1:{free_port()}", "AUV-01", fleet["a"], fleet["pem"], tmp_path,
                           timeout_s=2)
    r = client.sync()
    assert (r.status, r.version, r.document) == ("no_document", None, None)
    assert "connection" in r.reason and "no cached document" in r.reason


def test_cli_once_updates(server, fleet, tmp_path, capsys):
    key = tmp_path / "key.pem"
    key.write_text(fleet["pem"])
    code = main(["--url", server.url, "--vehicle", "AUV-02", "--token", fleet["b"], "--public-key", str(key),
                 "--cache", str(tmp_path / "cache"), "--json"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0 and out["status"] == "updated" and out["version"] == 1
