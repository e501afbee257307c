"""Signed coefficient documents: canonical bytes, sign/verify, the key file."""

from __future__ import annotations

import base64
import json
import multiprocessing
import stat

from services.signing import (canonical_bytes, key_id, load_or_create_key, load_public_key_pem, public_key_pem,
                              sign_document, verify_document)

DOC = {"vehicle_id": "AUV-01", "version": 7, "bias": [-1865.0, 1385.0, -5171.0], "scale": [0.19947, 0.09181, 0.26142],
       "quality": {"b": 1, "a": "Ω"}, "status": "published"}


def test_canonical_bytes_are_sorted_compact_utf8_without_signature():
    data = canonical_bytes(dict(DOC, signature={"alg": "x"}))
    assert data == json.dumps(DOC, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
    assert "Ω".encode() in data and b" " not in data and b"signature" not in data
    assert canonical_bytes({"b": 1, "a": 2}) == b'{"a":2,"b":1}'


def test_sign_and_verify(tmp_path):
    key = load_or_create_key(tmp_path / "k.pem")
    signed = sign_document(DOC, key)
    assert set(signed["signature"]) == {"alg", "key_id", "value"}
    assert signed["signature"]["alg"] == "Ed25519" and signed["signature"]["key_id"] == key_id(key)
    assert len(base64.b64decode(signed["signature"]["value"])) == 64
    assert verify_document(signed, key.public_key())
    assert verify_document(signed, public_key_pem(key))
    assert verify_document(json.loads(json.dumps(signed)), load_public_key_pem(public_key_pem(key)))
    assert DOC.get("signature") is None  # the input is not changed


def test_tampered_wrong_key_or_unsigned_documents_do_not_verify(tmp_path):
    key = load_or_create_key(tmp_path / "k.pem")
    other = load_or_create_key(tmp_path / "other.pem")
    signed = sign_document(DOC, key)
    assert not verify_document(dict(signed, bias=[0.0, 0.0, 0.0]), key)
    assert not verify_document(dict(signed, status="superseded"), key)
    assert not verify_document(signed, other)
    assert not verify_document(DOC, key)
    assert not verify_document(dict(signed, signature=dict(signed["signature"], value="!!")), key)
    assert not verify_document(dict(signed, signature=dict(signed["signature"], alg="RS256")), key)


def test_key_file_is_created_0600_once_and_reused(tmp_path):
    path = tmp_path / "keys" / "signing.pem"
    key = load_or_create_key(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert key_id(load_or_create_key(path)) == key_id(key)
    assert list(path.parent.iterdir()) == [path]  # no temporary left behind
    assert len(key_id(key)) == 16


def _make(path, queue):
    queue.put(key_id(load_or_create_key(path)))


def test_concurrent_creation_agrees_on_one_key(tmp_path):
    path = tmp_path / "signing.pem"
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_make, args=(path, queue)) for _ in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(10)
    ids = {queue.get(timeout=5) for _ in procs}
    assert len(ids) == 1 and ids == {key_id(load_or_create_key(path))}
