"""Candidate versions and champion/challenger comparisons in the catalog (issue 17).

A version that passed its gates but validated worse than the version in service (the champion)
beyond the tolerance is stored with status ``candidate``: never served, shown in the history,
the fleet summary, the reports and the API, until an engineer publishes it
(:meth:`storage.repositories.versions.VersionRepository.publish`, audited ``publish_reviewed``) or rejects it
(:func:`reject_candidate`, audited ``reject``), each with a reason. Every automatic publication
decision that had a champion is recorded in ``version_comparisons`` (migration 010) with both
figures and the data used, whatever the outcome.

The decision itself is made in :mod:`fleet.publication`; this module only stores and reads.

May import: storage, the standard library.
"""

from __future__ import annotations

import json

from storage.errors import ConflictError, StoreError

#: The outcomes a comparison can have.
COMPARISON_OUTCOMES = ("published", "candidate")


def insert_comparison(con, vehicle_id: str, version: int, comparison: dict, at, sensor_id: str = "default") -> None:
    """Record the comparison that decided a new version's status (inside its transaction)."""
    outcome = comparison.get("outcome")
    if outcome not in COMPARISON_OUTCOMES:
        raise StoreError(f"a comparison's outcome must be one of {', '.join(COMPARISON_OUTCOMES)}, got {outcome!r}")
    con.execute("INSERT INTO version_comparisons (vehicle_id, version, champion_version, outcome, tolerance_deg, data, "
                "compared_at, sensor_id) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                [vehicle_id, int(version), int(comparison["champion_version"]), outcome,
                 float(comparison["tolerance_deg"]), json.dumps(comparison, sort_keys=True, default=str), at,
                 sensor_id])


def comparison_rows(con, vehicle_id: str | None = None) -> list[dict]:
    """The comparisons recorded, oldest first (one vehicle's, or every vehicle's)."""
    cursor = con.execute("SELECT vehicle_id, version, sensor_id, champion_version, outcome, tolerance_deg, data, "
                         "compared_at "
                         "FROM version_comparisons WHERE ? IS NULL OR vehicle_id = ? ORDER BY compared_at, version",
                         [vehicle_id, vehicle_id])
    names = [d[0] for d in cursor.description]
    out = []
    for row in cursor.fetchall():
        r = dict(zip(names, row))
        r["data"] = json.loads(r["data"])
        r["compared_at"] = r["compared_at"].isoformat() + "Z"
        out.append(r)
    return out


def candidate_rows(con, vehicle_id: str | None = None) -> list[dict]:
    """The candidate versions awaiting an engineer, per vehicle oldest first, with the comparison
    that made each a candidate: ``{vehicle_id, version, sensor_id, created_at, comparison}``."""
    cursor = con.execute(
        "SELECT v.vehicle_id, v.version, v.sensor_id, v.created_at, c.data FROM coefficient_versions v "
        "LEFT JOIN version_comparisons c USING (vehicle_id, version) "
        "WHERE v.status = 'candidate' AND (? IS NULL OR v.vehicle_id = ?) ORDER BY v.vehicle_id, v.version",
        [vehicle_id, vehicle_id])
    return [{"vehicle_id": v, "version": n, "sensor_id": sensor, "created_at": at.isoformat() + "Z",
             "comparison": None if data is None else json.loads(data)} for v, n, sensor, at, data in cursor.fetchall()]


def check_candidate(row: dict, vehicle_id: str, version: int) -> None:
    """Refuse to reject anything but a candidate, naming what to do instead."""
    if row["status"] != "candidate":
        hint = {"published": "roll back to another version instead",
                "rejected": "it is rejected already",
                "superseded": "it is not in service; nothing to reject"}.get(row["status"], "")
        raise ConflictError(f"version {version} of vehicle {vehicle_id} is {row['status']}, not a candidate; {hint}")


__all__ = ["COMPARISON_OUTCOMES", "insert_comparison", "comparison_rows", "candidate_rows", "check_candidate"]
