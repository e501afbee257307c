"""In-memory caches of the vehicles' hot path: published documents and the token snapshot.

Both are keyed on the file's ``(st_mtime_ns, st_size)`` so one ``os.stat`` per request tells
whether the file changed (a publish, a roll-back, a revocation). The store rewrites both files
atomically (temporary file + ``os.replace``), so a new file always has a new inode and, in
practice, a new mtime; the inode number is part of the key too, which covers a replace
within the file system's timestamp granularity.

May import: services.signing, storage.sensors (the published files' layout), the standard library.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path

from services.signing import sign_document
from storage.sensors import published_file, published_files


@dataclass(frozen=True)
class ServedDocument:
    """The exact bytes served for a document, their strong ETag, the version they hold and the
    magnetometer it was made for (issue 17; ``default`` when the document names none)."""

    body: bytes
    etag: str
    version: int | None
    sensor_id: str = "default"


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
    return ServedDocument(body, etag, version if isinstance(version, int) else None,
                          sensor if isinstance(sensor, str) and sensor else "default")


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

    def __init__(self, published_dir: Path, key, max_entries: int = 100_000):
        self._dir = Path(published_dir)
        self._key = key
        self._max = max_entries
        self._entries: dict[tuple[str, str], tuple[tuple, ServedDocument]] = {}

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
            return hit[1]
        try:
            # Keep the stat taken before the read: if the file is replaced meanwhile, the next
            # request's stat differs and reloads (never the reverse: new key on old bytes).
            data = path.read_bytes()
        except FileNotFoundError:
            return None
        entry = served_document(json.loads(data), self._key)
        if len(self._entries) >= self._max:
            self._entries.clear()
        self._entries[cache_key] = (key, entry)
        return entry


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


__all__ = ["SensorRequired", "ServedDocument", "serialise", "served_document", "PublishedDocumentCache", "TokenSnapshotCache"]
