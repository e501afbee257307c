"""The one store-to-report adapter (issue 14 item 4): what each report needs from the store.

``magcal report`` and the demo (through :mod:`fleet.report_pages`, which draws them) and the
API (services/api/reports.py) all build their reports through these functions, so they show the
same runs, trials, versions, drift checks and audit entries, with the same limits.

A trial whose Parquet file is damaged (truncated, overwritten, a bad footer) must not cost the
engineer the report, nor be reported as "no coefficients were produced": the report names the
damaged file (home-relative) and what to do.

Never imports Prefect (``magcal report`` is a read-only command).
May import: storage, the standard library (never reports: the API imports this module at its start).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field

from storage.redact import home_relative

log = logging.getLogger("magcal.reports")

_TRIAL_ID = re.compile(r"^t_[0-9a-f]{16}$")

#: The most drift checks a vehicle's history report shows (newest first).
HISTORY_DRIFT_LIMIT = 10_000


def run_trial_ids(run: dict) -> dict[str, str]:
    """kind → trial id of the trials a run used, as recorded in its inputs (``{"trials": {...}}``)."""
    mapping = (run.get("inputs") or {}).get("trials") or {}
    return {kind: tid for kind, tid in mapping.items() if isinstance(tid, str) and _TRIAL_ID.match(tid)}


def load_run_trials(store, run: dict) -> tuple[dict, dict[str, str]]:
    """(kind → TrialData, kind → why that trial cannot be read) for a run's trials.

    The reasons carry the trial id and its data file relative to the store's home."""
    trials, unreadable = {}, {}
    for kind, trial_id in run_trial_ids(run).items():
        try:
            trials[kind] = store.trials.load(trial_id)
        except Exception as e:  # a report of what exists beats no report
            reason = home_relative(str(e), store.home)
            log.warning("run %s: trial %s cannot be loaded for the report: %s", run.get("run_id"), trial_id, reason)
            unreadable[kind] = reason
    return trials, unreadable


@dataclass
class RunReportSources:
    """A run's record (errors home-relative), its trials, which cannot be read, and its version."""

    run: dict
    trials: dict = field(default_factory=dict)
    unreadable: dict = field(default_factory=dict)
    document: dict | None = None

    @property
    def finished(self) -> bool:
        return self.run.get("status") != "running"


def run_report_sources(store, run_id: str, *, trials: bool = True) -> RunReportSources:
    """What the run report of ``run_id`` is drawn from (``trials=False``: the record only)."""
    run = store.runs.get(run_id)
    if run.get("error"):  # runs recorded before the store made paths home-relative
        run = dict(run, error=home_relative(run["error"], store.home))
    document = None
    if run.get("version") is not None:
        try:
            document = store.versions.get(run["vehicle_id"], run["version"])
        except Exception:  # the report of a run whose version is gone still shows the run
            document = None
    loaded, unreadable = load_run_trials(store, run) if trials else ({}, {})
    return RunReportSources(run, loaded, unreadable, document)


def history_report_args(store, vehicle_id: str) -> tuple:
    """(vehicle_id, versions, drift checks, audit entries) for ``reports.history``."""
    drift, _ = store.drift.list(vehicle_id, limit=HISTORY_DRIFT_LIMIT)
    return vehicle_id, store.versions.list(vehicle_id), drift, store.versions.audit_log(vehicle_id)


__all__ = ["RunReportSources", "run_report_sources", "history_report_args", "load_run_trials", "run_trial_ids",
           "HISTORY_DRIFT_LIMIT"]
