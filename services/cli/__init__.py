"""``magcal``: one command line for fleet engineers and for scripts.

Every command takes ``--home DIR`` (default ``$MAGCAL_HOME``, else ``./magcal-data``),
``--json`` (machine output on stdout) and ``-v`` (Prefect's own log lines and every traceback).
Errors are one line on stderr — ``magcal: error: …`` — and exit 2; a rejected calibration exits 1
(see :mod:`services.cli.common` for the exit codes, the store and vehicle rules and the
progress lines). Commands that only read refuse a home without a store and create nothing.

The quick commands (coefficients, history, fleet, apply, report, token, config, ingest) call the
store directly and never import Prefect. The flow commands (calibrate, ingest --process, watch,
demo, worker) run Prefect flows: with no PREFECT_API_URL Prefect starts a temporary local server
in this process first (10-16 s on a small machine); with PREFECT_API_URL set to a running
``prefect server start`` each such command costs ~2-3 s of Prefect and its runs are kept there.

May import: storage, calibration, pipelines, reports and services.server (lazily), the standard library.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

from services import up_commands
from services.cli import calibrate as cli_levels
from services.cli import common as cli_common
from services.cli import help as cli_help
from services.cli import segments as cli_segments
from services.cli import up as cli_up
from services.cli.common import EXIT_OK, EXIT_REJECTED, EXIT_USAGE
from services.cli.calibrate import check_document_sensor
from services.cli.store import add_store_command
from services.cli.vehicle import add_vehicle_command
from services.cli.tokens import create_token

EXIT_ERROR = EXIT_USAGE


# --------------------------------------------------------------------------------------------
# Output helpers


class Out:
    """Where a command writes: JSON or text on stdout; progress and notes on stderr (always),
    status lines of quick commands on a terminal only."""

    def __init__(self, as_json: bool, verbose: bool = False):
        self.as_json = as_json
        self.verbose = verbose
        self.tty = sys.stderr.isatty()

    def result(self, data, text: str | None = None) -> None:
        if self.as_json:
            sys.stdout.write(json.dumps(data, indent=1, default=str, sort_keys=False) + "\n")
        else:
            sys.stdout.write((text if text is not None else json.dumps(data, indent=1, default=str)) + "\n")
        sys.stdout.flush()

    def progress(self, message: str) -> None:
        """A step of a long command (flows, demo): on stderr with or without a terminal."""
        sys.stderr.write(f"magcal: {message}\n")
        sys.stderr.flush()

    def status(self, message: str) -> None:
        """What a quick command is doing, for a person watching: on a terminal only."""
        if self.tty:
            self.progress(message)

    def note(self, message: str) -> None:
        """Always shown (stderr): something the user should know, never mixed with --json output."""
        sys.stderr.write(f"magcal: {message}\n")
        sys.stderr.flush()


def _store(args):
    """The existing store of a command that reads (no store: a one-line refusal, nothing created)."""
    return cli_common.open_existing_store(args.home_path)


def _writable_store(args, out: Out):
    """The store of a command that writes, created (and said so) when missing."""
    return cli_common.open_store_for_writing(args.home_path, note=out.note)


def _table(rows: list[dict], columns: list[str], *, cut: bool = True) -> str:
    if not rows:
        return "(none)"
    text = _short if cut else _cell
    cells = [[("" if r.get(c) is None else text(r.get(c))) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths)).rstrip()]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths)).rstrip() for row in cells]
    return "\n".join(lines)


def _cell(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return "; ".join(_cell(v) for v in value)
    return value if isinstance(value, str) else json.dumps(value, default=str)


def _short(value) -> str:
    text = _cell(value)
    return text if len(text) <= 70 else text[:67] + "..."


def _prepare_prefect(out: Out) -> None:
    """Before a flow command imports Prefect: this machine's defaults, tell the cost; Prefect's
    temporary server, if it is to start, ends with this process even when killed (issue 25)."""
    cli_common.prepare_prefect(out.verbose, note=out.progress)
    if not os.environ.get("PREFECT_API_URL"):
        # Prefect's server module loads only for a flow command that starts the temporary server
        from pipelines.server_guard import guard_temporary_server
        guard_temporary_server()


def _flows_imported(out: Out) -> None:
    """After a flow command imported its flows: Prefect's lines hidden unless -v, ours shown."""
    cli_common.quiet_prefect(out.verbose)


