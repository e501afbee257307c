"""``magcal``'s command line: every command, its options and their help, and nothing else.

Building the parser imports nothing heavy (no numpy, no store, no Prefect, no matplotlib), so
that ``magcal --help`` and every command's ``--help`` answer at once: the choices are literals
(``tests/test_reasons_names.py`` holds them to the declarations in calibration.names and
storage.names), and each command's function is named as a string,
``args.function == "services.cli.MODULE:FUNCTION"``, imported only when the command runs
(:func:`services.cli.lazy.load`). Options declared without ``help=`` get the shared wording of
:mod:`services.cli.help`.

May import: services.cli.help, the standard library.
"""

from __future__ import annotations

import argparse

from services.cli.help import fill_missing_help

#: ``magcal calibrate --level`` and ``min-level --set``: calibration.names.LEVELS, lowest first.
LEVELS = ("spin", "backstep", "swing")

#: ``magcal simulate --scenario`` → the :mod:`calibration.simulate` preset it writes.
SCENARIOS = {"axis-aligned": "axis_aligned", "steel-hull": "steel_hull", "surface": "surface"}


def build_parser() -> argparse.ArgumentParser:
    """``magcal``'s parser: every command and its options; each command's ``args.function`` names its
    function (``"services.cli.ingest:cmd_ingest"``), which :func:`services.cli.lazy.load` imports
    when the command runs."""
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

    def add(name: str, function: str, help_text: str) -> argparse.ArgumentParser:
        """A sub-command whose function is ``function`` (``"module:function"``, imported when it runs)."""
        p = sub.add_parser(name, parents=[common], help=help_text, description=help_text)
        p.set_defaults(function=function)
        return p

    p = add("ingest", "services.cli.ingest:cmd_ingest",
            "check and store a trial log (CSV, Parquet, ArduPilot .BIN/.tlog)")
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
    add_log_options(p)

    p = add("calibrate", "services.cli.calibrate:cmd_calibrate",
            "calibrate a vehicle (Prefect flow); exit 1 when rejected or kept as a "
            "candidate (worse than the published version)")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--calibration-trial")
    p.add_argument("--out-and-back-trial")
    p.add_argument("--validation-trial")
    p.add_argument("--tolerance-nt", type=float, help="back-stepping tolerance on the return-leg step [nT] (20)")
    p.add_argument("--sensor", metavar="ID", help="calibrate this magnetometer: the newest trials it logged (and "
                   "unnamed ones where it logged none of a kind); default: the latest set whatever its sensor")
    p.add_argument("--level", choices=LEVELS, default="swing",
                   help="spin: from the spin test alone (sphere fit against the IGRF intensity; for vehicles "
                        "without GPS); backstep: plus the out-and-back corrections, no swing against GPS course; "
                        "swing: the whole method (default)")

    p = add("coefficients", "services.cli.records:cmd_coefficients",
            "print a coefficient document (the published one by default)")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--version", type=int)
    p.add_argument("--sensor", metavar="ID", help="this magnetometer's published document (a vehicle with "
                   "several); refuse a document made for another magnetometer")

    p = add("history", "services.cli.records:cmd_history", "a vehicle's calibration history")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--since")
    p.add_argument("--until")
    p.add_argument("--sensor", metavar="ID", help="only this magnetometer's versions (trials, runs and drift "
                   "checks are shown whatever their sensor)")

    add("fleet", "services.cli.records:cmd_fleet",
        "every vehicle's (and magnetometer's) current version, age, quality and last drift check")

    p = add("apply", "services.cli.apply:cmd_apply", "write a log with calibrated field and heading columns")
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

    p = add("watch", "services.cli.service:cmd_watch", "process logs dropped at DIR/<vehicle_id>/<kind>/<name>")
    p.add_argument("dir", help="the inbox folder (logs go in DIR/<vehicle_id>/<kind>/)")
    p.add_argument("--once", action="store_true",
                   help="process what is there and exit: 0 when every file was processed, 1 when any failed")
    p.add_argument("--interval", type=float, default=2.0, help="seconds between polls (2)")
    p.add_argument("--settle", type=float, default=None,
                   help="seconds a file's size and time must stay unchanged before it is taken "
                        "(default MAGCAL_INBOX_SETTLE_S, 10); names .*, *.part, *.tmp are never taken")
    p.add_argument("--max-polls", type=int, help="stop after this many polls")

    p = add("serve", "services.cli.service:cmd_serve", "run the HTTP API")
    p.add_argument("--host", default=None)
    p.add_argument("--port", type=int, default=None)
    p.add_argument("--workers", type=int, default=None)

    add("worker", "services.cli.service:cmd_worker",
        "serve the automatic processing on a Prefect server (needs PREFECT_API_URL)")

    p = add("demo", "services.cli.service:cmd_demo", "simulate a small fleet and run every flow on it")
    p.add_argument("--rate-hz", type=float, default=10.0, help="sample rate of the simulated logs (10)")

    p = add("token", "services.cli.tokens:cmd_token", "API tokens")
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

    p = add("report", "services.cli.report:cmd_report", "write an HTML report of a run, a vehicle or the fleet")
    p.add_argument("run_id", nargs="?")
    p.add_argument("--vehicle")
    p.add_argument("--fleet", action="store_true")
    p.add_argument("-o", "--output", required=True)

    p = add("keys", "services.cli.keys:cmd_keys", "the Ed25519 keys that sign published coefficient documents")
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
    p.add_argument("client_args", nargs=argparse.REMAINDER)  # handled in services.cli.main

    add("config", "services.cli.config:cmd_config", "every setting, its value and its environment variable")

    p = sub.add_parser("store", parents=[common], help="check the catalog against the files, or rebuild it",
                       description="check the catalog against the files, or rebuild a lost or damaged catalog")
    p.set_defaults(function="services.cli.store:cmd_store")
    ssub = p.add_subparsers(dest="store_command", required=True, metavar="ACTION")
    check = ssub.add_parser("check", parents=[common], help="print what disagrees between catalog and files; exit 1 "
                            "if any")
    check.add_argument("--full", action="store_true", help="read every file again, also those an earlier check found "
                       "in agreement and unchanged since (bit rot changes neither size nor time: run it now and then)")
    ssub.add_parser("repair", parents=[common], help="rebuild a lost or damaged catalog from the files (the old one "
                    "is moved aside, never deleted)")

    p = sub.add_parser("vehicle", parents=[common], help="remove a vehicle created by mistake",
                       description="remove a vehicle created by mistake (audited; refused while it has published "
                       "coefficients)")
    p.set_defaults(function="services.cli.vehicle:cmd_vehicle")
    vsub = p.add_subparsers(dest="vehicle_command", required=True, metavar="ACTION")
    r = vsub.add_parser("remove", parents=[common], help="remove the vehicle, its trials, runs, unpublished versions "
                        "and drift checks (refused while it has published coefficients)",
                        description="remove the vehicle, its trials, runs, unpublished versions and drift checks; "
                        "its audit log stays")
    r.add_argument("vehicle_id", metavar="ID", help="the vehicle to remove")
    r.add_argument("--reason", required=True, help="why (kept in the audit log)")

    p = add("publish", "services.cli.admin:cmd_publish",
            "publish a reviewed candidate or rejected version (audited, like the API's publish)")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--version", type=int, required=True, help="the candidate or rejected version to publish after review")
    p.add_argument("--reason", required=True, help="why it may be published despite its gates (kept in the audit log)")

    p = add("reject", "services.cli.admin:cmd_reject",
            "reject a candidate version (audited, like the API's reject); the published "
            "one stays")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--version", type=int, required=True, help="the candidate version to reject")
    p.add_argument("--reason", required=True, help="why (kept in the audit log)")

    p = add("rollback", "services.cli.admin:cmd_rollback",
            "make the version published before the current one published again "
            "(audited, like the API's rollback)")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--reason", required=True, help="why (kept in the audit log)")
    p.add_argument("--to-version", type=int, help="roll back to this superseded version instead "
                   "(default: the newest one older than the published version)")
    p.add_argument("--sensor", metavar="ID", help="the magnetometer whose published version is rolled back (a "
                   "vehicle with several; --to-version names it already)")

    p = add("trials", "services.cli.admin:cmd_trials", "list the stored trials, newest first")
    p.add_argument("--vehicle", help="only this vehicle's trials")
    p.add_argument("--kind", choices=("calibration", "out_and_back", "validation", "mission"),
                   help="only trials of this kind")
    p.add_argument("--since", help="only trials starting at or after this time (ISO-8601 UTC, e.g. 2026-01-31 or "
                   "2026-01-31T12:00:00Z)")
    p.add_argument("--until", help="only trials starting at or before this time (ISO-8601 UTC, e.g. 2026-01-31 "
                   "or 2026-01-31T12:00:00Z)")
    p.add_argument("--limit", type=int, default=50)
    p.add_argument("--ids", action="store_true", help="print only the ids, newest first, one a line (for scripts: "
                   "magcal report \"$(magcal runs --vehicle AUV-01 --limit 1 --ids)\" -o run.html)")

    p = add("runs", "services.cli.admin:cmd_runs", "list the calibration runs, newest first")
    p.add_argument("--vehicle", help="only this vehicle's runs")
    p.add_argument("--status", choices=("running", "succeeded", "rejected", "failed"),
                   help="only runs that ended so (or are still running)")
    p.add_argument("--since", help="only runs started at or after this time (ISO-8601 UTC, e.g. 2026-01-31 or "
                   "2026-01-31T12:00:00Z)")
    p.add_argument("--until", help="only runs started at or before this time (ISO-8601 UTC, e.g. 2026-01-31 or "
                   "2026-01-31T12:00:00Z)")
    p.add_argument("--limit", type=int, default=50)
    p.add_argument("--ids", action="store_true", help="print only the ids, newest first, one a line (for scripts: "
                   "magcal report \"$(magcal runs --vehicle AUV-01 --limit 1 --ids)\" -o run.html)")

    p = add("simulate", "services.cli.simulate:cmd_simulate",
            "write a sample set of one vehicle's logs (spin test, out-and-back, "
            "validation as CSV and ArduPilot .BIN, mission) to try magcal on")
    p.add_argument("--scenario", default="axis-aligned", choices=tuple(SCENARIOS),
                   help="axis-aligned: the paper's sensor errors, still water; steel-hull: soft iron, "
                   "misalignment, an under-way field, AHRS bias and a current; surface: a surface vessel with "
                   "GPS throughout, never diving (default axis-aligned)")
    p.add_argument("-o", "--output", required=True, help="folder to write the files into (created)")
    p.add_argument("--vehicle", default="AUV-01", help="vehicle id written into the logs (default AUV-01)")
    p.add_argument("--seed", type=int, default=1, help="seed of every random draw: the same seed, the same files "
                   "(default 1)")
    p.add_argument("--rate-hz", type=float, default=10.0, help="sample rate of the logs [Hz] (default 10)")

    p = add("sql", "services.cli.sql:cmd_sql",
            "query the calibration history (the analytics copy, never the live catalog): a SQL "
            "query, an interactive DuckDB shell, or the copy's path for notebooks (docs/queries.md)")
    p.add_argument("query", nargs="?", help="one SQL statement on the views (versions, published, runs, run_steps, "
                   "trials, drift_checks, samples) and the tables in schema raw; none: an interactive shell")
    p.add_argument("--csv", action="store_true", help="CSV with a header line on stdout")
    p.add_argument("--path", action="store_true", help="print the analytics copy's path (open it read-only)")

    p = add("min-level", "services.cli.admin:cmd_min_level",
            "show or set a vehicle's lowest calibration level for automatic processing "
            "(spin < backstep < swing; default swing, the whole method)")
    p.add_argument("--vehicle", required=True)
    p.add_argument("--set", choices=LEVELS,
                   help="the level to set: spin calibrates each new spin test from the spin test alone; backstep "
                        "calibrates a trial set without GPS course on its out-and-back run without the swing")
    p.add_argument("--reason", help="why (kept with the setting; required with --set)")

    p = add("segments", "services.cli.segments:cmd_segments",
            "propose the trial windows of a whole log: spin test, out-and-back run, "
            "survey legs (stores nothing)")
    p.add_argument("file")
    p.add_argument("--compass", type=int, help="compass instance of an ArduPilot log, 0-based (default: the first)")
    p.add_argument("--site", metavar="LAT,LON", help="where a log without GPS was recorded (as ingest --site)")
    p.add_argument("--start", metavar="ISO-8601", help="UTC time of the first sample of a boot-clock log")

    p = add("up", "services.cli.up:cmd_up",
            "run the whole service on this machine: a Prefect server, the worker, the API and "
            "the inbox watcher; Ctrl-C or SIGTERM stops them all")
    p.add_argument("--host", help="address the API listens on (default MAGCAL_API_HOST, 127.0.0.1)")
    p.add_argument("--port", type=int, help="port of the API (default MAGCAL_API_PORT, 8000)")
    p.add_argument("--prefect-port", type=int, help="port of the Prefect server on 127.0.0.1 (default: a free one)")
    p.add_argument("--inbox", help="folder the watcher polls (default <home>/inbox)")
    p.add_argument("--interval", type=float, default=2.0, help="seconds between the watcher's polls (default 2)")
    p.add_argument("--no-prefect-ui", dest="prefect_ui", action="store_false",
                   help="do not serve Prefect's web UI (starts a little faster)")

    fill_missing_help(parser)
    return parser


def add_log_options(p) -> None:
    """``ingest``'s options for a log without position or UTC clock, its windows and segments."""
    p.add_argument("--site", metavar="LAT,LON",
                   help="where a log without GPS was recorded, decimal degrees; refused when the log's own positions "
                        "are more than 50 km from it")
    p.add_argument("--start", metavar="ISO-8601",
                   help="UTC time of the first sample of a log whose clock counts from boot (no GPS time)")
    p.add_argument("--since", metavar="T", help="ingest only the window from T: an ISO-8601 UTC time, or +SECONDS "
                   "after the log's first sample; each window is its own trial")
    p.add_argument("--until", metavar="T", help="ingest only the window up to T (as --since)")
    p.add_argument("--segments", action="store_true",
                   help="ingest each window `magcal segments FILE` proposes as its own trial of its kind")


__all__ = ["build_parser", "add_log_options", "LEVELS", "SCENARIOS"]
