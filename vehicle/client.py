"""The vehicle's coefficient client: poll, verify, cache atomically, and fall back safely.

A vehicle polls ``GET {url}/v1/vehicles/{id}/coefficients/latest`` with its Bearer token and
``If-None-Match``; it must never steer by a half-downloaded or forged document. So a fetched
document is used only once it passes :func:`verify_document`, it replaces the cache only by an
atomic rename, and on *any* failure (no link, timeout, HTTP error, oversized or undecodable
body, bad signature, another vehicle's document, unknown model) the verified cached document
stays in use and :class:`SyncResult` says why.

Anti-rollback and freshness (issue 25, as TUF and Uptane do it): a served document carries its
publication sequence (``publication.sequence``, one more at every publish or roll-back); the
client keeps the highest it accepted (``<vehicle>.state.json`` beside the cache) and refuses a
lower one — a replayed old document — with status ``rollback_refused`` (exit 3, the cached
document kept). Every answer, 304 included, carries a signed freshness statement
(``Magcal-Freshness``); once a vehicle holds sequenced documents, a poll that brings no valid,
unexpired statement for its sequence after the last one expired gives status ``stale`` (exit 4):
it keeps steering with the cached document, but says the server has not confirmed it is current
(a server or a man in the middle answering 304 forever cannot freeze it silently). ``timeout_s``
bounds the whole exchange (a server dripping one byte a second included).

Runnable on a companion computer: ``python -m vehicle.client --url … --vehicle … --token-file …
--public-key key.pem --cache DIR [--interval N]`` (``magcal vehicle-sync`` calls :func:`main`).

May import: the standard library, ``cryptography`` and ``vehicle.apply`` — never services or
storage (the canonical-JSON and signature rules of ``services/signing.py`` are re-implemented
here on purpose: this module ships to vehicles alone).
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import datetime as _dt
import functools
import hashlib
import http.client
import json
import logging
import math
import os
import random
import re
import secrets
import signal
import socket
import ssl
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from vehicle.apply import Coefficients, DocumentError, coefficients_of

log = logging.getLogger("magcal.vehicle")

ALG = "Ed25519"
SIGNATURE_FIELD = "signature"
#: Largest response body accepted [bytes]; a coefficient document (docs/coefficient-document.md) is a few kB.
MAX_DOCUMENT_BYTES = 256 * 1024
USER_AGENT = "magcal-vehicle/1"
#: As storage/paths.py: also what makes the id safe as a cache file name.
VEHICLE_ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
STATUSES = ("updated", "not_modified", "cached", "no_document", "rollback_refused", "stale")
ALSO_FIELD = "also"
FRESHNESS_FORMAT = "magcal.freshness/1"
FRESHNESS_HEADER = "Magcal-Freshness"
#: Largest freshness header accepted [bytes] (a statement is ~400).
MAX_FRESHNESS_BYTES = 8192


class VerificationError(Exception):
    """A document (fetched or cached) is not one this vehicle may use; the message says why."""

    code = "document_refused"


class TokenFileError(ValueError):
    """A token file that does not hold exactly one token; the message never holds the secret."""

    code = "token_file_invalid"


class ClientSettingError(ValueError):
    """A setting of the client (:class:`VehicleClient`'s arguments, the pinned public keys, the
    lowest level accepted) it cannot work with; the message names it, the rule and the value
    (never a token's). ``value`` and ``limit``: the value refused and the bound it broke, where
    there are some."""

    code = "client_setting_invalid"

    def __init__(self, message: str, *, value=None, limit=None):
        super().__init__(message)
        self.value, self.limit = value, limit


#: A token is one word of printable ASCII: no space, no control character (a newline in it
#: would end the Authorization header, and urllib's refusal would quote the secret).
_TOKEN_PATTERN = re.compile(r"[\x21-\x7e]+")


def read_token_file(path) -> str:
    """The token in ``path``: its first line, stripped. A file with more than one non-empty line
    (e.g. the three lines ``magcal token create`` prints, redirected) is refused with
    :class:`TokenFileError`; make the file with ``magcal token create … --output FILE``."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise TokenFileError(f"token file {path} is not UTF-8 text; it must hold the token alone on one line") from None
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    if not lines:
        raise TokenFileError(f"token file {path} is empty; it must hold the vehicle's token on one line")
    if len(lines) > 1:
        raise TokenFileError(f"token file {path} holds {len(lines)} non-empty lines; it must hold the token alone "
                             "on one line (make it with `magcal token create --role vehicle --vehicle ID --output "
                             "FILE`)")
    return lines[0]


# ---- canonical bytes and signature (same rules as services/signing.py) ---------------------

def canonical_bytes(doc: dict) -> bytes:
    """The signed bytes: ``doc`` without its top-level ``signature``, as JSON with sorted keys,
    separators ``(",", ":")``, non-ASCII as UTF-8, no NaN/Infinity."""
    body = {k: v for k, v in doc.items() if k != SIGNATURE_FIELD}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False).encode("utf-8")


def key_id(public_key: Ed25519PublicKey) -> str:
    """First 16 hex digits of the SHA-256 of the raw 32-byte public key."""
    raw = public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


_PEM_BLOCK = re.compile(rb"-----BEGIN PUBLIC KEY-----.+?-----END PUBLIC KEY-----", re.S)