# --------------------------------------------------------------------------------------------
# Commands


def cmd_ingest(args, out: Out) -> int:
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.formats import ingest_path
    from storage.paths import check_vehicle_id
    path = Path(args.file)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    check_vehicle_id(args.vehicle)
    if args.units is not None:  # a mistyped unit is refused before anything is created
        # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
        from storage.units import parse_units
        parse_units(args.units)
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.log_options import log_options
    options = log_options(args.site, args.start, args.since, args.until)  # issue 24
    if args.segments or args.kind is None:
        return cli_segments.ingest_segments(args, out, options, lambda: _writable_store(args, out))
    store = _writable_store(args, out)
    new_vehicle = cli_common.vehicle_to_write(store, args.vehicle, new_vehicle=args.new_vehicle)
    out.status(f"ingesting {path} as {args.kind} of {args.vehicle}")
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.formats import detect_format
    others = []
    if args.compass is None and args.sensor is None and detect_format(path, path.name) != "table":
        from storage.formats import ingest_every_compass  # issue 17: one trial per compass
        records = ingest_every_compass(store, path, vehicle_id=args.vehicle, kind=args.kind, units=args.units,
                                       source_name=path.name, options=options)
        record, others = records[0].to_dict(), [r.to_dict() for r in records[1:]]
    else:
        record = ingest_path(store, path, vehicle_id=args.vehicle, kind=args.kind, units=args.units,
                             compass=args.compass, source_name=path.name, sensor=args.sensor,
                             options=options).to_dict()
    if new_vehicle:
        out.note(new_vehicle)
    from storage.log_checks import noted_warnings  # storage is loaded by now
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
        with cli_common.imports_without_gc():
            _prepare_prefect(out)
            # Prefect loads in ~2 s: only the flow commands import it
            from pipelines.processing import process_each_compass, process_trial
            _flows_imported(out)
        if not others:
            result["processing"] = process_trial(record["trial_id"], home=args.home)
        else:  # issue 17: every compass's trial, each on its own sensor's set; one failing stops no other
            done = process_each_compass([record["trial_id"], *(o["trial_id"] for o in others)], home=args.home)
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
    # cli_text imports calibration (numpy, ~0.3 s): not for --help
    from services.cli.text import processing_summary_text
    if "processing_error" in entry:
        return f"processing failed: {entry['processing_error']}"
    return processing_summary_text(entry["processing"])


def _processing_preconditions(store, record: dict) -> None:
    """What ``ingest --process`` can refuse before Prefect starts: a calibration set the new
    trial completes must pass the calibration's preconditions (its units agree). The trial is
    stored by then; the refusal says so."""
    if record["kind"] == "mission":
        return
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.errors import NotFoundError, UnitsMismatchError
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.sensors import latest_set_of_trial
    try:  # the set processing calibrates: this trial's sensor's (issue 17)
        trials = latest_set_of_trial(store, store.trials.get(record["trial_id"]))
    except NotFoundError:  # not complete yet: processing will say it waits
        return
    try:
        cli_common.check_trial_units(store, trials)
    except UnitsMismatchError as e:
        raise cli_common.PreconditionError(f"trial {record['trial_id']} is stored but not processed: {e}") from e


def cmd_calibrate(args, out: Out) -> int:
    # cli_text imports calibration (numpy, ~0.3 s): not for --help
    from services.cli.text import calibration_summary_text
    with cli_common.imports_without_gc():
        store = _store(args)
        if args.level == "spin":  # issue 17: the spin test alone
            return cli_levels.calibrate_spin(args, out, store, _prepare_prefect, _flows_imported)
        if args.level == "backstep":  # issue 17: without the swinging fit
            return cli_levels.calibrate_backstep(args, out, store, _prepare_prefect, _flows_imported)
        with store.session():  # the preconditions' half-dozen catalog reads on one connection
            trials = cli_levels.full_method_preconditions(store, args)
        _prepare_prefect(out)
        # Prefect loads in ~2 s: only the flow commands import it
        from pipelines.flows import calibrate_vehicle
        _flows_imported(out)
    started = time.perf_counter()
    # The trials the preconditions checked, by id: the flow calibrates exactly those (a trial
    # ingested meanwhile does not slip in) without looking the latest set up again.
    outcome = calibrate_vehicle(args.vehicle, trials["calibration"], trials["out_and_back"], trials.get("validation"),
                                tolerance_nt=args.tolerance_nt, home=args.home)
    out.progress(f"calibration finished in {time.perf_counter() - started:.1f} s")
    doc = dict(outcome["document"], run_id=outcome.get("run_id"))
    if args.json:
        out.result(dict(doc, reasons=outcome["reasons"], reused=outcome["reused"]))
    else:
        out.result(None, calibration_summary_text(outcome, home=args.home))
    return EXIT_OK if outcome["status"] == "published" else EXIT_REJECTED


