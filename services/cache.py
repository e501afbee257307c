"""In-memory caches of the vehicles' hot path: published documents and the token snapshot.

Both are keyed on the file's ``(st_mtime_ns, st_size)`` so one ``os.stat`` per request tells
whether the file changed (a publish, a roll-back, a revocation). The store rewrites both files
atomically (temporary file + ``os.replace``), so a new file always has a new inode and, in
practice, a new mtime; the inode number is part of the key too, which covers a replace
within the file system's timestamp granularity.

Only the catalog's truth is signed (issue 25, item 2): when a published file is (re)read, the
document in it must equal the catalog's published document of that (vehicle, sensor) (the
``catalog_document`` callable, one catalog read per publication, not per request), else
:class:`PublishedMismatch` — the API answers a problem+json 500 ``published_mismatch`` and logs
one line; a file edited on disk is never signed. A file merely *behind* the catalog (a lower
publication sequence: a publication committed, its file about to be rewritten) serves the
catalog's document. Every answer also carries a signed freshness
statement (``services.signing.freshness_statement``), re-signed at most every
:data:`FRESHNESS_REFRESH_S` per document so the poll stays cheap.

May import: services.signing, storage.sensors (the published files' layout), the standard library.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from services.signing import freshness_header, freshness_statement, sign_document
from storage.sensors import published_file, published_files


@dataclass(frozen=True)
class ServedDocument:
    """The exact bytes served for a document, their strong ETag, the version they hold and the
    magnetometer it was made for (issue 17; ``default`` when the document names none)."""

    body: bytes
    etag: str
    version: int | None
    sensor_id: str = "default"
    vehicle_id: str | None = None
    #: the publication sequence it carries (issue 25; None for a document without one)
    sequence: int | None = None


#: A freshness statement is signed again after this long [s] (its expiry moves on with it).
FRESHNESS_REFRESH_S = 60.0


class PublishedMismatch(Exception):
    """The published file of a (vehicle, sensor) is not the catalog's published document."""

    code = "published_mismatch"

    def __init__(self, vehicle_id: str, sensor_id: str, file_version, catalog_version):
        super().__init__(f"published_mismatch: the published document file of vehicle {vehicle_id} sensor "
                         f"{sensor_id} holds version {file_version}, but the catalog has "
                         f"{'no version' if catalog_version is None else f'version {catalog_version}'} published: "
                         "not served (run `magcal store check`; opening the store rewrites the file)")
        self.vehicle_id, self.sensor_id = vehicle_id, sensor_id


def serialise(document: dict) -> bytes:
    """The bytes a document is served as (compact JSON, sorted keys, UTF-8)."""
    return json.dumps(document, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False).encode("utf-8")


def served_document(document: dict, key) -> ServedDocument:
    """Sign ``document`` and serialise it; the ETag is a strong hash of those exact bytes."""
    body = serialise(sign_document(document, key))
    etag = '"' + hashlib.sha256(body).hexdigest()[:32] + '"'
    version = document.get("version")
    sensor = document.get("sensor_id")
    publication = document.get("publication") if isinstance(document.get("publication"), dict) else {}
    sequence = publication.get("sequence")
    vehicle = document.get("vehicle_id")
    return ServedDocument(body, etag, version if isinstance(version, int) else None,
                          sensor if isinstance(sensor, str) and sensor else "default",
                          vehicle if isinstance(vehicle, str) else None,
                          sequence if isinstance(sequence, int) else None)


def _sequence(document) -> int:
    """A document's publication sequence (0 when it has none)."""
    publication = document.get("publication") if isinstance(document, dict) else None
    seq = publication.get("sequence") if isinstance(publication, dict) else None
    return seq if isinstance(seq, int) and not isinstance(seq, bool) else 0


def _stat_key(path: Path):
    st = os.stat(path)
    return (st.st_mtime_ns, st.st_size, st.st_ino)


class SensorRequired(Exception):
    """The vehicle has published documents for several magnetometers and none was named."""

    def __init__(self, sensors):
        super().__init__(", ".join(sorted(sensors)))
        self.sensors = sorted(sensors)


