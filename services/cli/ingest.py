"""``magcal ingest FILE --vehicle V --kind KIND``: check and store a trial log (CSV, Parquet,
ArduPilot .BIN/.tlog), one trial per compass of an ArduPilot log (issue 17), each window
(``--since``/``--until``) or proposed segment (``--segments``) its own trial (issue 24).

``--process`` then processes the stored trial as a landed log would be (calibrate, or a drift
check): its preconditions (the units of the set it completes agree) are checked first, then the
processing flows are imported (:func:`services.cli.prefect_setup.load_flows`).

May import: storage, services.cli (common, exits, segments, text, prefect_setup), the standard
library; the processing flows through :func:`services.cli.prefect_setup.load_flows`.
"""

from __future__ import annotations

from pathlib import Path

from services.cli import common as cli_common
from services.cli import segments as cli_segments
from services.cli.exits import EXIT_OK, EXIT_REJECTED, PreconditionError
from services.cli.prefect_setup import load_flows
from services.cli.text import processing_summary_text
from storage.errors import NotFoundError, UnitsMismatchError
from storage.formats import detect_format, ingest_every_compass, ingest_path
from storage.log_checks import noted_warnings
from storage.log_options import log_options
from storage.paths import check_vehicle_id
from storage.sensors import latest_set_of_trial
from storage.units import parse_units


def cmd_ingest(args, out) -> int:
    path = Path(args.file)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    check_vehicle_id(args.vehicle)
    if args.units is not None:  # a mistyped unit is refused before anything is created
        parse_units(args.units)
    options = log_options(args.site, args.start, args.since, args.until)  # issue 24
    if args.segments or args.kind is None:
        return cli_segments.ingest_segments(args, out, options)
    store = cli_common.writable_store(args, out)
    new_vehicle = cli_common.vehicle_to_write(store, args.vehicle, new_vehicle=args.new_vehicle)
    out.status(f"ingesting {path} as {args.kind} of {args.vehicle}")
    others = []
    if args.compass is None and args.sensor is None and detect_format(path, path.name) != "table":
        # issue 17: one trial per compass
        records = ingest_every_compass(store, path, vehicle_id=args.vehicle, kind=args.kind, units=args.units,
                                       source_name=path.name, options=options)
        record, others = records[0].to_dict(), [r.to_dict() for r in records[1:]]
    else:
        record = ingest_path(store, path, vehicle_id=args.vehicle, kind=args.kind, units=args.units,
                             compass=args.compass, source_name=path.name, sensor=args.sensor,
                             options=options).to_dict()
    if new_vehicle:
        out.note(new_vehicle)
    for entry in (record, *others):
        for message in noted_warnings(entry["metadata"]) if entry["created"] else ():
            out.note(f"{entry['source_name']}: {message}")
    result = {"trial": record}
    if others:
        result["other_compasses"] = others
        for other in others:
            out.note(f"compass {other['metadata'].get('compass_instance')} (sensor {other['metadata'].get('sensor_id')}) "
                     f"of the same log: trial {other['trial_id']}"
                     + ("" if other["created"] else " (was already stored)"))
    failed = False
    if args.process:
        if not others:  # several compasses: each one's refusal is its own outcome, the others go on
            _processing_preconditions(store, record)
        processing = load_flows("pipelines.flows", out, args.home_path)
        if not others:
            result["processing"] = processing.process_trial(record["trial_id"], home=args.home)
        else:  # issue 17: every compass's trial, each on its own sensor's set; one failing stops no other
            done = processing.process_each_compass([record["trial_id"], *(o["trial_id"] for o in others)], home=args.home)
            for entry, outcome in zip([result, *result["other_compasses"]], done):
                entry.update({k: v for k, v in outcome.items() if k in ("processing", "processing_error")})
            failed = any("processing_error" in outcome for outcome in done)
    text = (f"trial {record['trial_id']} ({record['kind']}, {record['n_rows']} rows, "
            f"{record['start_time']} – {record['end_time']}) " + ("stored" if record["created"] else "was already stored"))
    if args.process:
        text += "\n" + _processing_line(result)
        for other in result.get("other_compasses") or []:
            text += (f"\ncompass {other['metadata'].get('compass_instance')} (sensor "
                     f"{other['metadata'].get('sensor_id')}, trial {other['trial_id']}): " + _processing_line(other))
    out.result(result, text)
    return EXIT_REJECTED if failed else EXIT_OK


def _processing_line(entry: dict) -> str:
    """What the processing of one trial did, or why it failed (a compass of a several-compass log)."""
    if "processing_error" in entry:
        return f"processing failed: {entry['processing_error']}"
    return processing_summary_text(entry["processing"])


def _processing_preconditions(store, record: dict) -> None:
    """What ``ingest --process`` can refuse before Prefect starts: a calibration set the new
    trial completes must pass the calibration's preconditions (its units agree). The trial is
    stored by then; the refusal says so."""
    if record["kind"] == "mission":
        return
    try:  # the set processing calibrates: this trial's sensor's (issue 17)
        trials = latest_set_of_trial(store, store.trials.get(record["trial_id"]))
    except NotFoundError:  # not complete yet: processing will say it waits
        return
    try:
        cli_common.check_trial_units(store, trials)
    except UnitsMismatchError as e:
        raise PreconditionError(f"trial {record['trial_id']} is stored but not processed: {e}") from e


__all__ = ["cmd_ingest"]