def _document(store, vehicle_id: str, version: int | None, sensor: str | None = None) -> dict:
    """The version asked for, else the published one of ``sensor`` (else of the vehicle's one
    published sensor). A sensor without one gets another sensor's, which the caller's
    check_document_sensor refuses, naming the sensor it was made for."""
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.errors import NotFoundError
    cli_common.known_vehicle(store, vehicle_id)
    if version is not None:
        return store.versions.get(vehicle_id, version)
    if sensor is not None:
        from storage.sensors import check_sensor_id  # storage loads in ~1.5 s: not for --help or config
        check_sensor_id(sensor)
    doc = store.versions.latest_published(vehicle_id, sensor)
    if doc is None and sensor is not None:
        others = store.versions.published_sensors(vehicle_id)
        doc = store.versions.latest_published(vehicle_id, others[0]) if others else None
    if doc is None:
        raise NotFoundError(f"vehicle {vehicle_id} has no published coefficients (see `magcal history --vehicle "
                            f"{vehicle_id}`)")
    return doc


def cmd_coefficients(args, out: Out) -> int:
    doc = _document(_store(args), args.vehicle, args.version, args.sensor)
    check_document_sensor(doc, args.sensor)
    out.result(doc, json.dumps(doc, indent=1))
    return EXIT_OK


def cmd_history(args, out: Out) -> int:
    store = _store(args)
    cli_common.known_vehicle(store, args.vehicle)
    events = store.history(args.vehicle, since=args.since, until=args.until, sensor_id=args.sensor)
    versions = store.versions.list(args.vehicle, sensor_id=args.sensor)
    if args.json:
        out.result({"vehicle_id": args.vehicle, "events": events,
                    "versions": [{k: v[k] for k in ("version", "sensor_id", "status", "created_at", "run_id",
                                                    "reasons")} for v in versions]})
        return EXIT_OK
    # cli_text imports calibration (numpy, ~0.3 s): not for --help
    from services.cli.text import history_rows
    of = args.vehicle if args.sensor is None else f"{args.vehicle}, magnetometer {args.sensor}"
    text = [f"History of {of}:", _table(history_rows(events), ["at", "event", "version", "sensor", "status", "run_id",
                                                                "trial_id", "detail"], cut=False)]
    out.result(None, "\n".join(text))
    return EXIT_OK


def cmd_fleet(args, out: Out) -> int:
    # cli_text imports calibration (numpy, ~0.3 s): not for --help
    from services.cli.text import FLEET_COLUMNS, fleet_rows
    summary = _store(args).fleet_summary()
    out.result(summary, _table(fleet_rows(summary), list(FLEET_COLUMNS.values()), cut=False))
    return EXIT_OK


def cmd_apply(args, out: Out) -> int:
    # storage and the numerics (~1.5 s): not for --help, config or vehicle-sync
    from pipelines.apply import ADDED_COLUMNS, apply_to_file, log_units
    store = _store(args)
    doc = _document(store, args.vehicle, args.version, args.sensor)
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


