"""``magcal coefficients``, ``history`` and ``fleet``: what the store says about a vehicle's
coefficients, its history and the fleet's state, read only (nothing is created).

A document is always checked against the magnetometer it was made for
(:func:`check_document_sensor`, issue 17): ``--sensor ID`` never gets another sensor's coefficients.

May import: storage, services.cli (common, exits, output, text), the standard library.
"""

from __future__ import annotations

import json

from services.cli import common as cli_common
from services.cli.exits import EXIT_OK, PreconditionError
from services.cli.output import table
from services.cli.text import FLEET_COLUMNS, fleet_rows, history_rows
from storage.errors import NotFoundError
from storage.sensors import check_sensor_id, document_sensor_id


def published_or_named_document(store, vehicle_id: str, version: int | None, sensor: str | None = None) -> dict:
    """The version asked for, else the published one of ``sensor`` (else of the vehicle's one
    published sensor). A sensor without one gets another sensor's, which the caller's
    check_document_sensor refuses, naming the sensor it was made for."""
    cli_common.known_vehicle(store, vehicle_id)
    if version is not None:
        return store.versions.get(vehicle_id, version)
    if sensor is not None:
        check_sensor_id(sensor)
    doc = store.versions.latest_published(vehicle_id, sensor)
    if doc is None and sensor is not None:
        others = store.versions.published_sensors(vehicle_id)
        doc = store.versions.latest_published(vehicle_id, others[0]) if others else None
    if doc is None:
        raise NotFoundError(f"vehicle {vehicle_id} has no published coefficients (see `magcal history --vehicle "
                            f"{vehicle_id}`)")
    return doc


def check_document_sensor(document: dict, sensor: str | None) -> None:
    """Refuse a document made for another magnetometer than ``sensor`` (None: not checked)."""
    if sensor is None:
        return
    check_sensor_id(sensor)
    made_for = document_sensor_id(document)
    if made_for != sensor:
        raise PreconditionError(f"version {document.get('version')} of {document.get('vehicle_id')} was made for "
                                f"magnetometer {made_for}, not {sensor}: its coefficients are not applied to another "
                                "sensor; calibrate that sensor (ingest its trials with --sensor)")


def cmd_coefficients(args, out) -> int:
    doc = published_or_named_document(cli_common.existing_store(args), args.vehicle, args.version, args.sensor)
    check_document_sensor(doc, args.sensor)
    out.result(doc, json.dumps(doc, indent=1))
    return EXIT_OK


def cmd_history(args, out) -> int:
    store = cli_common.existing_store(args)
    cli_common.known_vehicle(store, args.vehicle)
    events = store.history(args.vehicle, since=args.since, until=args.until, sensor_id=args.sensor)
    versions = store.versions.list(args.vehicle, sensor_id=args.sensor)
    if args.json:
        out.result({"vehicle_id": args.vehicle, "events": events,
                    "versions": [{k: v[k] for k in ("version", "sensor_id", "status", "created_at", "run_id",
                                                    "reasons")} for v in versions]})
        return EXIT_OK
    of = args.vehicle if args.sensor is None else f"{args.vehicle}, magnetometer {args.sensor}"
    text = [f"History of {of}:", table(history_rows(events), ["at", "event", "version", "sensor", "status", "run_id",
                                                                "trial_id", "detail"], cut=False)]
    out.result(None, "\n".join(text))
    return EXIT_OK


def cmd_fleet(args, out) -> int:
    summary = cli_common.existing_store(args).fleet_summary()
    out.result(summary, table(fleet_rows(summary), list(FLEET_COLUMNS.values()), cut=False))
    return EXIT_OK


__all__ = ["published_or_named_document", "check_document_sensor", "cmd_coefficients", "cmd_history", "cmd_fleet"]
