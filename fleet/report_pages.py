"""The reports drawn from a store: a run's page and figures, a vehicle's history, the fleet.

What each report needs from the store is :mod:`fleet.report_sources`' (the API reads it too,
and draws with :mod:`reports` itself); this module draws it with :mod:`reports` (matplotlib), for
``magcal report`` (services/cli/report.py) and the demo (pipelines/demo.py). The API never
imports it, so its start loads no matplotlib.

Never imports Prefect (``magcal report`` is a read-only command).
May import: fleet.report_sources, reports, the standard library.
"""

from __future__ import annotations

from fleet.report_sources import history_report_args, run_report_sources
from reports.fleet import fleet_report_html
from reports.history import history_report_html
from reports.run_report import run_figures, run_report_html


def run_report_html_from_store(store, run_id: str) -> str:
    """The run report (HTML) of a stored run."""
    s = run_report_sources(store, run_id)
    return run_report_html(s.run, s.trials, document=s.document, unreadable=s.unreadable)


def run_figures_from_store(store, run_id: str) -> dict[str, bytes]:
    """The run report's figures (name → PNG) of a stored run."""
    s = run_report_sources(store, run_id)
    return run_figures(s.run, s.trials)


def history_report_html_from_store(store, vehicle_id: str) -> str:
    """The history report (HTML) of a vehicle."""
    return history_report_html(*history_report_args(store, vehicle_id))


def fleet_report_html_from_store(store) -> str:
    """The fleet report (HTML)."""
    return fleet_report_html(store.fleet_summary())


__all__ = ["run_report_html_from_store", "run_figures_from_store", "history_report_html_from_store",
           "fleet_report_html_from_store"]
