"""Ed25519 signatures of the coefficient documents the service serves (issue 10, item 1).

The signed bytes — the *canonical serialisation* — of a document ``doc`` are::

    json.dumps({k: v for k, v in doc.items() if k != "signature"},
               sort_keys=True, separators=(",", ":"), ensure_ascii=False,
               allow_nan=False).encode("utf-8")

i.e. JSON with every object's keys sorted (by code point), no whitespace, non-ASCII characters
written as themselves in UTF-8, no NaN/Infinity, and the top-level ``signature`` field left
out. The signature travels in the document itself, as a top-level field::

    "signature": {"alg": "Ed25519",
                  "key_id": "<first 16 hex digits of SHA-256 of the 32-byte raw public key>",
                  "value": "<standard base64 (RFC 4648 §4, with padding) of the 64-byte signature>"}

During a key rotation's overlap (``magcal keys rotate``) the ``signature`` object also carries
the newer key's signature over the same bytes, ``"also": [{"alg", "key_id", "value"}, ...]``: it
lies inside ``signature``, so the canonical bytes and every existing verifier are unchanged (an
older client checks ``value`` alone); a newer client accepts the document when any one of the
signatures is by a key it has pinned.

Freshness statements (issue 25, against a server or a man in the middle that freezes a vehicle on
an old document by answering 304): every answer of the coefficients endpoint, 304 included,
carries the header ``Magcal-Freshness``: standard base64 of the canonical JSON of
``{"format": "magcal.freshness/1", "vehicle_id", "sensor_id", "sequence", "version",
"issued_at", "expires_at", "signature": {...}}``, signed by the same rules. ``sequence`` is the
publication sequence in service for that (vehicle, sensor) (docs/coefficient-document.md).

A vehicle verifies by removing ``signature``, serialising the rest as above and checking the
value with the public key it was given (``magcal keys public``, or GET /v1/keys/signing — but
pin the key out of band: a key fetched over the same channel proves nothing).
Numbers are serialised by Python's ``json`` (shortest repr that round-trips); a verifier in
another language should verify over the bytes it re-serialises from the parsed values the
same way, or keep the received bytes and re-canonicalise them with a JSON canonicaliser that
matches these rules.

May import: cryptography and the standard library.
"""

from __future__ import annotations

import base64
import datetime as _dt
import hashlib
import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey


class KeyFormatError(ValueError):
    """A key file or PEM text that is not an Ed25519 key this service can sign or verify with
    (code ``key_format_invalid``; ``value``: the key file, where there is one)."""

    code = "key_format_invalid"
    limit = None

    def __init__(self, message: str, *, path: str | None = None):
        super().__init__(message)
        self.value = path

ALG = "Ed25519"
SIGNATURE_FIELD = "signature"
#: The further signatures of a rotation's overlap, inside the ``signature`` object.
ALSO_FIELD = "also"
FRESHNESS_FORMAT = "magcal.freshness/1"
FRESHNESS_HEADER = "Magcal-Freshness"


@dataclass(frozen=True)
class SigningKeys:
    """The private keys that sign: ``primary`` makes ``signature``; ``also`` (a rotation's
    overlap) the further signatures in ``signature.also`` (services.keyring says which)."""

    primary: Ed25519PrivateKey
    also: tuple = ()

    @property
    def in_service(self) -> tuple:
        return (self.primary, *self.also)


def canonical_bytes(doc: dict) -> bytes:
    """The bytes that are signed: ``doc`` without ``signature`` as canonical JSON (module docstring)."""
    body = {k: v for k, v in doc.items() if k != SIGNATURE_FIELD}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False).encode("utf-8")


def _public(key) -> Ed25519PublicKey:
    return key.public_key() if isinstance(key, Ed25519PrivateKey) else key


def key_id(key) -> str:
    """First 16 hex digits of the SHA-256 of the raw 32-byte public key (private or public key given)."""
    raw = _public(key).public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


def public_key_pem(key) -> str:
    """The public half as PEM (SubjectPublicKeyInfo) text."""
    return _public(key).public_bytes(serialization.Encoding.PEM,
                                     serialization.PublicFormat.SubjectPublicKeyInfo).decode("ascii")


def load_public_key_pem(pem: str | bytes) -> Ed25519PublicKey:
    key = serialization.load_pem_public_key(pem.encode() if isinstance(pem, str) else pem)
    if not isinstance(key, Ed25519PublicKey):
        raise KeyFormatError("the public key is not an Ed25519 key")
    return key


