"""Prefect around the application's services: every stage of a service run as one task.

A flow (:mod:`pipelines.flows`) opens the store once and hands its service (for a calibration,
:class:`fleet.calibration_run.CalibrationRun`) :func:`as_task` as the ``stage`` of its run: each
stage — resolve the inputs, start the run, load the trials, every step of the level, store the
version or the refusal — then runs as one Prefect task named after it, with the retries, the UI
and the logs Prefect gives, and nothing of the method.

Prefect settings common to every task: no result persistence and no input hashing
(``persist_result=False``, ``cache_policy=NONE``: a calibration's state holds the trials' arrays,
which must neither be hashed nor written), retries with backoff for transient storage errors only
(:mod:`pipelines.retry`).

May import: calibration, storage, fleet, prefect, the standard library.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable

from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)

from prefect import get_run_logger, task
from prefect.cache_policies import NONE
from prefect.utilities.annotations import quote

from calibration.errors import CalibrationError
from pipelines.retry import RETRY_DELAYS_S, retry_condition
from storage.paths import resolve_home
from storage.store import Store

#: Keyword arguments of every task.
TASK_OPTIONS = dict(retries=len(RETRY_DELAYS_S), retry_delay_seconds=RETRY_DELAYS_S, retry_condition_fn=retry_condition,
                    persist_result=False, cache_policy=NONE)


def as_task(name: str, function: Callable) -> Callable:
    """The ``stage`` of a service run inside a flow: ``function`` called as a Prefect task
    named ``name``. Its arguments are handed over as they are (``quote``: Prefect would
    otherwise walk them for futures — a calibration's state holds every trial and every step's
    result, ~50 ms a task)."""
    stage_task = task(function, name=name, **TASK_OPTIONS)

    def call(*args):
        return stage_task(*(quote(a) for a in args))

    return call


def open_store(home) -> Store:
    """The store of a flow, opened once at its start (its recovery scan, ~40 ms) and handed to
    its service."""
    return Store.open(resolve_home(home))


@contextlib.contextmanager
def timed_step(name: str, detail: str = ""):
    """Log a task's start and its duration (the run logger)."""
    logger = get_run_logger()
    logger.info("%s: started%s", name, f" ({detail})" if detail else "")
    t0 = time.perf_counter()
    try:
        yield
    except CalibrationError as e:
        logger.warning("%s: refused after %.2f s: %s", name, time.perf_counter() - t0, e)
        raise
    logger.info("%s: done in %.2f s", name, time.perf_counter() - t0)


def home_str(home) -> str:
    return str(resolve_home(home))


__all__ = ["TASK_OPTIONS", "as_task", "open_store", "timed_step", "home_str"]