def cmd_watch(args, out: Out) -> int:
    inbox = Path(args.dir)
    if not inbox.is_dir():
        raise FileNotFoundError(f"inbox folder {inbox} does not exist")
    _writable_store(args, out)
    _prepare_prefect(out)
    from pipelines.flows import ingest_trial  # noqa: F401  (Prefect set up before its logging is quietened)
    # Prefect loads in ~2 s: only the flow commands import it
    from pipelines.inbox import InboxWatcher, summary_counts
    _flows_imported(out)
    watcher = InboxWatcher(inbox, args.home_path, interval_s=args.interval, settle_s=args.settle,
                           echo=(lambda m: None) if args.json else out.note)

    def on_sigterm(signum, frame):  # stop after the file in hand; atexit then stops Prefect's server
        if watcher.stopping:
            raise KeyboardInterrupt
        out.note("SIGTERM: stopping after the file in hand")
        watcher.stop()

    signal.signal(signal.SIGTERM, on_sigterm)
    if args.once:
        results = watcher.run_once()
        counts = summary_counts(results)
        text = f"{counts['handled']} file(s) handled: {counts['processed']} processed, {counts['failed']} failed"
        if counts["deferred"]:
            text += f"; {counts['deferred']} still being written, left for the next run"
        out.result(results, text)
        if watcher.stopping:
            out.note("stopped by SIGTERM before every file was handled")
            return 1
        return 1 if counts["failed"] else EXIT_OK  # 1: a file failed (see failed/ and its result)
    out.note(f"watching {inbox.absolute()} every {args.interval:g} s, taking files unchanged for "
             f"{watcher.settle_s:g} s (Ctrl-C or SIGTERM to stop); drop files at "
             "<vehicle_id>/<kind>/<name>.csv|.parquet|.BIN|.tlog")
    try:
        handled = watcher.run(max_polls=args.max_polls)
    except KeyboardInterrupt:
        out.note("stopped")
        return EXIT_OK
    if watcher.stopping:
        out.note("stopped")
    out.result({"handled": handled}, f"{handled} file(s) handled")
    return EXIT_OK


def cmd_serve(args, out: Out) -> int:
    # the API (FastAPI, uvicorn, storage, ~2 s): only serve needs it
    from services.server import serve
    _writable_store(args, out)
    serve(args.home_path, args.host, args.port, args.workers)
    return EXIT_OK


def cmd_worker(args, out: Out) -> int:
    _writable_store(args, out)
    _prepare_prefect(out)
    # Prefect loads in ~2 s: only the flow commands import it
    from pipelines.deploy import serve_deployments
    serve_deployments(str(args.home_path))
    return EXIT_OK


def cmd_demo(args, out: Out) -> int:
    _prepare_prefect(out)
    # Prefect loads in ~2 s: only the flow commands import it
    from pipelines.demo import run_demo, summary_text
    _flows_imported(out)
    summary = run_demo(args.home_path, progress=out.progress, rate_hz=args.rate_hz)
    out.result(summary, summary_text(summary))
    return EXIT_OK


def cmd_token(args, out: Out) -> int:
    if args.token_command == "create":
        return create_token(args, out, _writable_store)
    store = _store(args)
    if args.token_command == "revoke":
        store.tokens.revoke(args.token_id)
        out.result({"token_id": args.token_id, "revoked": True}, f"token {args.token_id} revoked")
    else:
        tokens = store.tokens.list()
        out.result(tokens, _table(tokens, ["token_id", "role", "vehicle_id", "sensor_id", "label", "created_at",
                                           "active"]))
    return EXIT_OK


def report_html(store, args) -> str:
    """The HTML of the report asked for (run, vehicle history or fleet)."""
    # storage and the numerics (~1.5 s): not for --help, config or vehicle-sync
    from pipelines.report_sources import fleet_report_html_from_store, history_report_html_from_store
    if args.fleet:
        return fleet_report_html_from_store(store)
    if args.vehicle:
        cli_common.known_vehicle(store, args.vehicle)
        return history_report_html_from_store(store, args.vehicle)
    if not args.run_id:
        raise ValueError("name a run (magcal report RUN_ID), or give --vehicle ID or --fleet")
    return run_report_for(store, args.run_id)


def run_report_for(store, run_id: str) -> str:
    from pipelines.report_sources import run_report_html_from_store  # never imports Prefect
    return run_report_html_from_store(store, run_id)