def load_or_create_key(path: str | os.PathLike) -> Ed25519PrivateKey:
    """The Ed25519 private key in the PEM file ``path``, created (mode 0600, folder 0700) if missing.

    Creation is race-free between processes (several uvicorn workers starting at once): the
    key is written to a private temporary file and hard-linked into place, so exactly one
    key wins and every process loads that one.
    """
    path = Path(path)
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        key = Ed25519PrivateKey.generate()
        pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
        tmp = path.with_name(f".tmp-{os.getpid()}-{secrets.token_hex(4)}-{path.name}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(pem)
                fh.flush()
                os.fsync(fh.fileno())
            try:
                os.link(tmp, path)
            except FileExistsError:
                pass  # another process created it first: use theirs
        finally:
            tmp.unlink(missing_ok=True)
    data = path.read_bytes()
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as e:
        raise KeyFormatError(f"{path} is not an unencrypted PEM private key ({e})", path=str(path)) from e
    if not isinstance(key, Ed25519PrivateKey):
        raise KeyFormatError(f"{path} holds a {type(key).__name__}, not an Ed25519 private key", path=str(path))
    return key


def signature_of(doc: dict, key: Ed25519PrivateKey) -> dict:
    """The ``signature`` field for ``doc``."""
    value = key.sign(canonical_bytes(doc))
    return {"alg": ALG, "key_id": key_id(key), "value": base64.b64encode(value).decode("ascii")}


def _as_keys(keys) -> SigningKeys:
    return keys if isinstance(keys, SigningKeys) else SigningKeys(keys)


def sign_document(doc: dict, keys) -> dict:
    """A copy of ``doc`` with its ``signature`` field (replacing any it had), by ``keys`` (a
    private key, or :class:`SigningKeys`: the primary's, with ``also`` the others')."""
    keys = _as_keys(keys)
    signed = {k: v for k, v in doc.items() if k != SIGNATURE_FIELD}
    signature = signature_of(signed, keys.primary)
    if keys.also:
        signature[ALSO_FIELD] = [signature_of(signed, key) for key in keys.also]
    signed[SIGNATURE_FIELD] = signature
    return signed


def _utc_text(at: _dt.datetime) -> str:
    return at.astimezone(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def freshness_statement(vehicle_id: str, sensor_id: str, sequence: int | None, version: int | None, keys, *,
                        ttl_s: float, now: _dt.datetime | None = None) -> dict:
    """The signed statement that (vehicle, sensor)'s publication ``sequence`` (``version``) is the
    one in service, valid ``ttl_s`` [s] from ``now`` (module docstring)."""
    now = _dt.datetime.now(_dt.timezone.utc) if now is None else now
    body = {"format": FRESHNESS_FORMAT, "vehicle_id": vehicle_id, "sensor_id": sensor_id, "sequence": sequence,
            "version": version, "issued_at": _utc_text(now),
            "expires_at": _utc_text(now + _dt.timedelta(seconds=float(ttl_s)))}
    return sign_document(body, keys)


def freshness_header(statement: dict) -> str:
    """The ``Magcal-Freshness`` header value of a signed statement: base64 of its compact JSON."""
    return base64.b64encode(json.dumps(statement, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                                       allow_nan=False).encode("utf-8")).decode("ascii")


def verify_document(doc: dict, public_key) -> bool:
    """True when ``doc`` carries a valid Ed25519 signature by ``public_key`` (a public or private
    key, or PEM text) over its canonical bytes; False otherwise (missing, malformed, wrong key)."""
    if isinstance(public_key, (str, bytes)):
        public_key = load_public_key_pem(public_key)
    public_key = _public(public_key)
    sig = doc.get(SIGNATURE_FIELD) if isinstance(doc, dict) else None
    if not isinstance(sig, dict):
        return False
    also = sig.get(ALSO_FIELD) if isinstance(sig.get(ALSO_FIELD), list) else []
    return any(_valid(one, doc, public_key) for one in [sig, *also])


def _valid(sig, doc: dict, public_key: Ed25519PublicKey) -> bool:
    """One signature object (``alg``, ``key_id``, ``value``) checked against ``public_key``."""
    if not isinstance(sig, dict) or sig.get("alg") != ALG or not isinstance(sig.get("value"), str):
        return False
    if sig.get("key_id") not in (None, key_id(public_key)):
        return False
    try:
        value = base64.b64decode(sig["value"], validate=True)
        public_key.verify(value, canonical_bytes(doc))
    except (InvalidSignature, ValueError, TypeError):
        return False
    return True


__all__ = ["ALG", "ALSO_FIELD", "FRESHNESS_FORMAT", "FRESHNESS_HEADER", "SigningKeys", "freshness_statement",
           "freshness_header", "KeyFormatError", "canonical_bytes", "key_id", "public_key_pem", "load_public_key_pem", "load_or_create_key",
           "sign_document", "signature_of", "verify_document"]
