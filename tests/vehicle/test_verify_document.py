"""vehicle/client.py's ``verify_document`` at each of its checks' edges (the covering tests of
``make mutation`` for signing): the size limit, a strict base64 signature of exactly 64 bytes,
and the vehicle id compared for equality (an id that sorts before or after ours is refused)."""

from __future__ import annotations

import base64
import copy
import json

import pytest

from make_vectors import _sign
from services.signing import key_id as server_key_id
from make_vectors import test_key as _vector_key
from vehicle.client import (
    MAX_DOCUMENT_BYTES, VerificationError, canonical_bytes, key_id, load_public_keys, verify_document,
)

BAD_SIGNATURE = "bad signature: the document was altered or not signed by the provisioned key"


@pytest.fixture(scope="module")
def signed(vectors):
    key = _vector_key()
    doc = {k: v for k, v in vectors["cases"][0]["document"].items() if k != "signature"}
    return _sign(doc, key), load_public_keys(vectors["public_key_pem"])


def _body(doc: dict) -> bytes:
    return json.dumps(doc).encode()


def test_a_valid_document_verifies(signed):
    doc, keys = signed
    parsed, coeffs = verify_document(_body(doc), keys, doc["vehicle_id"])
    assert parsed == doc and coeffs.version == doc["version"]


def test_a_body_over_the_limit_is_refused_by_its_size(signed):
    doc, keys = signed
    body = _body(doc)
    padded = body[:-1] + b" " * (MAX_DOCUMENT_BYTES - len(body)) + b"}"
    assert len(padded) == MAX_DOCUMENT_BYTES
    verify_document(padded, keys, doc["vehicle_id"])  # at the limit: accepted
    with pytest.raises(VerificationError, match=f"is {MAX_DOCUMENT_BYTES + 1} bytes, over the "
                                                f"{MAX_DOCUMENT_BYTES}-byte limit"):
        verify_document(padded + b" ", keys, doc["vehicle_id"])


@pytest.mark.parametrize("tamper", ["65 bytes", "63 bytes", "junk characters"])
def test_a_signature_that_is_not_64_strict_base64_bytes_is_refused(signed, tamper):
    doc, keys = signed
    doc = copy.deepcopy(doc)
    value = base64.b64decode(doc["signature"]["value"])
    if tamper == "65 bytes":  # the right 64 bytes and one more: a lax length check would pass them on
        doc["signature"]["value"] = base64.b64encode(value + b"\0").decode()
    elif tamper == "63 bytes":
        doc["signature"]["value"] = base64.b64encode(value[:63]).decode()
    else:  # non-alphabet characters a lax decoder would drop, leaving the valid signature
        text = doc["signature"]["value"]
        doc["signature"]["value"] = text[:10] + "*" + text[10:]
    with pytest.raises(VerificationError) as info:
        verify_document(_body(doc), keys, doc["vehicle_id"])
    assert str(info.value) == BAD_SIGNATURE


@pytest.mark.parametrize("other", ["AUV-00", "AUV-02", "AUV-01 "])
def test_a_document_for_another_vehicle_is_refused_whichever_way_its_id_sorts(signed, other):
    doc, keys = signed
    assert doc["vehicle_id"] == "AUV-01"
    with pytest.raises(VerificationError, match=f"the document is for vehicle 'AUV-01', not {other!r}"):
        verify_document(_body(doc), keys, other)


def _resigned(doc: dict, **changes) -> dict:
    body = {k: v for k, v in doc.items() if k != "signature"}
    body.update(changes)
    return _sign(body, _vector_key())


@pytest.mark.parametrize("version, accepted", [(1, True), (2, True), (0, False), (-1, False), (True, False)])
def test_the_version_must_be_an_integer_of_at_least_one(signed, version, accepted):
    doc, keys = signed
    doc = _resigned(doc, version=version)
    if accepted:
        assert verify_document(_body(doc), keys, "AUV-01")[1].version == version
    else:
        with pytest.raises(VerificationError, match=f"version {version!r} is not an integer ≥ 1"):
            verify_document(_body(doc), keys, "AUV-01")


@pytest.mark.parametrize("level, min_level, accepted", [
    ("backstep", "backstep", True), ("swing", "backstep", True), ("spin", "backstep", False),
    ("swing", "swing", True), ("backstep", "swing", False), ("spin", "spin", True)])
def test_the_lowest_accepted_level_is_inclusive(signed, level, min_level, accepted):
    doc, keys = signed
    doc = _resigned(doc, level=level)
    if accepted:
        assert verify_document(_body(doc), keys, "AUV-01", min_level=min_level)[0]["level"] == level
    else:
        with pytest.raises(VerificationError, match=f"level is {level!r}, below the lowest level this vehicle "
                                                    f"accepts \\({min_level!r}\\)"):
            verify_document(_body(doc), keys, "AUV-01", min_level=min_level)


def test_a_document_is_for_its_own_magnetometer_only(signed):
    doc, keys = signed
    named = _resigned(doc, sensor_id="131874")
    assert verify_document(_body(named), keys, "AUV-01", sensor_id="131874")[0]["sensor_id"] == "131874"
    assert verify_document(_body(doc), keys, "AUV-01", sensor_id="default")[0] == doc  # no sensor_id: the default
    for other in ("131873", "default"):
        with pytest.raises(VerificationError, match=f"is for magnetometer '131874', not {other!r}"):
            verify_document(_body(named), keys, "AUV-01", sensor_id=other)
    with pytest.raises(VerificationError, match="is for magnetometer 'default', not '131874'"):
        verify_document(_body(doc), keys, "AUV-01", sensor_id="131874")


@pytest.mark.parametrize("alg", ["AAA", "ZZZ", "ed25519", None])
def test_only_the_ed25519_algorithm_is_accepted(signed, alg):
    doc, keys = signed
    doc = copy.deepcopy(doc)
    doc["signature"]["alg"] = alg
    with pytest.raises(VerificationError, match=f"signature algorithm {alg!r} is not Ed25519"):
        verify_document(_body(doc), keys, "AUV-01")


def test_the_key_id_is_the_servers_first_16_hex_digits(vectors):
    # The server's signing module computes it on its own side (services/signing.py).
    key = _vector_key()
    assert key_id(key.public_key()) == server_key_id(key) and len(key_id(key.public_key())) == 16
    assert list(load_public_keys(vectors["public_key_pem"])) == [key_id(key.public_key())]


def test_canonical_bytes_refuse_a_number_json_has_not():
    with pytest.raises(ValueError):
        canonical_bytes({"bias": [float("nan"), 0.0, 0.0]})


@pytest.mark.parametrize("status", ["candidate", "rejected", "superseded", None])
def test_only_a_published_document_is_applied(signed, status):
    doc, keys = signed
    doc = _resigned(doc, status=status)
    with pytest.raises(VerificationError, match=f"status is {status!r}, not 'published'"):
        verify_document(_body(doc), keys, "AUV-01")