def load_public_keys(pem) -> dict[str, Ed25519PublicKey]:
    """The Ed25519 public keys in PEM text (one or several ``PUBLIC KEY`` blocks — several allow a
    key roll-over: provision the new key before the server signs with it), by key id."""
    data = pem.encode("ascii") if isinstance(pem, str) else bytes(pem)
    keys = {}
    for block in _PEM_BLOCK.findall(data):
        key = serialization.load_pem_public_key(block)
        if not isinstance(key, Ed25519PublicKey):
            raise ClientSettingError("a public key in the PEM text is not an Ed25519 key")
        keys[key_id(key)] = key
    if not keys:
        raise ClientSettingError("no PEM 'PUBLIC KEY' block found (expected the output of `magcal keys public`)")
    return keys


_NOT_JSON = "the document is not valid JSON: "


def _no_constants(name: str):
    raise VerificationError(f"{_NOT_JSON}JSON constant {name} is not allowed in a coefficient document")


def _finite_float(text: str) -> float:
    # json reads 1e999 as inf without complaint: a non-finite number anywhere refuses the document.
    value = float(text)
    if not math.isfinite(value):
        raise VerificationError(f"{_NOT_JSON}number {text} is not finite: not allowed in a coefficient document")
    return value


def _no_duplicates(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise VerificationError(f"{_NOT_JSON}duplicate JSON key {k!r}")
        out[k] = v
    return out


def parse_document(body: bytes) -> dict:
    """Strict JSON parse of a document's bytes: UTF-8, one object, no duplicate keys, no NaN or
    non-finite number anywhere (``1e999``)."""
    try:
        doc = json.loads(body.decode("utf-8"), parse_constant=_no_constants, object_pairs_hook=_no_duplicates,
                         parse_float=_finite_float)
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise VerificationError(f"{_NOT_JSON}{e}") from None
    if not isinstance(doc, dict):
        raise VerificationError(f"the document is not a JSON object but a {type(doc).__name__}")
    return doc


#: Calibration levels, lowest first (issue 17; magcal's calibration.levels): a document without
#: ``level`` was made by the whole method, ``swing``.
LEVELS = ("spin", "backstep", "swing")


def check_min_level(min_level) -> str | None:
    """``min_level`` if it is None or one of :data:`LEVELS`, else :class:`ClientSettingError`."""
    if min_level is not None and min_level not in LEVELS:
        raise ClientSettingError(f"min_level must be one of {', '.join(LEVELS)}, got {min_level!r}", value=min_level)
    return min_level


def check_signature(doc: dict, public_keys: dict[str, Ed25519PublicKey]) -> None:
    """:class:`VerificationError` unless ``doc``'s ``signature`` — or one of ``signature.also``, a
    key rotation's further signatures over the same canonical bytes — is a valid Ed25519 signature
    by one of the pinned ``public_keys``."""
    sig = doc.get(SIGNATURE_FIELD)
    if not isinstance(sig, dict):
        raise VerificationError("the document is not signed (no 'signature' object)")
    also = sig.get(ALSO_FIELD) if isinstance(sig.get(ALSO_FIELD), list) else []
    candidates = [s for s in [sig, *also] if isinstance(s, dict)]
    if not any(s.get("alg") == ALG for s in candidates):
        raise VerificationError(f"signature algorithm {sig.get('alg')!r} is not {ALG}")
    pinned = [s for s in candidates if s.get("alg") == ALG and s.get("key_id") in public_keys]
    if not pinned:
        ids = ", ".join(repr(s.get("key_id")) for s in candidates)
        raise VerificationError(f"signature key_id {ids} is not a provisioned key ({', '.join(sorted(public_keys))})")
    signed = canonical_bytes(doc)
    for one in pinned:
        try:
            value = base64.b64decode(one.get("value"), validate=True)
            if len(value) != 64:  # not an Ed25519 signature: try the next one
                continue
            public_keys[one["key_id"]].verify(value, signed)
            return
        except (InvalidSignature, ValueError, TypeError):
            continue
    raise VerificationError("bad signature: the document was altered or not signed by the provisioned key")


def publication_sequence(doc: dict) -> int | None:
    """The document's publication sequence (``publication.sequence``), or None for a document
    from a server before issue 25; :class:`VerificationError` for a malformed one."""
    publication = doc.get("publication")
    if publication is None:
        return None
    seq = publication.get("sequence") if isinstance(publication, dict) else None
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 1:
        raise VerificationError(f"the document's publication sequence {seq!r} is not an integer ≥ 1")
    return seq


def _utc(text) -> _dt.datetime | None:
    if not isinstance(text, str):
        return None
    try:
        at = _dt.datetime.strptime(text, "%Y-%m-%dT%H:%M:%SZ")
    except ValueError:
        return None
    return at.replace(tzinfo=_dt.timezone.utc)


@dataclass(frozen=True)
class Freshness:
    """A verified freshness statement: the publication ``sequence`` in service for our (vehicle,
    sensor), and when the statement ``expires_at`` [UTC]."""

    sequence: int | None
    expires_at: _dt.datetime


def verify_freshness(header: str | None, public_keys: dict[str, Ed25519PublicKey], vehicle_id: str,
                     sensor_id: str) -> Freshness:
    """The statement in a ``Magcal-Freshness`` header value (base64 of signed canonical JSON,
    services/signing.py), if signed by a pinned key for our vehicle and sensor; else
    :class:`VerificationError`."""
    if not header:
        raise VerificationError("the answer carries no freshness statement")
    if len(header) > MAX_FRESHNESS_BYTES:
        raise VerificationError(f"the freshness statement is over {MAX_FRESHNESS_BYTES} bytes")
    try:
        body = base64.b64decode(header.strip(), validate=True)
    except ValueError:
        raise VerificationError("the freshness statement is not base64") from None
    statement = parse_document(body)
    check_signature(statement, public_keys)
    if statement.get("format") != FRESHNESS_FORMAT:
        raise VerificationError(f"the freshness statement's format {statement.get('format')!r} is not "
                                f"{FRESHNESS_FORMAT}")
    if statement.get("vehicle_id") != vehicle_id or statement.get("sensor_id") != sensor_id:
        raise VerificationError(f"the freshness statement is for {statement.get('vehicle_id')!r} sensor "
                                f"{statement.get('sensor_id')!r}, not {vehicle_id!r} sensor {sensor_id!r}")
    expires = _utc(statement.get("expires_at"))
    if expires is None:
        raise VerificationError(f"the freshness statement's expires_at {statement.get('expires_at')!r} is not a time")
    seq = statement.get("sequence")
    if seq is not None and (isinstance(seq, bool) or not isinstance(seq, int)):
        raise VerificationError(f"the freshness statement's sequence {seq!r} is not an integer")
    return Freshness(seq, expires)


def verify_document(body: bytes, public_keys: dict[str, Ed25519PublicKey], vehicle_id: str, *,
                    min_level: str | None = None, sensor_id: str | None = None) -> tuple[dict, Coefficients]:
    """The document in ``body`` and its coefficients, if this vehicle may apply it; else
    :class:`VerificationError` with the reason.

    Checks, in order: size ≤ :data:`MAX_DOCUMENT_BYTES`; strict JSON object; a ``signature``
    with ``alg`` Ed25519, a ``key_id`` among ``public_keys`` and a valid 64-byte signature over
    :func:`canonical_bytes`; ``vehicle_id`` is ours; ``status`` is ``published``; ``version``
    an integer ≥ 1; ``level`` known and not below ``min_level`` (the lowest this vehicle accepts);
    ``sensor_id`` ours when one is given (a document without one is for the default sensor);
    ``publication.sequence``, when present, an integer ≥ 1; ``model`` known and the coefficients
    complete, finite and plausible (:func:`vehicle.apply.coefficients_of`).
    """
    if len(body) > MAX_DOCUMENT_BYTES:
        raise VerificationError(f"the document is {len(body)} bytes, over the {MAX_DOCUMENT_BYTES}-byte limit")
    doc = parse_document(body)
    check_signature(doc, public_keys)
    if doc.get("vehicle_id") != vehicle_id:
        raise VerificationError(f"the document is for vehicle {doc.get('vehicle_id')!r}, not {vehicle_id!r}")
    if sensor_id is not None and (doc.get("sensor_id") or "default") != sensor_id:
        raise VerificationError(f"the document is for magnetometer {doc.get('sensor_id') or 'default'!r}, not "
                                f"{sensor_id!r}")
    if doc.get("status") != "published":
        raise VerificationError(f"the document's status is {doc.get('status')!r}, not 'published'")
    version = doc.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise VerificationError(f"the document's version {version!r} is not an integer ≥ 1")
    level = doc.get("level", "swing")
    if level not in LEVELS:
        raise VerificationError(f"the document's level {level!r} is not one of {', '.join(LEVELS)}")
    if min_level is not None and LEVELS.index(level) < LEVELS.index(min_level):
        raise VerificationError(f"the document's level is {level!r}, below the lowest level this vehicle accepts "
                                f"({min_level!r}); it keeps its cached coefficients")
    publication_sequence(doc)
    try:
        coeffs = coefficients_of(doc)
    except DocumentError as e:
        raise VerificationError(str(e)) from None
    return doc, coeffs


# ---- the cache -----------------------------------------------------------------------------

def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return  # e.g. Windows: directories cannot be opened; the rename is still atomic
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a reader (or a reboot) sees the old file or the new one,
    never a part: temporary file in the same folder, fsync, rename, fsync of the folder."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


@dataclass(frozen=True)
class CachedDocument:
    """A verified cached document: its exact bytes, parsed form, coefficients and ETag (or None)."""

    body: bytes
    document: dict
    coefficients: Coefficients
    etag: str | None


class DocumentCache:
    """``<dir>/<vehicle>.json`` — the exact verified bytes as served — and ``<vehicle>.meta.json``
    beside it: ``{"etag", "sha256", "fetched_at"}``. The ETag is used only while ``sha256``
    matches the document (two files cannot be replaced together; a crash between the two
    renames must not make a stale tag claim a document we do not hold). Every load verifies
    the document again, so a corrupted or edited cache file is not used."""

    def __init__(self, cache_dir, vehicle_id: str, public_keys: dict[str, Ed25519PublicKey], *,
                 min_level: str | None = None, sensor_id: str | None = None):
        self.min_level = check_min_level(min_level)
        self.sensor_id = sensor_id
        self.dir = Path(cache_dir)
        self.vehicle_id = vehicle_id
        self.public_keys = public_keys
        self.document_path = self.dir / f"{vehicle_id}.json"
        self.meta_path = self.dir / f"{vehicle_id}.meta.json"
        self.state_path = self.dir / f"{vehicle_id}.state.json"

    def load_state(self) -> tuple[int | None, _dt.datetime | None]:
        """(the highest publication sequence accepted, when the last freshness statement
        expires) — (None, None) for a vehicle that has none yet."""
        try:
            state = json.loads(self.state_path.read_bytes())
        except (OSError, ValueError):
            return None, None
        if not isinstance(state, dict):
            return None, None
        seq = state.get("highest_sequence")
        return (seq if isinstance(seq, int) and not isinstance(seq, bool) else None), _utc(state.get("fresh_until"))

    def store_state(self, highest_sequence: int | None, fresh_until: _dt.datetime | None) -> None:
        self.dir.mkdir(parents=True, exist_ok=True, mode=0o700)
        state = {"highest_sequence": highest_sequence,
                 "fresh_until": None if fresh_until is None else fresh_until.strftime("%Y-%m-%dT%H:%M:%SZ")}
        atomic_write(self.state_path, json.dumps(state, sort_keys=True).encode())

    def load(self) -> tuple[CachedDocument | None, str | None]:
        """(the verified cached document, None) or (None, why there is none usable)."""
        try:
            body = self.document_path.read_bytes()
        except FileNotFoundError:
            return None, "no cached document"
        except OSError as e:
            return None, f"cached document unreadable: {e}"
        try:
            doc, coeffs = verify_document(body, self.public_keys, self.vehicle_id, min_level=self.min_level,
                                          sensor_id=self.sensor_id)
        except VerificationError as e:
            return None, f"cached document {self.document_path} refused: {e}"
        etag = None
        try:
            meta = json.loads(self.meta_path.read_bytes())
            if isinstance(meta, dict) and meta.get("sha256") == hashlib.sha256(body).hexdigest():
                etag = meta.get("etag") if isinstance(meta.get("etag"), str) else None
        except (OSError, ValueError):
            pass
        return CachedDocument(body, doc, coeffs, etag), None

    def store(self, body: bytes, etag: str | None) -> None:
        """Replace the cached document (bytes already verified) and its ETag."""
        self.dir.mkdir(parents=True, exist_ok=True, mode=0o700)
        atomic_write(self.document_path, body)
        self.store_etag(body, etag)

    def store_etag(self, body: bytes, etag: str | None) -> None:
        meta = {"etag": etag, "sha256": hashlib.sha256(body).hexdigest(),
                "fetched_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        atomic_write(self.meta_path, json.dumps(meta, sort_keys=True).encode())


# ---- the client ----------------------------------------------------------------------------

@dataclass(frozen=True)
class SyncResult:
    """What one poll did.

    status : "updated" (a new verified document is cached and in use), "not_modified" (the
    cached one is current: 304, or the same bytes again), "cached" (the poll failed; the
    verified cached document stays in use — ``reason`` says why), "no_document" (the poll
    failed and there is no usable cached document: do not steer by magnetometer heading),
    "rollback_refused" (a validly signed document with a lower publication sequence than one
    accepted — a replay — was refused; the cached document stays in use), "stale" (the document
    in use is verified but no unexpired freshness statement confirms it is current: steer with
    it, and report it). fresh_until : when the last freshness statement expires (None: none).
    version : of the document in use (None without one); document : the document in use;
    reason : why the poll did not give a current document (None when it did);
    http_status : the HTTP status seen (None without an answer); previous_version : the
    version in use before an update (a lower number than ``version``... or higher: a roll-back).
    """

    status: str
    version: int | None
    reason: str | None
    document: dict | None = dataclasses.field(default=None, repr=False, compare=False)
    http_status: int | None = None
    previous_version: int | None = None
    fresh_until: str | None = None

    @property
    def usable(self) -> bool:
        return self.document is not None

    @property
    def coefficients(self) -> Coefficients | None:
        return coefficients_of(self.document) if self.document is not None else None


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    """Redirects are refused: urllib would resend the Bearer token to wherever they point."""

    def redirect_request(self, req, fp, code, msg, headers, newurl):
        raise urllib.error.HTTPError(req.full_url, code, f"redirect to {newurl} refused", headers, fp)


class _FetchError(Exception):
    def __init__(self, reason: str, http_status: int | None = None, freshness: str | None = None):
        super().__init__(reason)
        self.http_status = http_status
        self.freshness = freshness


class _Deadline:
    """One deadline for a whole exchange: when it passes, the connection's socket is shut down,
    which ends any blocking connect, send or read at once (a per-read socket timeout alone lets a
    server dripping one byte a second hold the client for as long as it likes)."""

    def __init__(self, seconds: float):
        self.at = time.monotonic() + seconds
        self.expired = False
        self._sockets: list = []
        self._lock = threading.Lock()
        self._timer = threading.Timer(seconds, self._expire)
        self._timer.daemon = True
        self._timer.start()

    def remaining(self) -> float:
        return max(0.001, self.at - time.monotonic())

    def watch(self, sock) -> None:
        with self._lock:
            self._sockets.append(sock)
            if not self.expired:
                return
        self._shut(sock)

    def _expire(self) -> None:
        with self._lock:
            self.expired = True
            sockets = list(self._sockets)
        for sock in sockets:
            self._shut(sock)

    @staticmethod
    def _shut(sock) -> None:
        try:
            sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    def cancel(self) -> None:
        self._timer.cancel()


class _DeadlineConnection:
    """An http.client connection (mixed in before it) whose socket the exchange's deadline watches."""

    def __init__(self, *args, deadline: _Deadline, **kwargs):
        kwargs["timeout"] = deadline.remaining()
        super().__init__(*args, **kwargs)
        self._deadline = deadline

    def connect(self):
        super().connect()
        self._deadline.watch(self.sock)


class _DeadlineHTTPConnection(_DeadlineConnection, http.client.HTTPConnection):
    pass


class _DeadlineHTTPSConnection(_DeadlineConnection, http.client.HTTPSConnection):
    pass


class _DeadlineHTTPHandler(urllib.request.HTTPHandler):
    """http with the exchange's :class:`_Deadline` (set on the handler before each request)."""

    deadline: _Deadline | None = None

    def http_open(self, req):
        return self.do_open(functools.partial(_DeadlineHTTPConnection, deadline=self.deadline), req)


class _DeadlineHTTPSHandler(urllib.request.HTTPSHandler):
    deadline: _Deadline | None = None

    def https_open(self, req):
        return self.do_open(functools.partial(_DeadlineHTTPSConnection, deadline=self.deadline), req,
                            context=self._context)


class VehicleClient:
    """Fetch, verify and cache one vehicle's published coefficient document.

    base_url : the API root, e.g. ``https://magcal.example`` (``/v1/...`` is appended);
    vehicle_id : ours; token : the vehicle's Bearer token; public_key_pem : the pinned signing
    key(s), PEM text (``magcal keys public``); cache_dir : folder for the cache; timeout_s :
    bound on a whole request, connect to last byte [s]; ca_file : a CA bundle to trust for
    https instead of the system's; max_bytes : largest body accepted [bytes]; min_level : the
    lowest calibration level accepted (``spin`` < ``backstep`` < ``swing``; default any);
    sensor_id : this magnetometer's id: a document for another sensor is refused (default: not checked).
    """

    def __init__(self, base_url: str, vehicle_id: str, token: str, public_key_pem, cache_dir,
                 timeout_s: float = 5.0, *, ca_file: str | None = None, max_bytes: int = MAX_DOCUMENT_BYTES,
                 min_level: str | None = None, sensor_id: str | None = None):
        if not isinstance(vehicle_id, str) or not VEHICLE_ID_PATTERN.fullmatch(vehicle_id):
            raise ClientSettingError(f"vehicle_id must be 1-64 letters, digits, '.', '_' or '-', got {vehicle_id!r}",
                                     value=vehicle_id)
        if not (timeout_s > 0):
            raise ClientSettingError(f"timeout_s must be > 0, got {timeout_s!r}", value=timeout_s, limit=0)
        if not isinstance(token, str) or not token.strip():
            raise ClientSettingError("token must be the vehicle's non-empty API token")
        if not _TOKEN_PATTERN.fullmatch(token.strip()):  # never quote it: it is a secret
            raise ClientSettingError("token holds spaces, line breaks or other characters a token does not have; "
                                     "give the token alone (one line in --token-file)")
        parsed = urllib.parse.urlsplit(base_url)
        if parsed.scheme not in ("http", "https") or not parsed.netloc:
            raise ClientSettingError(f"base_url must be an http(s) URL, got {base_url!r}", value=base_url)
        self.base_url = base_url.rstrip("/")
        self.vehicle_id = vehicle_id
        self._token = token.strip()
        self.public_keys = load_public_keys(public_key_pem)
        self.min_level = check_min_level(min_level)
        if sensor_id is not None and (not isinstance(sensor_id, str) or not VEHICLE_ID_PATTERN.fullmatch(sensor_id)):
            raise ClientSettingError(f"sensor_id must be 1-64 letters, digits, '.', '_' or '-', got {sensor_id!r}",
                                     value=sensor_id)
        self.sensor_id = sensor_id
        self.cache = DocumentCache(cache_dir, vehicle_id, self.public_keys, min_level=self.min_level,
                                   sensor_id=sensor_id)
        self.timeout_s = float(timeout_s)
        self.max_bytes = min(int(max_bytes), MAX_DOCUMENT_BYTES)
        self.url = f"{self.base_url}/v1/vehicles/{urllib.parse.quote(vehicle_id)}/coefficients/latest"
        if sensor_id is not None:  # a vehicle with several magnetometers asks for this one's document
            self.url += "?" + urllib.parse.urlencode({"sensor": sensor_id})
        self._http = _DeadlineHTTPHandler()
        self._https = _DeadlineHTTPSHandler(context=ssl.create_default_context(cafile=ca_file)
                                            if ca_file is not None else None)
        self._opener = urllib.request.build_opener(_NoRedirect(), self._http, self._https)

    def __repr__(self) -> str:  # never the token
        return f"VehicleClient({self.base_url!r}, {self.vehicle_id!r}, cache_dir={str(self.cache.dir)!r})"

    def current(self) -> dict | None:
        """The verified cached document, or None (for processes that only read the cache)."""
        cached, _ = self.cache.load()
        return cached.document if cached else None

    def _fetch(self, etag: str | None) -> tuple[int, bytes, str | None, str | None]:
        """(HTTP status, body, ETag, freshness header) within one deadline of ``timeout_s``."""
        deadline = _Deadline(self.timeout_s)
        self._http.deadline = self._https.deadline = deadline
        try:
            return self._exchange(etag, deadline)
        except _FetchError as e:
            if deadline.expired:
                raise _FetchError(f"timed out after {self.timeout_s:g} s (the whole exchange)", e.http_status) from None
            raise
        finally:
            deadline.cancel()

    def _exchange(self, etag: str | None, watchdog: _Deadline) -> tuple[int, bytes, str | None, str | None]:
        headers = {"Authorization": f"Bearer {self._token}", "Accept": "application/json",
                   "User-Agent": USER_AGENT}
        if etag:
            headers["If-None-Match"] = etag
        request = urllib.request.Request(self.url, headers=headers, method="GET")
        deadline = watchdog.at
        try:
            with self._opener.open(request, timeout=watchdog.remaining()) as resp:
                length = resp.headers.get("Content-Length")
                if length is not None and length.isdigit() and int(length) > self.max_bytes:
                    raise _FetchError(f"response of {length} bytes is over the {self.max_bytes}-byte limit",
                                      resp.status)
                chunks, size = [], 0
                while True:
                    if time.monotonic() > deadline:
                        raise _FetchError(f"timed out after {self.timeout_s:g} s reading the document", resp.status)
                    chunk = resp.read(16384)
                    if not chunk:
                        break
                    size += len(chunk)
                    if size > self.max_bytes:
                        raise _FetchError(f"response is over the {self.max_bytes}-byte limit", resp.status)
                    chunks.append(chunk)
                body = b"".join(chunks)
                if length is not None and length.isdigit() and int(length) != len(body):
                    raise _FetchError(f"truncated response: {len(body)} of {length} bytes", resp.status)
                return resp.status, body, resp.headers.get("ETag"), resp.headers.get(FRESHNESS_HEADER)
        except urllib.error.HTTPError as e:
            if e.code == 304:
                return (304, b"", e.headers.get("ETag") if e.headers else None,
                        e.headers.get(FRESHNESS_HEADER) if e.headers else None)
            raise _FetchError(_http_reason(e), e.code) from None
        except _FetchError:
            raise
        except (TimeoutError, OSError, urllib.error.URLError, ValueError, ssl.SSLError) as e:
            # http.client.HTTPException subclasses are not OSError: caught below.
            raise _FetchError(f"cannot reach the server ({self.base_url}): connection failed: "
                              f"{getattr(e, 'reason', e)}") from None
        except Exception as e:  # http.client.IncompleteRead, RemoteDisconnected, BadStatusLine …
            raise _FetchError(f"connection to the server ({self.base_url}) broke: {type(e).__name__}: {e}") from None

    def sync(self) -> SyncResult:
        """Poll once; never raises for a network or document problem (see :class:`SyncResult`)."""
        cached, cache_problem = self.cache.load()
        highest, fresh_until = self.cache.load_state()
        if cached is not None:
            seq = publication_sequence(cached.document)
            highest = seq if highest is None or (seq is not None and seq > highest) else highest
        freshness = None
        try:
            status, body, etag, freshness = self._fetch(cached.etag if cached else None)
            result = self._take(cached, cache_problem, highest, status, body, etag)
        except _FetchError as e:
            result = self._fallback(cached, cache_problem, self._redacted(str(e)), e.http_status)
        return self._settle(result, highest, fresh_until, freshness)

    def _fallback(self, cached, cache_problem, reason: str, http_status: int | None = None) -> SyncResult:
        if cached is None:
            return SyncResult("no_document", None, f"{reason}; {cache_problem}", None, http_status)
        have = cached.coefficients.version
        return SyncResult("cached", have, f"{reason}; using cached version {have}", cached.document, http_status)

    def _take(self, cached, cache_problem, highest: int | None, status: int, body: bytes,
              etag: str | None) -> SyncResult:
        """The result of an answer: a verified newer document taken, the cache kept otherwise."""
        have = cached.coefficients.version if cached else None
        if status == 304:
            if cached is None:  # we send If-None-Match only with a usable cache
                return self._fallback(cached, cache_problem, "304 Not Modified without a cached document", 304)
            return SyncResult("not_modified", have, None, cached.document, 304)
        if status != 200:
            return self._fallback(cached, cache_problem, f"unexpected HTTP status {status}", status)
        try:
            doc, coeffs = verify_document(body, self.public_keys, self.vehicle_id, min_level=self.min_level,
                                          sensor_id=self.sensor_id)
        except VerificationError as e:
            return self._fallback(cached, cache_problem, f"fetched document refused: {e}", status)
        if cached is not None and body == cached.body:
            if etag != cached.etag:
                self._try(lambda: self.cache.store_etag(body, etag))
            return SyncResult("not_modified", have, None, cached.document, status)
        refused = self._replay(doc, cached, highest)
        if refused is not None:
            log.warning("%s: %s", self.vehicle_id, refused)
            if cached is None:
                return SyncResult("rollback_refused", None, f"{refused}; {cache_problem}", None, status)
            return SyncResult("rollback_refused", have, f"{refused}; using cached version {have}", cached.document,
                              status)
        if cached is not None and canonical_bytes(doc) == canonical_bytes(cached.document):
            # The same document signed again (a key rotation adds signature.also): keep the new bytes.
            self._try(lambda: self.cache.store(body, etag))
            return SyncResult("not_modified", have, None, doc, status)
        try:
            self.cache.store(body, etag)
        except OSError as e:
            # The document is verified, but without a cache it would be lost at reboot; still
            # use it now (better than the older one) and say so.
            return SyncResult("updated", coeffs.version, f"verified, but the cache write failed: {e}", doc,
                              status, have)
        return SyncResult("updated", coeffs.version, None, doc, status, have)

    @staticmethod
    def _replay(doc: dict, cached, highest: int | None) -> str | None:
        """Why a verified document must be refused as a replay, or None: its publication sequence
        is lower than the highest accepted (or equal, for another document), or it has none after
        sequenced ones were accepted."""
        if highest is None:
            return None
        seq = publication_sequence(doc)
        if seq is None:
            return (f"replayed document refused: version {doc.get('version')} carries no publication sequence, "
                    f"but this vehicle accepted publication sequence {highest}")
        if seq < highest:
            return (f"replayed or rolled-back document refused: its publication sequence {seq} (version "
                    f"{doc.get('version')}) is lower than {highest}, the highest this vehicle accepted")
        if seq == highest and (cached is None or canonical_bytes(doc) != canonical_bytes(cached.document)):
            return (f"document refused: publication sequence {seq} is the one this vehicle accepted, but the "
                    "document differs from it")
        return None

    def _settle(self, result: SyncResult, highest: int | None, fresh_until: _dt.datetime | None,
                freshness: str | None) -> SyncResult:
        """Record the highest sequence and the freshness, and say ``stale`` when the document in
        use is no longer confirmed current by an unexpired statement."""
        seq = publication_sequence(result.document) if result.document is not None else None
        if seq is not None and (highest is None or seq > highest):
            highest = seq
        if result.document is not None and freshness is not None:
            try:
                statement = verify_freshness(freshness, self.public_keys, self.vehicle_id,
                                             result.document.get("sensor_id") or "default")
            except VerificationError as e:
                log.warning("%s: freshness statement refused: %s", self.vehicle_id, e)
            else:
                if statement.sequence == seq and (fresh_until is None or statement.expires_at > fresh_until):
                    fresh_until = statement.expires_at
        if highest is not None or fresh_until is not None:
            self._try(lambda: self.cache.store_state(highest, fresh_until))
        until = None if fresh_until is None else fresh_until.strftime("%Y-%m-%dT%H:%M:%SZ")
        result = dataclasses.replace(result, fresh_until=until)
        enforced = seq is not None or fresh_until is not None
        now = _dt.datetime.now(_dt.timezone.utc)
        if result.status in ("updated", "not_modified", "cached") and enforced and (
                fresh_until is None or now >= fresh_until):
            since = "no freshness statement received" if until is None else f"its freshness expired at {until}"
            why = f"{result.reason}; " if result.reason else ""
            return dataclasses.replace(result, status="stale", reason=(
                f"{why}version {result.version} is in use but not confirmed current: {since} (steering with it)"))
        return result

    def _redacted(self, text: str) -> str:
        """``text`` without the token or any Authorization value (belt and braces: reasons are
        logged and printed)."""
        text = text.replace(self._token, "<token>")
        return re.sub(r"(?i)(bearer)\s+\S+", r"\1 <token>", text)

    @staticmethod
    def _try(fn) -> None:
        try:
            fn()
        except OSError as e:
            log.warning("cache meta write failed: %s", e)

    def run(self, interval_s: float, stop: threading.Event | None = None, *, max_backoff_s: float | None = None,
            on_result=None) -> SyncResult | None:
        """Poll every ``interval_s`` [s] until ``stop`` is set; after a failed poll, retry sooner
        with exponential backoff (1, 2, 4 … s, capped at ``max_backoff_s``, default the
        interval), ±20 % jitter so a fleet does not poll in step. One log line per poll.
        Returns the last result."""
        stop = stop or threading.Event()
        cap = float(max_backoff_s) if max_backoff_s is not None else float(interval_s)
        failures, result = 0, None
        while not stop.is_set():
            result = self.sync()
            log_result(self.vehicle_id, result)
            if on_result is not None:
                on_result(result)
            failures = 0 if result.status in ("updated", "not_modified") else failures + 1
            delay = float(interval_s) if failures == 0 else min(cap, 2.0 ** (failures - 1))
            stop.wait(max(0.05, delay * random.uniform(0.8, 1.2)))
        return result


def log_result(vehicle_id: str, result: SyncResult) -> None:
    """The one log line per poll."""
    if result.status == "updated":
        older = (result.previous_version is not None and result.version is not None
                 and result.version < result.previous_version)
        note = (f" (roll-back from version {result.previous_version})" if older
                else f" (was version {result.previous_version})" if result.previous_version else "")
        extra = f"; {result.reason}" if result.reason else ""
        log.info("%s: updated to version %s%s%s", vehicle_id, result.version, note, extra)
    elif result.status == "not_modified":
        log.info("%s: version %s is current (HTTP %s)", vehicle_id, result.version, result.http_status)
    elif result.status == "cached":
        log.warning("%s: using cached version %s: %s", vehicle_id, result.version, result.reason)
    elif result.status == "stale":
        log.warning("%s: NOT FRESH: %s", vehicle_id, result.reason)
    elif result.status == "rollback_refused":
        log.error("%s: REFUSED: %s", vehicle_id, result.reason)
    else:
        log.error("%s: NO usable coefficient document: %s", vehicle_id, result.reason)


def _http_reason(e: urllib.error.HTTPError) -> str:
    detail = ""
    try:
        problem = json.loads(e.read(4096) or b"{}")
        if isinstance(problem, dict) and isinstance(problem.get("detail"), str):
            detail = f": {problem['detail'][:200]}"
    except (ValueError, OSError, TypeError):
        pass
    if e.code in (401, 403):
        return f"token refused (HTTP {e.code}){detail}"
    if e.code == 404:
        return f"no published document for this vehicle (HTTP 404){detail}"
    if e.code >= 500:
        return f"server error (HTTP {e.code}){detail}"
    if 300 <= e.code < 400:
        return f"redirect refused (HTTP {e.code})"
    return f"HTTP {e.code}{detail}"


# ---- command line --------------------------------------------------------------------------

EXIT_CURRENT, EXIT_CACHED, EXIT_NO_DOCUMENT = 0, 1, 3
#: A replayed (lower-sequence) document was refused: 3 as well (the cached document, if any, stays).
EXIT_ROLLBACK_REFUSED = 3
#: The document in use is verified but not confirmed current (its freshness expired).
EXIT_STALE = 4


def _parser(prog: str | None) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog or "magcal vehicle-sync",
                                description="Fetch, verify and cache this vehicle's coefficient document.")
    p.add_argument("--url", required=True, help="API root, e.g. https://magcal.example")
    p.add_argument("--vehicle", required=True, help="this vehicle's id")
    tok = p.add_mutually_exclusive_group()
    tok.add_argument("--token", help="the vehicle token (prefer --token-file: argv is visible to other users)")
    tok.add_argument("--token-file", type=Path, help="file holding the vehicle token")
    p.add_argument("--public-key", type=Path, required=True,
                   help="PEM file of the pinned signing key(s) (`magcal keys public`)")
    p.add_argument("--cache", type=Path, required=True, help="cache folder")
    p.add_argument("--interval", type=float, default=0.0, help="poll every N seconds; 0 = once (default)")
    p.add_argument("--timeout", type=float, default=5.0,
                   help="deadline for the whole exchange, connect to last byte [s] (default 5)")
    p.add_argument("--ca-file", help="CA bundle for https (default: the system's)")
    p.add_argument("--sensor", help="this magnetometer's sensor id: a document for another sensor is refused")
    p.add_argument("--min-level", choices=LEVELS,
                   help="the lowest calibration level to accept: spin < backstep < swing (default: any)")
    p.add_argument("--json", action="store_true", help="print the (last) result as one JSON line on stdout")
    p.add_argument("--quiet", action="store_true", help="log warnings and errors only")
    return p


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """``magcal vehicle-sync``. Exit status (of the last poll): 0 the document is current,
    1 the poll failed and the verified cached document is in use, 3 no usable document — or a
    replayed document (lower publication sequence) refused, the cached one kept —, 4 the
    document in use is not fresh (no unexpired freshness statement: steering with it), 2 usage
    error. In loop mode Ctrl-C or SIGTERM stops cleanly."""
    p = _parser(prog)
    a = p.parse_args(argv)
    if a.interval < 0:
        p.error(f"--interval must be >= 0, got {a.interval}")
    if not (a.timeout > 0):
        p.error(f"--timeout must be > 0, got {a.timeout}")
    if a.token_file is not None:
        try:
            token = read_token_file(a.token_file)
        except TokenFileError as e:
            p.error(str(e))
        except OSError as e:
            p.error(f"cannot read --token-file {a.token_file}: {e.strerror}")
    else:
        token = a.token or os.environ.get("MAGCAL_VEHICLE_TOKEN", "")
    if not token:
        p.error("give the vehicle token with --token-file (or --token, or $MAGCAL_VEHICLE_TOKEN)")
    try:
        pem = a.public_key.read_bytes()
        client = VehicleClient(a.url, a.vehicle, token, pem, a.cache, a.timeout, ca_file=a.ca_file,
                               min_level=a.min_level, sensor_id=a.sensor)
    except (OSError, ValueError) as e:
        p.error(str(e))
    if not logging.getLogger().handlers and not log.handlers:
        logging.basicConfig(level=logging.WARNING if a.quiet else logging.INFO, stream=sys.stderr,
                            format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    elif a.quiet:
        log.setLevel(logging.WARNING)

    if a.interval == 0:
        result = client.sync()
        log_result(a.vehicle, result)
    else:
        stop = threading.Event()
        previous = None
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
        try:
            result = client.run(a.interval, stop)
        except KeyboardInterrupt:
            stop.set()
            result = None
            log.info("%s: stopped", a.vehicle)
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
        if result is None:
            result = SyncResult(*_cached_result(client))
    if a.json:
        print(json.dumps({"status": result.status, "version": result.version, "reason": result.reason,
                          "http_status": result.http_status, "previous_version": result.previous_version,
                          "fresh_until": result.fresh_until}))
    return {"updated": EXIT_CURRENT, "not_modified": EXIT_CURRENT, "cached": EXIT_CACHED, "stale": EXIT_STALE,
            "rollback_refused": EXIT_ROLLBACK_REFUSED}.get(result.status, EXIT_NO_DOCUMENT)


def _cached_result(client: VehicleClient) -> tuple:
    cached, why = client.cache.load()
    if cached is None:
        return ("no_document", None, f"stopped; {why}", None)
    return ("cached", cached.coefficients.version, "stopped", cached.document)


__all__ = ["ALG", "MAX_DOCUMENT_BYTES", "EXIT_CURRENT", "EXIT_CACHED", "EXIT_NO_DOCUMENT", "EXIT_ROLLBACK_REFUSED",
           "EXIT_STALE", "Freshness", "check_signature", "publication_sequence", "verify_freshness", "CachedDocument", "DocumentCache", "SyncResult", "VehicleClient",
           "VerificationError", "TokenFileError", "ClientSettingError", "read_token_file", "atomic_write", "canonical_bytes", "key_id", "load_public_keys", "main",
           "parse_document", "verify_document"]

if __name__ == "__main__":
    sys.exit(main(prog="python -m vehicle.client"))