def cmd_report(args, out: Out) -> int:
    # matplotlib loads in ~2 s: only `report` draws
    from reports import write_report
    store = _store(args)
    if args.vehicle and not args.fleet:
        cli_common.known_vehicle(store, args.vehicle)
    html = report_html(store, args)
    out.status("writing the report")
    path = write_report(html, args.output)
    out.result({"report": str(Path(path).absolute())}, f"wrote {path}")
    return EXIT_OK


def cmd_keys(args, out: Out) -> int:
    """Print the public keys in service, rotate the key, or create a key file (services/cli_keys.py)."""
    # cryptography and config.settings (~1 s): only the commands that sign or verify
    from services.cli.keys import keys_command
    return keys_command(args, out, _writable_store)


def cmd_config(args, out: Out) -> int:
    # config.settings loads the numerics' defaults (scipy.optimize, ~1 s): not for --help or vehicle-sync
    from config.settings import get_settings, settings_table
    current = get_settings(fresh=True)
    rows = [{"variable": var, "value": str(getattr(current, var[len("MAGCAL_"):].lower())), "default": default,
             "description": desc} for var, default, desc in settings_table()]
    prefect = {"PREFECT_API_URL": os.environ.get("PREFECT_API_URL") or "(unset: ephemeral local backend)"}
    out.result({"settings": rows, "prefect": prefect},
               _table(rows, ["variable", "value", "description"], cut=False) + f"\nPREFECT_API_URL  {prefect['PREFECT_API_URL']}")
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# The parser


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--home", help="store folder (default $MAGCAL_HOME or ./magcal-data)")
    common.add_argument("--json", action="store_true", help="machine-readable JSON on stdout")
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="show Prefect's own log lines and every traceback (also MAGCAL_LOG_LEVEL=DEBUG)")

    parser = argparse.ArgumentParser(prog="magcal", description="Fleet magnetometer calibration (sphere fit, "
                                     "back-stepping, swinging) — store, flows, reports, API.",
                                     epilog="Exit codes: 0 done (a calibration published); 1 a calibration was "
                                     "rejected; 2 usage error or refused precondition (nothing changed); "
                                     "130 interrupted.")
    parser.add_argument("-v", "--verbose", action="store_true", default=False,
                        help="show Prefect's own log lines and every traceback (also MAGCAL_LOG_LEVEL=DEBUG)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name, func, help_text):
        p = sub.add_parser(name, parents=[common], help=help_text, description=help_text)
        p.set_defaults(func=func)
        return p

    p = add("ingest", cmd_ingest, "check and store a trial log (CSV, Parquet, ArduPilot .BIN/.tlog)")
    p.add_argument("file")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--new-vehicle", action="store_true",
                   help="the vehicle is new although its id is one edit from a known one (AUV-022 beside AUV-02)")
    p.add_argument("--kind", choices=("calibration", "out_and_back", "validation", "mission"),
                   help="what the log (or its window) holds; required unless --segments")
    p.add_argument("--units", metavar="UNITS",
                   help="units of mag_x/y/z: counts (the sensor's own, the default; counts:SENSOR names the "
                        "sensor), nT, uT (or µT), mG or G; ArduPilot logs are mG")
    p.add_argument("--compass", type=int, help="compass instance of an ArduPilot log, 0-based (default: the first)")
    p.add_argument("--sensor", metavar="ID", help="the magnetometer the log comes from (a vehicle with several); "
                   "default: an ArduPilot log's COMPASS_DEV_ID, else the vehicle's one sensor")
    p.add_argument("--process", action="store_true",
                   help="then process it as a landed log would be (calibrate / drift check; runs Prefect)")
    cli_segments.add_log_options(p)

    p = add("calibrate", cmd_calibrate, "calibrate a vehicle (Prefect flow); exit 1 when rejected or kept as a "
            "candidate (worse than the published version)")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--calibration-trial")
    p.add_argument("--out-and-back-trial")
    p.add_argument("--validation-trial")
    p.add_argument("--tolerance-nt", type=float, help="back-stepping tolerance on the return-leg step [nT] (20)")
    p.add_argument("--sensor", metavar="ID", help="calibrate this magnetometer: the newest trials it logged (and "
                   "unnamed ones where it logged none of a kind); default: the latest set whatever its sensor")
    p.add_argument("--level", choices=cli_levels.CALIBRATE_LEVELS, default="swing",
                   help="spin: from the spin test alone (sphere fit against the IGRF intensity; for vehicles "
                        "without GPS); backstep: plus the out-and-back corrections, no swing against GPS course; "
                        "swing: the whole method (default)")

    p = add("coefficients", cmd_coefficients, "print a coefficient document (the published one by default)")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--version", type=int)
    p.add_argument("--sensor", metavar="ID", help="this magnetometer's published document (a vehicle with "
                   "several); refuse a document made for another magnetometer")

    p = add("history", cmd_history, "a vehicle's calibration history")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--since")
    p.add_argument("--until")
    p.add_argument("--sensor", metavar="ID", help="only this magnetometer's versions (trials, runs and drift "
                   "checks are shown whatever their sensor)")

    add("fleet", cmd_fleet, "every vehicle's (and magnetometer's) current version, age, quality and last drift check")

    p = add("apply", cmd_apply, "write a log with calibrated field and heading columns")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--version", type=int)
    p.add_argument("file")
    p.add_argument("-o", "--output", required=True, help="output .csv or .parquet")
    p.add_argument("--sensor", metavar="ID", help="the magnetometer that logged FILE: refuse coefficients made "
                   "for another one")
    p.add_argument("--units", metavar="UNITS", help="units of FILE's mag_x/y/z (counts, nT, uT, mG, G), converted to "
                   "the document's; default: the units the vehicle's trials of that sensor were stored in (an "
                   "ArduPilot log is mG)")
    p.add_argument("--compass", type=int, help="compass instance of an ArduPilot .BIN/.tlog FILE, 0-based "
                   "(default: the first)")

    p = add("watch", cmd_watch, "process logs dropped at DIR/<vehicle_id>/<kind>/<name>")
    p.add_argument("dir", help="the inbox folder (logs go in DIR/<vehicle_id>/<kind>/)")
    p.add_argument("--once", action="store_true",
                   help="process what is there and exit: 0 when every file was processed, 1 when any failed")
    p.add_argument("--interval", type=float, default=2.0, help="seconds between polls (2)")
    p.add_argument("--settle", type=float, default=None,
                   help="seconds a file's size and time must stay unchanged before it is taken "
                        "(default MAGCAL_INBOX_SETTLE_S, 10); names .*, *.part, *.tmp are never taken")
    p.add_argument("--max-polls", type=int, help="stop after this many polls")

    p = add("serve", cmd_serve, "run the HTTP API")
    p.add_argument("--host", default=None)
    p.add_argument("--port", type=int, default=None)
    p.add_argument("--workers", type=int, default=None)

    add("worker", cmd_worker, "serve the automatic processing on a Prefect server (needs PREFECT_API_URL)")

    p = add("demo", cmd_demo, "simulate a small fleet and run every flow on it")
    p.add_argument("--rate-hz", type=float, default=10.0, help="sample rate of the simulated logs (10)")

    p = add("token", cmd_token, "API tokens")
    tsub = p.add_subparsers(dest="token_command", required=True, metavar="ACTION")
    t = tsub.add_parser("create", parents=[common], help="create a token (the secret is printed once, or written "
                        "alone to --output FILE)")
    t.add_argument("--role", required=True, choices=("admin", "engineer", "vehicle"))
    t.add_argument("--vehicle", help="the vehicle a vehicle token is for (a vehicle of the store)")
    t.add_argument("--label")
    t.add_argument("-o", "--output", metavar="FILE",
                   help="write the secret alone (one line, mode 0600) to FILE, e.g. the vehicle's --token-file, "
                        "instead of printing it; refuses to overwrite")
    t.add_argument("--allow-unknown-vehicle", action="store_true",
                   help="allow a vehicle token for a vehicle the store does not know yet")
    t.add_argument("--sensor", metavar="ID",
                   help="limit a vehicle token to this magnetometer of its vehicle: it may fetch only "
                        "/coefficients?sensor=ID (default: the whole vehicle)")
    t = tsub.add_parser("revoke", parents=[common], help="revoke a token")
    t.add_argument("token_id")
    tsub.add_parser("list", parents=[common], help="list tokens")

    p = add("report", cmd_report, "write an HTML report of a run, a vehicle or the fleet")
    p.add_argument("run_id", nargs="?")
    p.add_argument("--vehicle")
    p.add_argument("--fleet", action="store_true")
    p.add_argument("-o", "--output", required=True)

    p = add("keys", cmd_keys, "the Ed25519 keys that sign published coefficient documents")
    ksub = p.add_subparsers(dest="keys_command", required=True, metavar="ACTION")
    k = ksub.add_parser("public", parents=[common], help="print every public key in service (PEM) to give to vehicles")
    k.add_argument("--key-file", help="print this private key file's public key instead (never creates it)")
    k = ksub.add_parser("rotate", parents=[common], help="make a new signing key; the current one signs beside it "
                        "for --overlap-hours (default 168)")
    k.add_argument("--overlap-hours", type=float, default=168.0, help="how long both keys sign [h]")
    k = ksub.add_parser("create", parents=[common], help="create a new private key file (0600) for a deployment")
    k.add_argument("path")

    p = sub.add_parser("vehicle-sync", add_help=False, help="on a vehicle: fetch, verify and cache the latest "
                       "coefficients, once or every N seconds (--help for its options)")
    p.add_argument("client_args", nargs=argparse.REMAINDER)  # handled in main()

    add("config", cmd_config, "every setting, its value and its environment variable")

    add_store_command(sub, common)
    add_vehicle_command(sub, common)
    from services.cli import admin as cli_admin  # a cycle: cli_admin imports services.cli (its _store, _table)
    cli_admin.register(add)
    from services.cli import sql as cli_sql  # a cycle: cli_sql prints with services.cli's _table
    cli_sql.register(add)
    cli_levels.register(add)
    cli_segments.register(add)
    cli_up.register(add)
    cli_help.fill_missing_help(parser)
    return parser


