"""Remove a vehicle created by mistake (``magcal vehicle remove``, issue 27): its trials, runs,
unpublished versions and drift checks, audited.

A vehicle in service is never removed: while any of its versions is published (or a run of it
is running, or an API token of it is active) the removal is refused in one line and nothing
changes. Otherwise, in one catalog transaction, every row of the vehicle goes — trials, runs
with their steps, passes and gates, its (rejected or candidate) versions and their comparisons,
drift checks, its minimum level, the vehicle itself — and the audit log gains one
``remove_vehicle`` entry (who and why; its version is 0, no version: versions start at 1). The
audit of the vehicle stays in the catalog and in ``versions/<id>/audit.json``, so its id keeps
its story.

Files follow the store's rule (:mod:`storage.discard`): rows first, then files, so a process
killed in between leaves files without rows (a copy of data, which ``magcal store check`` names),
never a row without its data. The version records go (``store repair`` must not bring the
versions back), then each trial's file (:meth:`storage.trial_files.TrialFiles.delete`: its
folder, or its object).

May import: storage, the standard library.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from storage.catalog import transaction
from storage.errors import ConflictError, StoreError
from storage.paths import check_vehicle_id
from storage.rows import utc_now
from storage.sensors import DEFAULT_SENSOR
from storage.vehicles import unknown_vehicle_error, vehicle_rows

#: The audit action of a removal, and the version its entry carries (none: versions start at 1).
REMOVE_ACTION = "remove_vehicle"
NO_VERSION = 0

#: Tables whose rows of a vehicle go with it (``vehicle_id`` column), children before parents.
_VEHICLE_TABLES = ("trials", "version_comparisons", "coefficient_versions", "drift_checks", "vehicle_levels",
                   "calibration_runs", "vehicles")
#: Tables of a run's parts (``run_id`` column).
_RUN_TABLES = ("run_steps", "backstep_passes", "gate_results")


@dataclass(frozen=True)
class VehicleRemoval:
    """What a removal took away (counts of rows), by whom and why."""

    vehicle_id: str
    trials: int
    runs: int
    versions: int
    drift_checks: int
    actor: str
    reason: str

    def to_dict(self) -> dict:
        return asdict(self)

    def line(self) -> str:
        return (f"vehicle {self.vehicle_id} removed: {self.trials} trial(s), {self.runs} run(s), {self.versions} "
                f"unpublished version(s), {self.drift_checks} drift check(s) — {REMOVE_ACTION}, audited: {self.reason}")


def _count(con, table: str, vehicle_id: str) -> int:
    return con.execute(f"SELECT count(*) FROM {table} WHERE vehicle_id = ?", [vehicle_id]).fetchone()[0]


def _refusal(con, vehicle_id: str) -> str | None:
    """Why ``vehicle_id`` may not be removed, or None."""
    published = [f"v{v}" + ("" if s == "default" else f" (sensor {s})") for v, s in con.execute(
        "SELECT version, sensor_id FROM coefficient_versions WHERE vehicle_id = ? AND status = 'published' "
        "ORDER BY version", [vehicle_id]).fetchall()]
    if published:
        return (f"vehicle {vehicle_id} has published coefficients ({', '.join(published)}): a vehicle in service "
                "is not removed")
    running = [r[0] for r in con.execute("SELECT run_id FROM calibration_runs WHERE vehicle_id = ? AND "
                                         "status = 'running' ORDER BY run_id", [vehicle_id]).fetchall()]
    if running:
        return f"vehicle {vehicle_id} has a calibration running ({', '.join(running)}); remove it once that ended"
    tokens = [r[0] for r in con.execute("SELECT token_id FROM tokens WHERE vehicle_id = ? AND revoked_at IS NULL "
                                        "ORDER BY token_id", [vehicle_id]).fetchall()]
    if tokens:
        return (f"vehicle {vehicle_id} has active API token(s) {', '.join(tokens)}; revoke them first "
                "(magcal token revoke ID)")
    return None


def remove_vehicle(store, vehicle_id: str, *, actor: str, reason: str) -> VehicleRemoval:
    """Remove ``vehicle_id`` and everything stored of it (see the module docstring).

    Raises UnknownVehicleError (a NotFoundError) for an unknown vehicle, ConflictError while it is in service (a
    published version, a running calibration, an active token), StoreError without an actor
    or a reason; nothing changes then.
    """
    check_vehicle_id(vehicle_id)
    for name, value in (("actor", actor), ("reason", reason)):
        if not isinstance(value, str) or not value.strip():
            raise StoreError(f"removing a vehicle needs the {name}, got {value!r}")
    with store._catalog.exclusive() as con:
        if _count(con, "vehicles", vehicle_id) == 0:
            raise unknown_vehicle_error(vehicle_id, [v["vehicle_id"] for v in vehicle_rows(con)], store.home)
        refusal = _refusal(con, vehicle_id)
        if refusal is not None:
            raise ConflictError(refusal)
        data_paths = [r[0] for r in con.execute("SELECT data_path FROM trials WHERE vehicle_id = ?",
                                                [vehicle_id]).fetchall()]
        versions = [r[0] for r in con.execute("SELECT version FROM coefficient_versions WHERE vehicle_id = ?",
                                              [vehicle_id]).fetchall()]
        removal = VehicleRemoval(vehicle_id, len(data_paths), _count(con, "calibration_runs", vehicle_id),
                                 len(versions), _count(con, "drift_checks", vehicle_id), actor.strip(), reason.strip())
        with transaction(con):
            for table in _RUN_TABLES:
                con.execute(f"DELETE FROM {table} WHERE run_id IN (SELECT run_id FROM calibration_runs "
                            "WHERE vehicle_id = ?)", [vehicle_id])
            for table in _VEHICLE_TABLES:
                con.execute(f"DELETE FROM {table} WHERE vehicle_id = ?", [vehicle_id])
            store.versions._audit(con, utc_now(), removal.actor, REMOVE_ACTION, vehicle_id, NO_VERSION, None,
                                  removal.reason, DEFAULT_SENSOR)
        store.versions.write_audit_record(con, vehicle_id)
        for version in versions:
            store.versions.record_path(vehicle_id, version).unlink(missing_ok=True)
        for data_path in data_paths:
            store.trials.files.delete(data_path)
    return removal


__all__ = ["VehicleRemoval", "remove_vehicle", "REMOVE_ACTION", "NO_VERSION"]