class PublishedDocumentCache:
    """The published document files (``published/<vehicle>.json`` for the unnamed sensor,
    ``published/<vehicle>/<sensor>.json``, :func:`storage.sensors.published_file`) → signed
    bytes + ETag, keyed by (vehicle, sensor), rebuilt when the file changes.

    ``get`` with a sensor does one ``os.stat``; without, it also lists the vehicle's sensor
    folder (one failed ``scandir`` for a vehicle with the unnamed sensor only). Signing and
    hashing happen once per published file version. Thread-safe enough for the threadpool:
    entries are replaced whole, never mutated.
    """

    def __init__(self, published_dir: Path, key, max_entries: int = 100_000, *, catalog_document=None,
                 freshness_ttl_s: float = 86_400.0, on_fresh=None):
        self._dir = Path(published_dir)
        self._key = key
        self._max = max_entries
        self._entries: dict[tuple[str, str], tuple[tuple, ServedDocument | PublishedMismatch]] = {}
        # (vehicle, sensor) -> the catalog's published document or None; None: no check (tests of the cache alone)
        self._catalog_document = catalog_document
        self._ttl_s = float(freshness_ttl_s)
        self._on_fresh = on_fresh
        self._fresh: dict[tuple[str, str], tuple[int | None, float, str]] = {}

    def freshness(self, served: ServedDocument) -> str:
        """The ``Magcal-Freshness`` header for ``served``: a signed statement that its publication
        sequence is the one in service, valid :attr:`freshness_ttl_s`; re-signed at most every
        :data:`FRESHNESS_REFRESH_S` (``on_fresh(vehicle, sensor, sequence, expires_at)`` is told
        each new one: the server records when each vehicle last got one)."""
        key = (served.vehicle_id, served.sensor_id)
        hit = self._fresh.get(key)
        now = time.monotonic()
        if hit is not None and hit[0] == served.sequence and now - hit[1] < min(FRESHNESS_REFRESH_S, self._ttl_s / 10):
            return hit[2]
        statement = freshness_statement(served.vehicle_id, served.sensor_id, served.sequence, served.version,
                                        self._key, ttl_s=self._ttl_s)
        header = freshness_header(statement)
        self._fresh[key] = (served.sequence, now, header)
        if self._on_fresh is not None:
            self._on_fresh(served.vehicle_id, served.sensor_id, served.sequence, statement["expires_at"])
        return header

    def get(self, vehicle_id: str, sensor_id: str | None = None) -> ServedDocument | None:
        """The served document of a vehicle (id already checked) for ``sensor_id`` (checked), or
        None if it has none. Without ``sensor_id``: the vehicle's one published document;
        :class:`SensorRequired` when several sensors have one."""
        if sensor_id is None:
            found = published_files(self._dir, vehicle_id)
            if len(found) > 1:
                raise SensorRequired(found)
            if not found:
                return None
            sensor_id = next(iter(found))
        path = published_file(self._dir, vehicle_id, sensor_id)
        cache_key = (vehicle_id, sensor_id)
        try:
            key = _stat_key(path)
        except FileNotFoundError:
            self._entries.pop(cache_key, None)
            return None
        hit = self._entries.get(cache_key)
        if hit is not None and hit[0] == key:
            if isinstance(hit[1], PublishedMismatch):
                raise hit[1]
            return hit[1]
        try:
            # Keep the stat taken before the read: if the file is replaced meanwhile, the next
            # request's stat differs and reloads (never the reverse: new key on old bytes).
            data = path.read_bytes()
        except FileNotFoundError:
            return None
        entry = self._checked(vehicle_id, sensor_id, json.loads(data))
        if len(self._entries) >= self._max:
            self._entries.clear()
        self._entries[cache_key] = (key, entry)
        if isinstance(entry, PublishedMismatch):
            raise entry
        return entry

    def prime(self, published) -> int:
        """Fill the cache from the catalog's ``published`` documents ((vehicle, sensor, document),
        all read in one query at start), each checked against its file, so the polls that follow
        read no catalog until a publication changes a file. Returns the entries made."""
        truth = {(vehicle, sensor): doc for vehicle, sensor, doc in published}
        for (vehicle_id, sensor_id), doc in truth.items():
            path = published_file(self._dir, vehicle_id, sensor_id)
            try:
                key = _stat_key(path)
                held = json.loads(path.read_bytes())
            except (FileNotFoundError, ValueError):
                continue  # served (or refused) on its first poll, as without priming
            self._entries[(vehicle_id, sensor_id)] = (key, self._checked(vehicle_id, sensor_id, held, doc))
        return len(truth)

    def _checked(self, vehicle_id: str, sensor_id: str, held, truth=None) -> ServedDocument | PublishedMismatch:
        """The signed catalog document, if the file holds exactly it; else the mismatch."""
        if self._catalog_document is None:
            return served_document(held, self._key)
        if truth is None:
            truth = self._catalog_document(vehicle_id, sensor_id)
        if truth is not None and held != truth and _sequence(held) < _sequence(truth):
            # The file is behind the catalog (a publication committed, its file not yet
            # rewritten): the catalog's document is the truth; the file's rewrite reloads it.
            return served_document(truth, self._key)
        if truth is None or held != truth:
            file_version = held.get("version") if isinstance(held, dict) else "unreadable"
            return PublishedMismatch(vehicle_id, sensor_id, file_version, None if truth is None else truth.get("version"))
        return served_document(truth, self._key)


class TokenSnapshotCache:
    """``auth/tokens.json`` in memory, reloaded when its stat key changes (so revocation bites
    at the next request)."""

    def __init__(self, path: Path):
        self._path = Path(path)
        self._key = None
        self._tokens: dict[str, dict] = {}
        self._lock = threading.Lock()

    def tokens(self) -> dict[str, dict]:
        try:
            key = _stat_key(self._path)
        except FileNotFoundError:
            return {}
        if key != self._key:
            with self._lock:
                if key != self._key:
                    try:
                        data = json.loads(self._path.read_bytes())
                    except FileNotFoundError:
                        return {}
                    self._tokens = {h: dict(v, sha256=h) for h, v in (data.get("tokens") or {}).items()}
                    self._key = key
        return self._tokens


__all__ = ["FRESHNESS_REFRESH_S", "PublishedMismatch", "SensorRequired", "ServedDocument", "serialise", "served_document", "PublishedDocumentCache", "TokenSnapshotCache"]
