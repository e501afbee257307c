"""Drift checks: the published coefficients checked on a mission (fleet.drift_check), as stored.

Owns the ``drift_checks`` table. Each check keeps its metrics, its flag and its reasons as
``{code, message, value, limit}`` records (calibration/reasons.py); the ``reason=CODE`` filter
matches codes only.

May import: storage's helper modules, the standard library.
"""

from __future__ import annotations

from pathlib import Path

from storage.catalog import transaction
from storage.paths import check_trial_id, check_vehicle_id
from storage.rows import fetch_dicts, iso_utc, json_text, json_value, reason_records, stored_reasons, utc_now
from storage.vehicles import ensure_vehicle


class DriftRepository:
    """The drift checks of the store at ``home`` (built by :class:`storage.store.Store` as ``store.drift``)."""

    def __init__(self, home: Path, catalog):
        self.home = home
        self._catalog = catalog

    def record(self, vehicle_id: str, trial_id: str, version: int | None, metrics: dict,
               flagged: bool, reasons: list) -> int:
        """Store a drift check; ``reasons`` are Reason objects or records (see :func:`reason_records`)."""
        check_vehicle_id(vehicle_id)
        check_trial_id(trial_id)
        with self._catalog.exclusive() as con, transaction(con):
            ensure_vehicle(con, vehicle_id)
            return con.execute(
                "INSERT INTO drift_checks (vehicle_id, trial_id, version, metrics, flagged, reasons, checked_at) "
                "VALUES (?, ?, ?, ?, ?, ?, ?) RETURNING id",
                [vehicle_id, trial_id, version, json_text(metrics or {}), bool(flagged), json_text(reason_records(reasons)),
                 utc_now()]).fetchone()[0]

    def list(self, vehicle_id: str | None = None, limit: int = 50,
             offset: int = 0, reason: str | None = None) -> tuple[list[dict], int]:
        """Drift checks, newest first; returns (page, total). ``reason``: only checks with a
        reason of that code (``drift_heading_rms``…; ``legacy`` for ones stored before codes)."""
        if vehicle_id is not None:
            check_vehicle_id(vehicle_id)
        ids = None
        with self._catalog.shared() as con:
            if reason is not None:
                ids = [i for i, text in con.execute("SELECT id, reasons FROM drift_checks WHERE ? IS NULL OR "
                                                    "vehicle_id = ?", [vehicle_id, vehicle_id]).fetchall()
                       if any(x["code"] == reason for x in stored_reasons(text))]
            among = "? IS NULL OR list_contains(?, id)"
            total = con.execute(f"SELECT count(*) FROM drift_checks WHERE (? IS NULL OR vehicle_id = ?) AND ({among})",
                                [vehicle_id, vehicle_id, ids, ids]).fetchone()[0]
            rows = fetch_dicts(con.execute(f"SELECT * FROM drift_checks WHERE (? IS NULL OR vehicle_id = ?) AND ({among}) "
                                     "ORDER BY checked_at DESC, id DESC LIMIT ? OFFSET ?",
                                     [vehicle_id, vehicle_id, ids, ids, int(limit), int(offset)]))
        return [dict(r, metrics=json_value(r["metrics"]), reasons=stored_reasons(r["reasons"]),
                     checked_at=iso_utc(r["checked_at"])) for r in rows], int(total)


__all__ = ["DriftRepository"]