def _resolve(args) -> None:
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.paths import resolve_home
    args.home_path = resolve_home(args.home)
    args.home = str(args.home_path)
    if getattr(args, "func", None) is cmd_serve:
        # config.settings loads the numerics' defaults (scipy.optimize, ~1 s): not for --help or vehicle-sync
        from config.settings import get_settings
        s = get_settings()
        args.host = args.host or s.api_host
        args.port = args.port or s.api_port
        args.workers = args.workers or s.api_workers
    if _uses_prefect(args):
        from services.cli.up import adopt_running_service  # a running `magcal up` on this store
        adopt_running_service(args.home_path, Out(False).progress)


def _uses_prefect(args) -> bool:
    """The flow commands: they run Prefect flows (and so use a running `magcal up`'s server)."""
    return getattr(args, "func", None) in (cmd_calibrate, cmd_watch, cmd_demo, cmd_worker) or getattr(args, "process",
                                                                                                     False)


def _handed_to_up(args) -> bool:
    """The flow commands a running `magcal up` runs warm in its command server (services/up_commands.py);
    not with -v (Prefect's logging is set up when it is imported: verbose needs its own process) and not
    when PREFECT_API_URL names another server."""
    return (_uses_prefect(args) and getattr(args, "func", None) not in (cmd_demo, cmd_worker)
            and not os.environ.get("PREFECT_API_URL"))


def _handled_errors() -> tuple:
    return cli_common.expected_errors()


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["vehicle-sync"]:
        # The vehicle client parses its own options (argparse's REMAINDER drops a leading --help).
        from vehicle.client import main as vehicle_main
        return vehicle_main(argv[1:], prog="magcal vehicle-sync")
    parser = build_parser()
    args = parser.parse_args(argv)
    verbose = bool(getattr(args, "verbose", False)) or cli_common.verbose_from_env()
    out = Out(getattr(args, "json", False), verbose=verbose)
    if not verbose and _handed_to_up(args):
        # storage.paths alone (no store, no Prefect): the command server has them loaded
        from storage.paths import resolve_home
        code = up_commands.run_in_up(resolve_home(args.home), argv)
        if code is not None:
            return code
    try:
        _resolve(args)
        return args.func(args, out)
    except KeyboardInterrupt:
        sys.stderr.write("magcal: interrupted\n")
        return cli_common.EXIT_INTERRUPTED
    except Exception as e:
        return cli_common.error_exit(e, verbose)


if __name__ == "__main__":
    raise SystemExit(main())
