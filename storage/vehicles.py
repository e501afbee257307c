"""The vehicles table: the one row every other resource of a vehicle hangs on.

A vehicle exists once its first trial, run, version or drift check is stored; the
repositories (:mod:`storage.repositories`) call :func:`ensure_vehicle` inside their own
transaction rather than each other.

May import: storage.rows, the standard library.
"""

from __future__ import annotations

from storage.rows import fetch_dicts, iso_utc, utc_now


def ensure_vehicle(con, vehicle_id: str) -> None:
    """Add the vehicle's row if it is not there yet (call inside the writer's transaction)."""
    con.execute("INSERT INTO vehicles VALUES (?, ?) ON CONFLICT DO NOTHING", [vehicle_id, utc_now()])


def vehicle_rows(con) -> list[dict]:
    """Every vehicle, ``{"vehicle_id", "created_at"}`` (ISO UTC), by id."""
    rows = fetch_dicts(con.execute("SELECT vehicle_id, created_at FROM vehicles ORDER BY vehicle_id"))
    return [{"vehicle_id": r["vehicle_id"], "created_at": iso_utc(r["created_at"])} for r in rows]


__all__ = ["ensure_vehicle", "vehicle_rows"]
