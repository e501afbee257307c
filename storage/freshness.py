"""When each vehicle last got a fresh statement from the API (issue 25: the fleet shows vehicles
not fresh).

``<home>/freshness/<vehicle>/<sensor>.json``: ``{"sequence", "issued_at", "expires_at"}`` of the
last freshness statement an API server signed for that (vehicle, sensor)'s poll (written at most
once a minute per process: services.cache). A vehicle whose last statement has expired, or was
for an older publication sequence than the one in service, is *not fresh*: it has not heard from
the server since (no link, or something in the path freezes it) and steers on what it has.

May import: storage.paths, storage.sensors, the standard library.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import secrets
from pathlib import Path

from storage.paths import check_vehicle_id
from storage.sensors import check_sensor_id

FOLDER = "freshness"


def freshness_path(home: Path, vehicle_id: str, sensor_id: str) -> Path:
    return Path(home) / FOLDER / check_vehicle_id(vehicle_id) / f"{check_sensor_id(sensor_id)}.json"


def record_fresh(home: Path, vehicle_id: str, sensor_id: str, sequence: int | None, issued_at: str,
                 expires_at: str) -> None:
    """Record the statement just signed (replace atomically: readers see the old record or the new)."""
    path = freshness_path(home, vehicle_id, sensor_id)
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    tmp.write_text(json.dumps({"sequence": sequence, "issued_at": issued_at, "expires_at": expires_at}))
    os.replace(tmp, path)


def read_fresh(home: Path, vehicle_id: str, sensor_id: str) -> dict | None:
    """The last recorded statement of (vehicle, sensor), or None (never polled, or unreadable)."""
    try:
        record = json.loads(freshness_path(home, vehicle_id, sensor_id).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def is_fresh(record: dict | None, sequence: int | None, now: _dt.datetime) -> bool:
    """Whether a vehicle holding ``record`` is fresh at ``now`` (UTC) for the publication
    ``sequence`` in service: its statement has not expired and names that sequence."""
    try:
        expires = _dt.datetime.strptime(record["expires_at"], "%Y-%m-%dT%H:%M:%SZ")
    except (TypeError, KeyError, ValueError):
        return False
    return expires.replace(tzinfo=_dt.timezone.utc) > _aware(now) and record.get("sequence") == sequence


def _aware(at: _dt.datetime) -> _dt.datetime:
    # The catalog's times are naive UTC.
    return at if at.tzinfo is not None else at.replace(tzinfo=_dt.timezone.utc)


def fleet_freshness(home: Path, row: dict, now: _dt.datetime) -> dict:
    """The fleet summary's freshness fields of a (vehicle, sensor) row with its
    ``current_publication_seq``: ``publication_seq``, ``fresh_until`` (the last statement's
    expiry, None if never polled) and ``fresh`` (None without a published version)."""
    seq = row.get("current_publication_seq")
    if row.get("current_version") is None:
        return {"publication_seq": None, "fresh_until": None, "fresh": None}
    record = read_fresh(home, row["vehicle_id"], row["sensor_id"])
    return {"publication_seq": seq, "fresh_until": None if record is None else record.get("expires_at"),
            "fresh": is_fresh(record, seq, now)}


__all__ = ["freshness_path", "record_fresh", "read_fresh", "is_fresh", "fleet_freshness"]
