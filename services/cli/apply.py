"""``magcal apply --vehicle V FILE -o OUT``: a log with calibrated field and heading columns
(:func:`fleet.apply.apply_to_file`), from the published document or ``--version N``, never
another magnetometer's (issue 17), its readings in the units the vehicle's trials were stored in
(issue 24).

May import: fleet.apply, services.cli (common, exits, records), the standard library.
"""

from __future__ import annotations

from pathlib import Path

from fleet.apply import ADDED_COLUMNS, apply_to_file, log_units
from services.cli import common as cli_common
from services.cli.exits import EXIT_OK
from services.cli.records import check_document_sensor, published_or_named_document


def cmd_apply(args, out) -> int:
    store = cli_common.existing_store(args)
    doc = published_or_named_document(store, args.vehicle, args.version, args.sensor)
    check_document_sensor(doc, args.sensor)  # issue 17: never another magnetometer's coefficients
    if args.version is not None and doc.get("status") != "published":
        out.note(f"version {doc['version']} is {doc['status']}, not the published one")
    units = log_units(store, doc, args.file, args.units)  # issue 24: a log is in its trials' units, not nT
    out.status(f"applying version {doc['version']} of {args.vehicle} to {args.file}"
               + ("" if units is None else f" (readings in {units})"))
    rows = apply_to_file(doc, args.file, args.output, raw_units=units, compass=args.compass)
    out.result({"output": str(Path(args.output).absolute()), "rows": rows, "version": doc["version"],
                "columns_added": list(ADDED_COLUMNS)},
               f"wrote {args.output}: {rows} rows with {', '.join(ADDED_COLUMNS)} (version {doc['version']})")
    return EXIT_OK


__all__ = ["cmd_apply"]
