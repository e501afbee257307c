"""What a run report needs from the store: the run's trials, and which of them cannot be read.

A trial whose Parquet file is damaged (truncated, overwritten, a bad footer) must not cost the
engineer the report, nor be reported as "no coefficients were produced": the report names the
damaged file (home-relative) and what to do. Shared by the API and ``magcal report``.

May import: storage, the standard library.
"""

from __future__ import annotations

import logging
import re

from storage.redact import home_relative

log = logging.getLogger("magcal.reports")

_TRIAL_ID = re.compile(r"^t_[0-9a-f]{16}$")


def run_trial_ids(run: dict) -> dict[str, str]:
    """kind → trial id of the trials a run used, as recorded in its inputs."""
    inputs = run.get("inputs") or {}
    mapping = inputs.get("trials") if isinstance(inputs.get("trials"), dict) else inputs
    return {kind: tid for kind, tid in mapping.items() if isinstance(tid, str) and _TRIAL_ID.match(tid)}


def load_run_trials(store, run: dict) -> tuple[dict, dict[str, str]]:
    """(kind → TrialData, kind → why that trial cannot be read) for a run's trials.

    The reasons carry the trial id and its data file relative to the store's home."""
    trials, unreadable = {}, {}
    for kind, trial_id in run_trial_ids(run).items():
        try:
            trials[kind] = store.load_trial(trial_id)
        except Exception as e:  # a report of what exists beats no report
            reason = home_relative(str(e), store.home)
            log.warning("run %s: trial %s cannot be loaded for the report: %s", run.get("run_id"), trial_id, reason)
            unreadable[kind] = reason
    return trials, unreadable


__all__ = ["load_run_trials", "run_trial_ids"]
