"""Per-vehicle minimum calibration level for the automatic processing (issue 17).

``swing`` (the whole method) unless an engineer set another with a reason: a tethered ROV
without GPS gets ``spin``, so its spin tests are calibrated automatically from the spin test
alone. Stored in ``vehicle_levels`` (migration 011).

May import: calibration (levels), storage, the standard library.
"""

from __future__ import annotations

from calibration.levels import FULL_METHOD_LEVEL, check_level

#: The automatic processing's minimum level of a vehicle nobody set one for.
DEFAULT_MIN_LEVEL = FULL_METHOD_LEVEL


def write_min_level(con, vehicle_id: str, level: str, actor: str, reason: str, at) -> None:
    """Set (or replace) the vehicle's minimum level (inside the caller's transaction)."""
    check_level(level)
    # ON CONFLICT … DO UPDATE, not DuckDB's INSERT OR REPLACE: the same SQL runs on PostgreSQL.
    con.execute("INSERT INTO vehicle_levels VALUES (?, ?, ?, ?, ?) ON CONFLICT (vehicle_id) DO UPDATE SET "
                "min_level = excluded.min_level, set_by = excluded.set_by, reason = excluded.reason, "
                "set_at = excluded.set_at", [vehicle_id, level, actor, reason, at])


def read_min_level(con, vehicle_id: str) -> dict:
    """``{vehicle_id, min_level, set_by, reason, set_at}``; the default with None for the rest."""
    row = con.execute("SELECT min_level, set_by, reason, set_at FROM vehicle_levels WHERE vehicle_id = ?",
                      [vehicle_id]).fetchone()
    if row is None:
        return {"vehicle_id": vehicle_id, "min_level": DEFAULT_MIN_LEVEL, "set_by": None, "reason": None,
                "set_at": None}
    return {"vehicle_id": vehicle_id, "min_level": row[0], "set_by": row[1], "reason": row[2],
            "set_at": row[3].isoformat() + "Z"}


__all__ = ["DEFAULT_MIN_LEVEL", "write_min_level", "read_min_level"]
