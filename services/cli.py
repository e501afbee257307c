"""``magcal``: one command line for fleet engineers and for scripts.

Every command takes ``--home DIR`` (default ``$MAGCAL_HOME``, else ``./magcal-data``) and
``--json`` (machine output on stdout). Errors are one line on stderr — ``magcal: error: …`` —
and exit 2; a rejected calibration exits 1. Progress goes to stderr, on a terminal only.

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
import sys
import time
from pathlib import Path

EXIT_OK, EXIT_REJECTED, EXIT_ERROR = 0, 1, 2


# --------------------------------------------------------------------------------------------
# Output helpers


class Out:
    """Where a command writes: JSON or text on stdout, progress on stderr (terminal only)."""

    def __init__(self, as_json: bool):
        self.as_json = as_json
        self.tty = sys.stderr.isatty()

    def result(self, data, text: str | None = None) -> None:
        if self.as_json:
            sys.stdout.write(json.dumps(data, indent=1, default=str, sort_keys=False) + "\n")
        else:
            sys.stdout.write((text if text is not None else json.dumps(data, indent=1, default=str)) + "\n")
        sys.stdout.flush()

    def progress(self, message: str) -> None:
        if self.tty:
            sys.stderr.write(f"magcal: {message}\n")
            sys.stderr.flush()

    def note(self, message: str) -> None:
        """Always shown (stderr): something the user should know, never mixed with --json output."""
        sys.stderr.write(f"magcal: {message}\n")
        sys.stderr.flush()


def _store(args):
    from storage.store import Store
    return Store.open(args.home)


def _table(rows: list[dict], columns: list[str]) -> str:
    if not rows:
        return "(none)"
    cells = [[("" if r.get(c) is None else _short(r.get(c))) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths))]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join(lines)


def _short(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    text = value if isinstance(value, str) else json.dumps(value, default=str)
    return text if len(text) <= 70 else text[:67] + "..."


def _prepare_prefect(out: Out) -> None:
    """Before a flow command imports Prefect: quiet logs off a terminal, tell the cost."""
    from pipelines import _env
    _env.prefect_defaults()
    if not out.tty:
        os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
    if not os.environ.get("PREFECT_API_URL"):
        out.progress("starting Prefect's temporary local server (10-16 s); set PREFECT_API_URL to a running "
                     "`prefect server start` to make this ~2 s and keep the runs")


# --------------------------------------------------------------------------------------------
# Commands


def cmd_ingest(args, out: Out) -> int:
    from storage.formats import ingest_path
    path = Path(args.file)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    out.progress(f"ingesting {path} as {args.kind} of {args.vehicle}")
    record = ingest_path(_store(args), path, vehicle_id=args.vehicle, kind=args.kind, units=args.units,
                         compass=args.compass, source_name=path.name).to_dict()
    result = {"trial": record}
    if args.process:
        _prepare_prefect(out)
        from pipelines.processing import process_trial
        result["processing"] = process_trial(record["trial_id"], home=args.home)
    text = (f"trial {record['trial_id']} ({record['kind']}, {record['n_rows']} rows, "
            f"{record['start_time']} – {record['end_time']}) " + ("stored" if record["created"] else "was already stored"))
    if "processing" in result:
        text += f"\nprocessing: {json.dumps(result['processing'], default=str)}"
    out.result(result, text)
    return EXIT_OK


def _version_text(outcome: dict) -> str:
    doc = outcome["document"]
    lines = [f"{doc['vehicle_id']} version {doc['version']}: {doc['status']} (run {outcome.get('run_id')})"
             + (" — these inputs were calibrated before; nothing new stored" if outcome.get("reused") else "")]
    lines += [f"  reason: {r}" for r in outcome.get("reasons") or []]
    lines.append(json.dumps(doc, indent=1))
    return "\n".join(lines)


def cmd_calibrate(args, out: Out) -> int:
    _prepare_prefect(out)
    from pipelines.flows import calibrate_vehicle
    started = time.perf_counter()
    outcome = calibrate_vehicle(args.vehicle, args.calibration_trial, args.out_and_back_trial, args.validation_trial,
                                tolerance_nt=args.tolerance_nt, home=args.home)
    out.progress(f"calibration finished in {time.perf_counter() - started:.1f} s")
    doc = dict(outcome["document"], run_id=outcome.get("run_id"))
    if args.json:
        out.result(dict(doc, reasons=outcome["reasons"], reused=outcome["reused"]))
    else:
        out.result(None, _version_text(outcome))
    if outcome["status"] != "published":
        out.note(f"calibration of {args.vehicle} rejected: " + "; ".join(outcome["reasons"] or ["see the run"]))
        return EXIT_REJECTED
    return EXIT_OK


def _document(store, vehicle_id: str, version: int | None) -> dict:
    from storage.errors import NotFoundError
    from storage.paths import check_vehicle_id
    check_vehicle_id(vehicle_id)
    if version is not None:
        return store.get_version(vehicle_id, version)
    doc = store.latest_published(vehicle_id)
    if doc is None:
        known = {v["vehicle_id"] for v in store.list_vehicles()}
        if vehicle_id not in known:
            raise NotFoundError(f"no vehicle {vehicle_id} in the store at {store.home}")
        raise NotFoundError(f"vehicle {vehicle_id} has no published coefficients (see `magcal history --vehicle "
                            f"{vehicle_id}`)")
    return doc


def cmd_coefficients(args, out: Out) -> int:
    doc = _document(_store(args), args.vehicle, args.version)
    out.result(doc, json.dumps(doc, indent=1))
    return EXIT_OK


def cmd_history(args, out: Out) -> int:
    store = _store(args)
    from storage.paths import check_vehicle_id
    check_vehicle_id(args.vehicle)
    events = store.history(args.vehicle, since=args.since, until=args.until)
    versions = store.list_versions(args.vehicle)
    if args.json:
        out.result({"vehicle_id": args.vehicle, "events": events,
                    "versions": [{k: v[k] for k in ("version", "status", "created_at", "run_id", "reasons")}
                                 for v in versions]})
        return EXIT_OK
    text = [f"History of {args.vehicle}:", _table(events, ["at", "event", "version", "status", "run_id", "trial_id",
                                                           "detail"])]
    out.result(None, "\n".join(text))
    return EXIT_OK


def cmd_fleet(args, out: Out) -> int:
    summary = _store(args).fleet_summary()
    out.result(summary, _table(summary, ["vehicle_id", "current_version", "age_days", "latest_version", "n_versions",
                                         "n_trials", "validation_heading_rms_deg", "last_drift_flagged"]))
    return EXIT_OK


def cmd_apply(args, out: Out) -> int:
    from pipelines.apply import ADDED_COLUMNS, apply_to_file
    doc = _document(_store(args), args.vehicle, args.version)
    if args.version is not None and doc.get("status") != "published":
        out.note(f"version {doc['version']} is {doc['status']}, not the published one")
    out.progress(f"applying version {doc['version']} of {args.vehicle} to {args.file}")
    rows = apply_to_file(doc, args.file, args.output)
    out.result({"output": str(Path(args.output).absolute()), "rows": rows, "version": doc["version"],
                "columns_added": list(ADDED_COLUMNS)},
               f"wrote {args.output}: {rows} rows with {', '.join(ADDED_COLUMNS)} (version {doc['version']})")
    return EXIT_OK


def cmd_watch(args, out: Out) -> int:
    inbox = Path(args.dir)
    if not inbox.is_dir():
        raise FileNotFoundError(f"inbox folder {inbox} does not exist")
    _prepare_prefect(out)
    from pipelines.inbox import InboxWatcher
    from storage.store import Store
    Store.open(args.home_path)
    watcher = InboxWatcher(inbox, args.home_path, interval_s=args.interval,
                           echo=(lambda m: None) if args.json else out.note)
    if args.once:
        results = watcher.run_once(settle_s=args.settle)
        out.result(results, f"{len(results)} file(s) handled, "
                            f"{sum(r['status'] == 'failed' for r in results)} failed")
        return EXIT_OK
    out.note(f"watching {inbox.absolute()} every {args.interval:g} s (Ctrl-C to stop); drop files at "
             "<vehicle_id>/<kind>/<name>.csv|.parquet")
    try:
        handled = watcher.run(max_polls=args.max_polls)
    except KeyboardInterrupt:
        out.note("stopped")
        return EXIT_OK
    out.result({"handled": handled}, f"{handled} file(s) handled")
    return EXIT_OK


def cmd_serve(args, out: Out) -> int:
    from services.server import serve
    serve(args.home_path, args.host, args.port, args.workers)
    return EXIT_OK


def cmd_worker(args, out: Out) -> int:
    _prepare_prefect(out)
    from pipelines.deploy import serve_deployments
    serve_deployments(str(args.home_path))
    return EXIT_OK


def cmd_demo(args, out: Out) -> int:
    _prepare_prefect(out)
    from pipelines.demo import run_demo, summary_text
    summary = run_demo(args.home_path, progress=out.progress if not args.json else (lambda m: None),
                       rate_hz=args.rate_hz)
    out.result(summary, summary_text(summary))
    return EXIT_OK


def cmd_token(args, out: Out) -> int:
    store = _store(args)
    if args.token_command == "create":
        if args.role == "vehicle" and not args.vehicle:
            raise ValueError("a vehicle token needs --vehicle ID")
        token_id, secret = store.create_token(args.role, vehicle_id=args.vehicle, label=args.label)
        out.result({"token_id": token_id, "secret": secret, "role": args.role, "vehicle_id": args.vehicle},
                   f"token {token_id} ({args.role}{' ' + args.vehicle if args.vehicle else ''})\n{secret}\n"
                   "the secret is shown only now: keep it")
    elif args.token_command == "revoke":
        store.revoke_token(args.token_id)
        out.result({"token_id": args.token_id, "revoked": True}, f"token {args.token_id} revoked")
    else:
        tokens = store.list_tokens()
        out.result(tokens, _table(tokens, ["token_id", "role", "vehicle_id", "label", "created_at", "active"]))
    return EXIT_OK


def report_html(store, args) -> str:
    """The HTML of the report asked for (run, vehicle history or fleet)."""
    if args.fleet:
        from reports.fleet import fleet_report_html
        return fleet_report_html(store.fleet_summary())
    if args.vehicle:
        from reports.history import history_report_html
        from storage.paths import check_vehicle_id
        check_vehicle_id(args.vehicle)
        drift, _ = store.list_drift_checks(args.vehicle, limit=1000)
        return history_report_html(args.vehicle, store.list_versions(args.vehicle), drift,
                                   store.audit_log(args.vehicle))
    if not args.run_id:
        raise ValueError("name a run (magcal report RUN_ID), or give --vehicle ID or --fleet")
    return run_report_for(store, args.run_id)


def run_report_for(store, run_id: str) -> str:
    from reports.run_report import run_report_html
    run = store.get_run(run_id)
    trials = {kind: store.load_trial(trial_id) for kind, trial_id in ((run.get("inputs") or {}).get("trials") or {}).items()}
    document = None
    if run.get("version") is not None:
        document = store.get_version(run["vehicle_id"], run["version"])
    return run_report_html(run, trials, document=document)


def cmd_report(args, out: Out) -> int:
    from reports import write_report
    store = _store(args)
    out.progress("rendering the report")
    path = write_report(report_html(store, args), args.output)
    out.result({"report": str(Path(path).absolute())}, f"wrote {path}")
    return EXIT_OK


def cmd_keys(args, out: Out) -> int:
    """Print the public half of the signing key, or create a key file for a deployment."""
    from services.signing import key_id, load_or_create_key, public_key_pem
    if args.keys_command == "create":
        path = Path(args.path)
        if path.exists():
            raise FileExistsError(f"{path} exists already; refusing to overwrite a signing key")
        key = load_or_create_key(path)
        out.result({"path": str(path), "key_id": key_id(key)}, f"created {path} (key id {key_id(key)})")
        return EXIT_OK
    from pipelines.settings import get_settings
    from services.app import signing_key_path
    path = Path(args.key_file) if args.key_file else signing_key_path(get_settings(), args.home_path)
    key = load_or_create_key(path)
    pem = public_key_pem(key)
    out.result({"key_id": key_id(key), "public_key_pem": pem}, pem.rstrip("\n"))
    return EXIT_OK


def cmd_config(args, out: Out) -> int:
    from pipelines.settings import get_settings, settings_table
    current = get_settings(fresh=True)
    rows = [{"variable": var, "value": str(getattr(current, var[len("MAGCAL_"):].lower())), "default": default,
             "description": desc} for var, default, desc in settings_table()]
    prefect = {"PREFECT_API_URL": os.environ.get("PREFECT_API_URL") or "(unset: ephemeral local backend)"}
    out.result({"settings": rows, "prefect": prefect},
               _table(rows, ["variable", "value", "description"]) + f"\nPREFECT_API_URL  {prefect['PREFECT_API_URL']}")
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# The parser


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--home", help="store folder (default $MAGCAL_HOME or ./magcal-data)")
    common.add_argument("--json", action="store_true", help="machine-readable JSON on stdout")

    parser = argparse.ArgumentParser(prog="magcal", description="Fleet magnetometer calibration (sphere fit, "
                                     "back-stepping, swinging) — store, flows, reports, API.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name, func, help_text):
        p = sub.add_parser(name, parents=[common], help=help_text, description=help_text)
        p.set_defaults(func=func)
        return p

    p = add("ingest", cmd_ingest, "check and store a trial log (CSV, Parquet, ArduPilot .BIN/.tlog)")
    p.add_argument("file")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--kind", required=True, choices=("calibration", "out_and_back", "validation", "mission"))
    p.add_argument("--units", help="sensor units of mag_x/y/z (e.g. mG, counts)")
    p.add_argument("--compass", type=int, help="compass instance of an ArduPilot log, 0-based (default: the first)")
    p.add_argument("--process", action="store_true",
                   help="then process it as a landed log would be (calibrate / drift check; runs Prefect)")

    p = add("calibrate", cmd_calibrate, "calibrate a vehicle (Prefect flow); exit 1 when rejected")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--calibration-trial")
    p.add_argument("--out-and-back-trial")
    p.add_argument("--validation-trial")
    p.add_argument("--tolerance-nt", type=float, help="back-stepping tolerance on the return-leg step [nT] (20)")

    p = add("coefficients", cmd_coefficients, "print a coefficient document (the published one by default)")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--version", type=int)

    p = add("history", cmd_history, "a vehicle's calibration history")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--since")
    p.add_argument("--until")

    add("fleet", cmd_fleet, "every vehicle's current version, age, quality and last drift check")

    p = add("apply", cmd_apply, "write a log with calibrated field and heading columns")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--version", type=int)
    p.add_argument("file")
    p.add_argument("-o", "--output", required=True, help="output .csv or .parquet")

    p = add("watch", cmd_watch, "process logs dropped at DIR/<vehicle_id>/<kind>/<name>")
    p.add_argument("dir")
    p.add_argument("--once", action="store_true", help="process what is there and exit")
    p.add_argument("--interval", type=float, default=2.0, help="seconds between polls (2)")
    p.add_argument("--settle", type=float, default=None, help="with --once: seconds a file must stay unchanged")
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
    t = tsub.add_parser("create", parents=[common], help="create a token (the secret is printed once)")
    t.add_argument("--role", required=True, choices=("admin", "engineer", "vehicle"))
    t.add_argument("--vehicle")
    t.add_argument("--label")
    t = tsub.add_parser("revoke", parents=[common], help="revoke a token")
    t.add_argument("token_id")
    tsub.add_parser("list", parents=[common], help="list tokens")

    p = add("report", cmd_report, "write an HTML report of a run, a vehicle or the fleet")
    p.add_argument("run_id", nargs="?")
    p.add_argument("--vehicle")
    p.add_argument("--fleet", action="store_true")
    p.add_argument("-o", "--output", required=True)

    p = add("keys", cmd_keys, "the Ed25519 key that signs published coefficient documents")
    ksub = p.add_subparsers(dest="keys_command", required=True, metavar="ACTION")
    k = ksub.add_parser("public", parents=[common], help="print the public key (PEM) to give to vehicles")
    k.add_argument("--key-file", help="private key file (default: MAGCAL_SIGNING_KEY_FILE or <home>/keys/signing.pem)")
    k = ksub.add_parser("create", parents=[common], help="create a new private key file (0600) for a deployment")
    k.add_argument("path")

    p = sub.add_parser("vehicle-sync", add_help=False, help="on a vehicle: fetch, verify and cache the latest "
                       "coefficients, once or every N seconds (--help for its options)")
    p.add_argument("client_args", nargs=argparse.REMAINDER)  # handled in main()

    add("config", cmd_config, "every setting, its value and its environment variable")
    from services import cli_admin, cli_help, cli_up
    cli_admin.register(add)
    cli_up.register(add)
    cli_help.fill_missing_help(parser)
    return parser


def _resolve(args) -> None:
    from storage.paths import resolve_home
    args.home_path = resolve_home(args.home)
    args.home = str(args.home_path)
    if getattr(args, "func", None) is cmd_serve:
        from pipelines.settings import get_settings
        s = get_settings()
        args.host = args.host or s.api_host
        args.port = args.port or s.api_port
        args.workers = args.workers or s.api_workers
    if getattr(args, "func", None) in (cmd_calibrate, cmd_watch, cmd_demo, cmd_worker) or getattr(args, "process", False):
        from services.cli_up import adopt_running_service  # a running `magcal up` on this store
        adopt_running_service(args.home_path, Out(False).progress)


def _handled_errors() -> tuple:
    from calibration.errors import CalibrationError
    from storage.errors import StoreError
    return (CalibrationError, StoreError, FileNotFoundError, ValueError, LookupError, OSError)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["vehicle-sync"]:
        # The vehicle client parses its own options (argparse's REMAINDER drops a leading --help).
        from vehicle.client import main as vehicle_main
        return vehicle_main(argv[1:], prog="magcal vehicle-sync")
    parser = build_parser()
    args = parser.parse_args(argv)
    out = Out(getattr(args, "json", False))
    try:
        _resolve(args)
        return args.func(args, out)
    except KeyboardInterrupt:
        sys.stderr.write("magcal: interrupted\n")
        return 130
    except Exception as e:
        if os.environ.get("MAGCAL_DEBUG"):
            raise
        message = " ".join(str(e).split()) or type(e).__name__
        if not isinstance(e, _handled_errors()):
            message = f"{type(e).__name__}: {message} (MAGCAL_DEBUG=1 shows the traceback)"
        sys.stderr.write(f"magcal: error: {message}\n")
        return EXIT_ERROR


if __name__ == "__main__":
    raise SystemExit(main())
