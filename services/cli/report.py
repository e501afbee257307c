"""``magcal report RUN_ID | --vehicle V | --fleet -o FILE``: one self-contained HTML page of a
calibration run, a vehicle's history or the fleet, built through the one store-to-report adapter
(:mod:`fleet.report_sources`) the API and the demo use too, drawn by :mod:`fleet.report_pages`.

May import: fleet.report_pages, reports, services.cli (common, exits), the standard library.
"""

from __future__ import annotations

from pathlib import Path

from fleet.report_pages import (fleet_report_html_from_store, history_report_html_from_store,
                                    run_report_html_from_store)
from reports import write_report
from services.cli import common as cli_common
from services.cli.exits import EXIT_OK


def report_html(store, args) -> str:
    """The HTML of the report asked for (run, vehicle history or fleet)."""
    if args.fleet:
        return fleet_report_html_from_store(store)
    if args.vehicle:
        cli_common.known_vehicle(store, args.vehicle)
        return history_report_html_from_store(store, args.vehicle)
    if not args.run_id:
        raise ValueError("name a run (magcal report RUN_ID), or give --vehicle ID or --fleet")
    return run_report_for(store, args.run_id)


def run_report_for(store, run_id: str) -> str:
    """The HTML of run ``run_id``'s report, as ``magcal report RUN_ID`` writes it."""
    return run_report_html_from_store(store, run_id)


def cmd_report(args, out) -> int:
    store = cli_common.existing_store(args)
    if args.vehicle and not args.fleet:
        cli_common.known_vehicle(store, args.vehicle)
    html = report_html(store, args)
    out.status("writing the report")
    path = write_report(html, args.output)
    out.result({"report": str(Path(path).absolute())}, f"wrote {path}")
    return EXIT_OK


__all__ = ["cmd_report", "report_html", "run_report_for"]
