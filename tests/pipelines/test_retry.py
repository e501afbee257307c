"""Retries: transient storage errors only, never a calibration refusal or a bad log."""

from __future__ import annotations

import duckdb
import pytest
from prefect import flow, task

from calibration.errors import CalibrationError, InsufficientExcitationError
from pipelines.retry import is_transient
from pipelines.tasks import TASK_OPTIONS
from storage.errors import ConflictError, IngestError, NotFoundError, StoreError


def _store_error_from_lock() -> StoreError:
    try:
        try:
            raise duckdb.IOException("IO Error: Could not set lock on file")
        except duckdb.IOException as e:
            raise StoreError("catalog cannot be opened") from e
    except StoreError as e:
        return e


def test_classification():
    assert is_transient(_store_error_from_lock())
    assert is_transient(OSError(5, "Input/output error"))
    assert not is_transient(CalibrationError("no legs"))
    assert not is_transient(InsufficientExcitationError("z", axis="z", excitation=0.01))
    assert not is_transient(IngestError("text in a number column", file="x.csv", column="mag_x", row=1))
    assert not is_transient(NotFoundError("no trial"))
    assert not is_transient(ConflictError("already published"))
    assert not is_transient(StoreError("trial kind must be one of ..."))
    assert not is_transient(FileNotFoundError("x"))
    assert not is_transient(None)


def _counting_flow(error_factory, fail_times: int):
    calls = {"n": 0}
    options = dict(TASK_OPTIONS, retry_delay_seconds=0)

    @task(**options)
    def step():
        calls["n"] += 1
        if calls["n"] <= fail_times:
            raise error_factory()
        return "ok"

    @flow
    def run():
        return step()

    return run, calls


def test_transient_store_error_is_retried():
    run, calls = _counting_flow(_store_error_from_lock, fail_times=2)
    assert run() == "ok"
    assert calls["n"] == 3


@pytest.mark.parametrize("factory", [lambda: CalibrationError("the spin test is too poor"),
                                     lambda: IngestError("bad", file="f.csv")])
def test_refusals_are_never_retried(factory):
    run, calls = _counting_flow(factory, fail_times=1)
    with pytest.raises((CalibrationError, IngestError)):
        run()
    assert calls["n"] == 1
