"""Exceptions of the store: one base type, a few specific ones, each message one line to act on.

Driver errors (DuckDB, pyarrow, the file system) are re-raised as these with a hint; callers
(API, CLI, flows) catch :class:`StoreError` or one of its subclasses and show ``str(e)``.

Every type has a stable ``code`` (for scripts, tests and the API's problem ``code``) and, where
the refusal has them, the ``value`` refused and the ``limit`` it broke (None otherwise), as
:class:`calibration.errors.CalibrationError` has.

May import: the standard library.
"""

from __future__ import annotations


class StoreError(Exception):
    """Something in the store went wrong; the message says what and what to do about it."""

    code = "store_error"
    #: The value refused and the limit it broke, where the refusal has them.
    value = None
    limit = None


class IngestError(StoreError, ValueError):
    """A trial log breaks the docs/trial-log.md contract and was refused; nothing was stored.

    Attributes
    ----------
    file : str — the file (or source name) that was refused
    column : str or None — the offending column, where one applies
    row : int or None — the first offending data row, 1-based (row 1 is the first row after
        the CSV header, or the first row of a Parquet file)
    value : object or None — the offending value as read
    problem : str — what is wrong, in words
    code : str — a stable name of the refusal, for scripts and tests (``ingest_refused`` unless
        a more specific one applies: ``log_truncated``, ``field_units_implausible``…)
    """

    code = "ingest_refused"

    def __init__(self, problem: str, *, file: str, column: str | None = None,
                 row: int | None = None, value=None, hint: str | None = None, code: str | None = None):
        if code is not None:
            self.code = str(code)
        self.file = file
        self.column = column
        self.row = row
        self.value = value
        self.problem = problem
        where = [f"{file}:"]
        if column is not None:
            where.append(f"column {column!r}")
        if row is not None:
            where.append(f"data row {row}")
        if value is not None:
            where.append(f"value {value!r}")
        text = " ".join(where[:1]) + (" " + ", ".join(where[1:]) + ":" if len(where) > 1 else "")
        message = f"{text} {problem}"
        if hint:
            message += f" ({hint})"
        super().__init__(message)


class NotFoundError(StoreError, LookupError):
    """The vehicle, trial, run, version or token asked for does not exist."""

    code = "not_found"


class UnknownVehicleError(NotFoundError):
    """The store holds no vehicle of that id (:func:`storage.vehicles.known_vehicle`, the one
    check). ``value`` is the id asked for, ``suggestion`` the known id it was probably meant
    to be (None when none is close)."""

    code = "unknown_vehicle"

    def __init__(self, message: str, *, vehicle_id: str, suggestion: str | None = None):
        super().__init__(message)
        self.value = vehicle_id
        self.suggestion = suggestion


class ConflictError(StoreError):
    """The request contradicts what the store holds (for example publishing a published version)."""

    code = "conflict"


class InvalidIdentifierError(StoreError, ValueError):
    """A vehicle id, trial id or file name is not acceptable (it could escape the store's folder)."""

    code = "invalid_identifier"


class InvalidDocumentError(StoreError, ValueError):
    """A coefficient document lacks a field a vehicle needs, or holds an impossible value.

    ``code`` and ``field`` are those of :class:`calibration.document.CoefficientDocumentError`
    (``document_field_invalid`` and ``bias``, …).
    """

    code = "document_field_invalid"

    def __init__(self, message: str, *, code: str | None = None, field: str | None = None):
        super().__init__(message)
        if code is not None:
            self.code = str(code)
        self.field = field


class CatalogMissingError(StoreError):
    """The catalog file is gone but the store still holds trials, published documents or tokens.

    Opening would start an empty catalog beside data it does not describe; the store refuses
    instead and names the fix (``magcal store repair``). Nothing is deleted.
    """

    code = "catalog_missing"


class CatalogDamagedError(StoreError):
    """The catalog file exists but is not a readable DuckDB database (empty, bad header, truncated)."""

    code = "catalog_damaged"


class CatalogNewerError(StoreError):
    """The catalog was written by a newer magcal (its schema version is past this code's
    migrations): every command refuses it, ``store check`` and ``store repair`` too, rather than
    read or rebuild what it does not know."""

    code = "catalog_newer"


class InvalidUnitsError(StoreError, ValueError):
    """A units value is not one of the accepted spellings (see :mod:`storage.units`)."""

    code = "invalid_units"


class UnitsNotConvertibleError(StoreError, ValueError):
    """Readings in one units cannot be turned into a document's (counts against a physical unit,
    two different counts, or a physical unit against a document that does not say its units).

    Attributes: ``value`` — the readings' units, ``units`` — (the readings', the document's; None
    when it says none)."""

    code = "units_not_convertible"

    def __init__(self, message: str, *, given: str, fitted: str | None):
        super().__init__(message)
        self.value = given
        self.units = (given, fitted)


class UnitsMismatchError(ConflictError):
    """A calibration's trials are in units that cannot be fitted together (counts with a
    physical unit, or the counts of two sensors); refused before any fit.

    Attributes: ``units`` — the two units, ``trial_ids`` — the two trials.
    """

    code = "units_mismatch"

    def __init__(self, message: str, *, units: tuple[str, str], trial_ids: tuple[str, str]):
        super().__init__(message)
        self.units = units
        self.trial_ids = trial_ids
