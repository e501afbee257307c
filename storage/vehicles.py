"""The ``vehicles`` table: a vehicle exists once anything of it is stored (issue 14 item 6: the one
helper every repository that stores something of a vehicle calls).

May import: storage.rows, the standard library.
"""

from __future__ import annotations

from storage.rows import utc_now


def ensure_vehicle(con, vehicle_id: str) -> None:
    """Insert the vehicle's row if it has none (inside the caller's transaction)."""
    con.execute("INSERT INTO vehicles VALUES (?, ?) ON CONFLICT DO NOTHING", [vehicle_id, utc_now()])


__all__ = ["ensure_vehicle"]
