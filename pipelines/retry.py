"""Which failures are worth a retry: transient storage errors (a lock held, an I/O hiccup) only.

A gate failure is not an exception at all; a calibration refusal (CalibrationError), a log that
breaks the contract (IngestError), a missing or conflicting record are the data's fault and
would fail again. May import: storage.errors, the standard library (duckdb lazily).
"""

from __future__ import annotations

import duckdb
from calibration.errors import CalibrationError
from storage.errors import (ConflictError, IngestError, InvalidDocumentError, InvalidIdentifierError,
                            NotFoundError, StoreError)

#: Retry delays of storage I/O [s]: backoff, three attempts after the first.
RETRY_DELAYS_S = [0.5, 2.0, 5.0]

_PERMANENT_STORE_ERRORS = (IngestError, NotFoundError, ConflictError, InvalidIdentifierError, InvalidDocumentError)
_PERMANENT_OS_ERRORS = (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError)


def _causes(exc: BaseException):
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        yield exc
        exc = exc.__cause__ or exc.__context__


def is_transient(exc: BaseException | None) -> bool:
    """True for an error a retry may cure: a StoreError caused by a DuckDB I/O (lock) error or an
    OS-level I/O error, or such an OS error itself. Never for CalibrationError or IngestError."""
    if exc is None:
        return False
    if isinstance(exc, (CalibrationError, ValueError, _PERMANENT_STORE_ERRORS, _PERMANENT_OS_ERRORS)):
        return False
    if isinstance(exc, OSError):
        return True
    if not isinstance(exc, StoreError):
        return False
    try:
        io_types = (duckdb.IOException, OSError)
    except ImportError:  # pragma: no cover
        io_types = (OSError,)
    return any(isinstance(c, io_types) and not isinstance(c, _PERMANENT_OS_ERRORS) for c in _causes(exc))


def retry_condition(task, task_run, state) -> bool:
    """Prefect ``retry_condition_fn``: retry a failed task run only when its error is transient."""
    try:
        exc = state.result(raise_on_failure=False)
    except BaseException as e:  # a result that cannot be read: look at that error instead
        exc = e
    return is_transient(exc if isinstance(exc, BaseException) else None)
