"""``magcal publish``, ``reject``, ``rollback``, ``trials``, ``runs`` and ``min-level``: the fleet
engineer's decisions on versions and the catalog's listings (issue 15 item 9, issue 17).

- ``publish`` / ``reject`` / ``rollback`` call the same store methods as the API's publish, reject and roll-back
  routes (:meth:`storage.repositories.versions.VersionRepository.publish`, :meth:`~storage.repositories.versions.VersionRepository.rollback`), so they are
  audited the same way: one transaction, the actor (here ``<user>@<host> (cli)``) and the reason
  in the audit log, the published document file rewritten (a running API serves it at once).
- ``trials`` / ``runs`` list the catalog, newest first, as a table or ``--json``.
- ``min-level --vehicle V [--set LEVEL --reason TEXT]`` shows or sets the lowest level the
  automatic processing produces for the vehicle (``swing``, the whole method, by default).

May import: storage, services.cli (common, exits, output), the standard library.
"""

from __future__ import annotations

from services.cli.common import cli_actor, existing_store
from services.cli.exits import EXIT_OK, PreconditionError
from services.cli.output import table
from storage.sensors import document_sensor_id
from storage.vehicles import known_vehicle


# --------------------------------------------------------------------------------------------
# publish, rollback


def _status_line(doc: dict, action: str, previous: int | None, reason: str) -> str:
    was = f" (was v{previous})" if previous is not None else ""
    return f"{doc['vehicle_id']} version {doc['version']} is now published{was} — {action}, audited: {reason}"


def _published_version(store, vehicle_id: str, sensor_id: str | None = None) -> int | None:
    """The published version of the vehicle's sensor (of its one published sensor when None)."""
    doc = store.versions.latest_published(vehicle_id, sensor_id)
    return None if doc is None else int(doc["version"])


def _sensor_of_version(store, vehicle_id: str, version: int) -> str:
    return document_sensor_id(store.versions.get(vehicle_id, version))


def cmd_publish(args, out) -> int:
    store = existing_store(args)
    vehicle_id = known_vehicle(store, args.vehicle)
    previous = _published_version(store, vehicle_id, _sensor_of_version(store, vehicle_id, args.version))
    doc = store.versions.publish(vehicle_id, args.version, actor=cli_actor(), reason=args.reason)
    out.result(doc, _status_line(doc, "publish_reviewed", previous, args.reason.strip()))
    return EXIT_OK


def cmd_reject(args, out) -> int:
    store = existing_store(args)
    vehicle_id = known_vehicle(store, args.vehicle)
    doc = store.versions.reject(vehicle_id, args.version, actor=cli_actor(), reason=args.reason)
    published = _published_version(store, vehicle_id, _sensor_of_version(store, vehicle_id, args.version))
    kept = f"v{published} stays published" if published is not None else "nothing is published"
    out.result(doc, f"{vehicle_id} version {doc['version']} is now rejected ({kept}) — reject, audited: "
                    f"{args.reason.strip()}")
    return EXIT_OK


def rollback_target(store, vehicle_id: str, sensor_id: str | None = None) -> int:
    """The version a plain roll-back returns to: the newest superseded version of the sensor
    (the vehicle's one published sensor when None) older than its published one (the one
    published before it). LookupError when there is none."""
    current = _published_version(store, vehicle_id, sensor_id)
    if sensor_id is None and current is not None:
        sensor_id = _sensor_of_version(store, vehicle_id, current)
    superseded = [v["version"] for v in store.versions.list(vehicle_id, sensor_id=sensor_id)
                  if v["status"] == "superseded" and (current is None or v["version"] < current)]
    if not superseded:
        raise LookupError(f"vehicle {vehicle_id} has no earlier published version to roll back to"
                          + (f" (v{current} is published)" if current is not None else ""))
    return max(superseded)


def cmd_rollback(args, out) -> int:
    store = existing_store(args)
    vehicle_id = known_vehicle(store, args.vehicle)
    sensor = args.sensor if args.to_version is None else _sensor_of_version(store, vehicle_id, args.to_version)
    previous = _published_version(store, vehicle_id, sensor)
    target = args.to_version if args.to_version is not None else rollback_target(store, vehicle_id, sensor)
    doc = store.versions.rollback(vehicle_id, target, actor=cli_actor(), reason=args.reason)
    # what the store audited: a move forward, past the published version, is a publish (issue 27)
    action = store.versions.audit_log(vehicle_id)[-1]["action"]
    out.result(doc, _status_line(doc, action, previous, args.reason.strip()))
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# trials, runs


def _footer(shown: int, total: int) -> str:
    return "" if shown >= total else f"\n(showing the newest {shown} of {total}; --limit N for more)"


def cmd_trials(args, out) -> int:
    store = existing_store(args)
    vehicle_id = None if args.vehicle is None else known_vehicle(store, args.vehicle)
    records, total = store.trials.list(vehicle_id, kind=args.kind, since=args.since, until=args.until,
                                       limit=args.limit)
    rows = [r.to_dict() for r in records]
    if args.ids:
        out.result(None, "\n".join(r["trial_id"] for r in rows))
        return EXIT_OK
    if args.json:
        out.result({"data": rows, "count": total})
        return EXIT_OK
    out.result(None, table(rows, ["trial_id", "vehicle_id", "kind", "start_time", "n_rows", "units",
                                  "source_name"]) + _footer(len(rows), total))
    return EXIT_OK


def _run_row(run: dict) -> dict:
    metrics = run.get("metrics") or {}
    validation = metrics.get("validation") if isinstance(metrics.get("validation"), dict) else {}
    rms = validation.get("heading_rms_deg", metrics.get("validation_heading_rms_deg"))
    return {"run_id": run["run_id"], "vehicle_id": run["vehicle_id"], "status": run["status"],
            "version": run["version"], "created_at": run["created_at"], "finished_at": run["finished_at"],
            "heading_rms_deg": None if rms is None else round(float(rms), 3),
            "error": run.get("error")}


def cmd_runs(args, out) -> int:
    store = existing_store(args)
    vehicle_id = None if args.vehicle is None else known_vehicle(store, args.vehicle)
    runs, total = store.runs.list(vehicle_id, since=args.since, until=args.until, status=args.status,
                                  limit=args.limit)
    if args.ids:
        out.result(None, "\n".join(r["run_id"] for r in runs))
        return EXIT_OK
    if args.json:
        out.result({"data": runs, "count": total})
        return EXIT_OK
    rows = [_run_row(r) for r in runs]
    out.result(None, table(rows, ["run_id", "vehicle_id", "status", "version", "created_at", "heading_rms_deg",
                                  "error"]) + _footer(len(rows), total))
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# min-level


def cmd_min_level(args, out) -> int:
    store = existing_store(args)
    vehicle_id = known_vehicle(store, args.vehicle)
    if args.set is None:
        setting = store.versions.min_level(vehicle_id)
    else:
        if not args.reason or not args.reason.strip():
            raise PreconditionError("--set needs --reason TEXT (why this vehicle is calibrated at a lower level)")
        setting = store.versions.set_min_level(vehicle_id, args.set, actor=cli_actor(), reason=args.reason)
    by = f" (set by {setting['set_by']} at {setting['set_at']}: {setting['reason']})" if setting["set_by"] else \
        " (the default: the whole method)"
    out.result(setting, f"{vehicle_id}: automatic processing calibrates at level {setting['min_level']} or above{by}")
    return EXIT_OK


__all__ = ["cmd_publish", "cmd_reject", "cmd_rollback", "cmd_trials", "cmd_runs", "cmd_min_level", "rollback_target",
           "known_vehicle"]
