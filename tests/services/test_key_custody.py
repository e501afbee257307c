"""Issue 25, item 3: keys are never invented. A store that signed and lost its key refuses to serve
and to sign, naming the key id it lost, and `store check` reports it; `keys rotate` makes a new
key that signs beside the old one for an overlap; `keys public` prints every key in service."""

from __future__ import annotations

import json
import re

from service_helpers import magcal, one_line_error
from storage.store import Store
from tests.vehicle.conftest import free_port

DOC = {"model": "axis-aligned", "bias": [-1865.0, 1385.0, -5171.0], "scale": [0.19947, 0.09181, 0.26142],
       "swing_rad": {"A": 0.14}}
PEM_BLOCK = re.compile(r"-----BEGIN PUBLIC KEY-----.+?-----END PUBLIC KEY-----", re.S)


def _signed_store(home):
    store = Store.open(home)
    store.versions.add("AUV-01", dict(DOC), status="published")
    first = json.loads(magcal("keys", "public", "--json", home=home, check=0).stdout)
    return store, first["key_id"]


def test_a_store_that_signed_and_lost_its_key_refuses_to_serve_sign_and_check(tmp_path):
    home = tmp_path / "store"
    _, lost = _signed_store(home)
    (home / "keys" / "signing.pem").unlink()

    line = one_line_error(magcal("keys", "public", home=home))
    assert "signing_key_lost" in line and lost in line
    line = one_line_error(magcal("serve", "--port", free_port(), home=home, timeout=120))
    assert "signing_key_lost" in line and lost in line
    assert not (home / "keys" / "signing.pem").exists()  # no key invented in its place

    check = magcal("store", "check", home=home)
    assert check.returncode == 1
    assert any(lost in l and l.split()[0].startswith("signing_key_lost") for l in check.stdout.splitlines()), \
        check.stdout


def test_a_store_that_never_signed_gets_its_first_key_once(tmp_path):
    home = tmp_path / "store"
    Store.open(home)
    a = json.loads(magcal("keys", "public", "--json", home=home, check=0).stdout)
    assert [k["key_id"] for k in Store.open(home).signing_keys.in_service()] == [a["key_id"]]
    assert magcal("store", "check", home=home).returncode == 0


def test_rotate_signs_with_both_keys_for_the_overlap_and_then_the_new_one(tmp_path):
    from config.settings import get_settings
    from services.cache import served_document
    from services.keyring import load_signing_keys
    from services.signing import load_public_key_pem, verify_document as service_verify
    from vehicle.client import load_public_keys, verify_document

    home = tmp_path / "store"
    store, old = _signed_store(home)
    rotated = magcal("keys", "rotate", "--overlap-hours", "24", "--json", home=home, check=0)
    new = [k["key_id"] for k in json.loads(rotated.stdout)["keys"]]
    assert new[0] == old and len(new) == 2 and new[1] != old
    public = magcal("keys", "public", home=home, check=0).stdout
    assert len(PEM_BLOCK.findall(public)) == 2  # every key in service, for the vehicles

    keys = load_signing_keys(store, get_settings(fresh=True))
    body = served_document(store.versions.latest_published("AUV-01"), keys).body
    doc = json.loads(body)
    assert doc["signature"]["key_id"] == old and [s["key_id"] for s in doc["signature"]["also"]] == [new[1]]
    pems = PEM_BLOCK.findall(public)
    # An existing verifier (the canonical bytes exclude signature, so also) pinned to the old key …
    assert service_verify(doc, load_public_key_pem(pems[0]))
    # … and a vehicle pinned to the new key alone both accept it.
    only_new = {k: v for k, v in load_public_keys(public).items() if k == new[1]}
    assert verify_document(body, only_new, "AUV-01")[0]["version"] == 1

    # The API serves both public keys and signs the vehicles' documents with both.
    from fastapi.testclient import TestClient

    from config.settings import MagcalSettings
    from services.app import create_app
    _, vehicle = store.tokens.create("vehicle", "AUV-01")
    with TestClient(create_app(MagcalSettings(home=home)), raise_server_exceptions=False) as api:
        served_keys = api.get("/v1/keys/signing").json()
        latest = api.get("/v1/vehicles/AUV-01/coefficients/latest", headers={"Authorization": f"Bearer {vehicle}"})
    assert served_keys["key_id"] == old and [k["key_id"] for k in served_keys["keys"]] == new
    assert latest.status_code == 200 and verify_document(latest.content, only_new, "AUV-01")[0]["version"] == 1
    assert latest.json()["publication"]["sequence"] == 1 and latest.headers["magcal-freshness"]

    # A rotation with no overlap retires both older keys at once: only the newest signs.
    last = json.loads(magcal("keys", "rotate", "--overlap-hours", "0", "--json", home=home, check=0).stdout)["keys"]
    assert len(last) == 1 and last[0]["key_id"] not in new
    doc = json.loads(served_document(store.versions.latest_published("AUV-01"),
                                     load_signing_keys(store, get_settings(fresh=True))).body)
    assert doc["signature"]["key_id"] == last[0]["key_id"] and "also" not in doc["signature"]
