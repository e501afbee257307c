"""Reading, checking and staging trial logs (docs/trial-log.md) — streamed, vectorised, nothing left on refusal.

A file is read in chunks (CSV: byte ranges cut at line ends, each parsed by pyarrow's
multi-threaded reader; Parquet: record batches), every chunk is converted to the canonical
schema of :mod:`storage.schema` and checked with numpy (the last time of the previous chunk
carries the "strictly increasing" check across chunks), and written to a staging Parquet file
by a background thread while the next chunk is parsed. The file's bytes are hashed as they
are read. The result is a :class:`StagedTrial` in a private staging folder; the store moves it
into the dataset and catalogues it (:mod:`storage.store`). On any refusal the staging folder is
removed and :class:`storage.errors.IngestError` names the file, column, data row and value.

May import: calibration (constants), storage (errors, units, log_checks, its helpers), pyarrow, numpy,
the standard library.
"""

from __future__ import annotations

import csv
import difflib
import hashlib
import io
import json
import os
import re
import shutil
from concurrent.futures import ThreadPoolExecutor
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv
import pyarrow.parquet as pq

from storage import _faults
from storage.atomic import fsync_path
from calibration.trial import is_current_column
from storage.currents import check_current_columns
from storage.errors import IngestError
from storage.log_options import BOOT_CLOCK_BEFORE_S, NO_OPTIONS, LogOptions, iso_us, trial_site, windowed_hash
from storage.log_checks import Site, field_units_check, sensor_health
from storage.units import parse_units
from storage.schema import (COMPRESSION, COMPRESSION_LEVEL, FALSE_VALUES, FLOAT_COLUMNS, NULL_VALUES,
                            RANGE_LIMITS, REQUIRED_COLUMNS, TIME_TYPE, TRIAL_COLUMNS, TRIAL_SCHEMA,
                            TRUE_VALUES, WRAPPED_COLUMNS)

#: Bytes of CSV parsed at a time; memory stays a small multiple of this [bytes].
CSV_CHUNK_BYTES = 16 << 20
#: Rows per record batch read from Parquet.
PARQUET_BATCH_ROWS = 524_288
#: Float epoch seconds must fall in 1970-01-01 .. 2100-01-01 (catches milliseconds by mistake) [s].
EPOCH_S_RANGE = (0.0, 4_102_444_800.0)

PARQUET_MAGIC = b"PAR1"
#: The canonical schema before the checks (time may still hold nulls, which the checker reports).
_CONFORMED_SCHEMA = TRIAL_SCHEMA.set(0, TRIAL_SCHEMA.field("time").with_nullable(True))
DATA_FILE = "part-0.parquet"
#: Key of the Parquet footer's key-value metadata holding what the catalog knows of the trial
#: (JSON, see :func:`trial_file_facts`), so a lost catalog can be rebuilt from the files.
TRIAL_METADATA_KEY = "magcal.trial"
TRIAL_METADATA_FORMAT = "magcal.trial/1"


@dataclass(frozen=True)
class StagedTrial:
    """A checked trial log written to a staging folder, not yet visible in the store."""

    staging_dir: Path
    content_sha256: str
    n_rows: int
    start_us: int
    end_us: int
    site_lat_deg: float | None
    site_lon_deg: float | None
    columns_present: tuple[str, ...]
    file_sha256: str | None = None  # of the staged part-0.parquet, as it will be stored
    #: Columns beyond the contract, kept in the stored Parquet: (name, Arrow type) in file order.
    extra_columns: tuple[tuple[str, str], ...] = ()
    #: What the whole-log checks (storage.log_checks) found: warnings for the trial's metadata,
    #: and its ``field_check`` (median |H| against the IGRF); see :func:`with_check_results`.
    check_warnings: tuple = ()
    field_check: dict | None = None
    #: The units check's refusal, raised by the store after it has looked for the same file
    #: already stored (a stored log given again in other units is that conflict, not this).
    field_refusal: IngestError | None = None

    @property
    def data_file(self) -> Path:
        return self.staging_dir / DATA_FILE


# --------------------------------------------------------------------------------------------
# Column names


#: Names an extra column cannot keep: the samples view and the hive layout add these.
RESERVED_NAMES = ("vehicle", "trial", "vehicle_id", "trial_id")


def stored_column_names(names) -> list[str]:
    """The names columns are stored under: contract columns as they are; an extra column as it
    is, except an empty name (a pandas index, a trailing comma) → ``unnamed_<position>`` and a
    name the store itself adds (:data:`RESERVED_NAMES`) → ``<name>_src``."""
    out = []
    for i, name in enumerate(names):
        name = name.strip() if isinstance(name, str) else str(name)
        if not name:
            name = f"unnamed_{i}"
        elif name in RESERVED_NAMES:
            name = f"{name}_src"
        out.append(name)
    return out


#: Checks of specific extra columns, in order: (matches(stored name) -> bool, check(array, name,
#: label, row_offset) -> array). A check may convert the column (its result is stored, and its
#: type fixed for the file like any extra column's) or raise IngestError naming the data row.
EXTRA_COLUMN_CHECKS: list = []


def register_extra_column_check(matches, check) -> None:
    """Hook a validation of specific channels (thruster currents, say) into every ingest.

    matches : callable(stored column name) -> bool; check : callable(pa.Array, name, label,
    row_offset) -> pa.Array, called on every batch of a matching extra column.
    """
    EXTRA_COLUMN_CHECKS.append((matches, check))


def extra_column_names(names) -> list[str]:
    """The stored names of the columns that are not in the contract, in file order."""
    return [n for n in stored_column_names(names) if n not in TRIAL_COLUMNS]


#: Required columns a log may leave out when the caller gives its site (``--site``, issue 24).
POSITION_COLUMNS = ("lat_deg", "lon_deg")


def csv_fields(line: str, label: str, where: str) -> list[str]:
    """The fields of one CSV ``line`` (Python's csv module), an IngestError naming ``where`` (the
    line) when the module refuses it — a field past its limit of 131,072 characters (issue 25
    item 7) — never quoting the line."""
    try:
        return next(csv.reader([line]), [])
    except csv.Error as e:
        detail = "a field is longer than 131,072 characters" if "field limit" in str(e) else "it is not valid CSV"
        raise IngestError(f"{where}: {detail}; a trial log's fields are numbers, times and short names",
                          file=label) from e


def check_column_names(names: list[str], label: str, *, site_given: bool = False) -> None:
    """Refuse duplicate, miscapitalised and missing contract columns, naming them.

    Columns beyond the contract are accepted (kept in the stored trial), except one that is a
    contract column's name in other capitals while that column is absent (``mag_Y``): that is
    a misspelling, not a channel of its own. With ``site_given`` (``--site``) a log without
    ``lat_deg``/``lon_deg`` is accepted: the given site stands for its position.
    """
    names = stored_column_names(names)
    one_field = names[0] if len(names) == 1 else ""
    other_separator = ";" in one_field or "\t" in one_field
    candidates = set(one_field.replace("\t", ";").split(";")) if other_separator else set(names)
    # A first line without any contract column is no trial log — a token file, a .env — and may
    # be a secret: the refusal names the file and the line, never a character of it (issue 25 item 6).
    if names and not candidates & set(TRIAL_COLUMNS):
        raise IngestError("line 1: does not look like a trial log: its first line has none of the contract's "
                          f"columns ({', '.join(REQUIRED_COLUMNS)})", file=label)
    if other_separator:
        raise IngestError("the header looks separated by ';' or tabs; a trial log is comma-separated",
                          file=label, value=one_field[:80])
    seen = set()
    for name in names:
        if name in seen:
            raise IngestError("the column appears twice in the header", file=label, column=name)
        seen.add(name)
    absent = [c for c in TRIAL_COLUMNS if c not in seen]
    extras = [n for n in names if n not in TRIAL_COLUMNS]
    for name in extras:
        close = [c for c in absent if c.lower() == name.lower()]
        if close:
            raise IngestError("is a contract column's name in other capitals (docs/trial-log.md)", file=label,
                              column=name, hint=f"did you mean {close[0]!r}?")
    for name in REQUIRED_COLUMNS:
        if name not in seen and site_given and name in POSITION_COLUMNS:
            continue
        if name not in seen:
            if name in POSITION_COLUMNS and not difflib.get_close_matches(name, extras, n=1, cutoff=0.6):
                raise IngestError("required column is missing", file=label, column=name,
                                  hint="a log without positions needs --site LAT,LON, where it was recorded")
            close = difflib.get_close_matches(name, extras, n=1, cutoff=0.6)
            hint = (f"is {close[0]!r} meant to be it?" if close else
                    "the header has " + (", ".join(repr(n) for n in names) if names else "no columns"))
            raise IngestError("required column is missing", file=label, column=name, hint=hint)


# --------------------------------------------------------------------------------------------
# Conversion of any batch to the canonical schema


def _casts(arr: pa.Array, typ: pa.DataType) -> bool:
    try:
        pc.cast(arr, typ)
        return True
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return False


def _first_failure(arr: pa.Array, typ: pa.DataType) -> int | None:
    """Index of the first element that does not convert to ``typ`` (bisection, O(n) casts)."""
    if _casts(arr, typ):
        return None
    lo, hi = 0, len(arr)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _casts(arr.slice(lo, mid - lo), typ):
            lo = mid
        else:
            hi = mid
    return lo


def _py(value):
    return value.as_py() if isinstance(value, pa.Scalar) else value


def _cast_column(arr: pa.Array, name: str, typ: pa.DataType, label: str, row_offset: int) -> pa.Array:
    try:
        return pc.cast(arr, typ)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as e:
        index = _first_failure(arr, typ)
        kind = "a number" if pa.types.is_floating(typ) else "a boolean" if pa.types.is_boolean(typ) else str(typ)
        if index is None:
            raise IngestError(f"type {arr.type} cannot be read as {kind}: {e}", file=label, column=name) from e
        raise IngestError(f"is not {kind}", file=label, column=name, row=row_offset + index + 1,
                          value=_py(arr[index])) from e


def _time_column(arr: pa.Array, label: str, row_offset: int) -> pa.Array:
    """``time`` as timestamp[us, UTC] from a timestamp (naive means UTC), float seconds or text."""
    typ = arr.type
    if pa.types.is_timestamp(typ):
        if typ.unit != "us":
            arr = pc.cast(arr, pa.timestamp("us", tz=typ.tz), safe=False)
        return pc.cast(arr, TIME_TYPE)  # a naive timestamp is taken as UTC
    if pa.types.is_integer(typ) or pa.types.is_floating(typ) or pa.types.is_decimal(typ):
        seconds = pc.cast(arr, pa.float64()).to_numpy(zero_copy_only=False)
        bad = ~(np.isfinite(seconds) & (seconds >= EPOCH_S_RANGE[0]) & (seconds < EPOCH_S_RANGE[1]))
        bad &= ~np.isnan(seconds)  # missing times are reported by the checker
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise IngestError("is not a time in seconds since the Unix epoch between 1970 and 2100",
                              file=label, column="time", row=row_offset + i + 1, value=float(seconds[i]),
                              hint="milliseconds or a relative clock are not accepted")
        micros = np.rint(seconds * 1e6)
        mask = np.isnan(micros)
        return pa.array(np.where(mask, 0, micros).astype(np.int64), type=pa.int64(),
                        mask=mask if mask.any() else None).cast(TIME_TYPE)
    if pa.types.is_string(typ) or pa.types.is_large_string(typ):
        return _text_times(arr, label, row_offset)
    if pa.types.is_null(typ):
        return pa.nulls(len(arr), TIME_TYPE)
    raise IngestError(f"has type {typ}; expected a timestamp or float seconds since the Unix epoch",
                      file=label, column="time")


#: ISO-8601 times pyarrow parses natively into timestamp[ns]: up to 9 fractional digits, a zone
#: of ``Z``, ``±hh``, ``±hh:mm`` or ``±hhmm``, or none; ``T`` or a space between date and time.
NATIVE_TIME = re.compile(r"\d{4}-\d\d-\d\d[T ]\d\d:\d\d:\d\d(\.\d{1,9})?(?P<zone>Z|[+-]\d\d(:?\d\d)?)?")
_ZONE_AT_END = r"(Z|[+-]\d\d(:?\d\d)?)$"


def _text_times(arr: pa.Array, label: str, row_offset: int) -> pa.Array:
    """ISO-8601 text as timestamp[us, UTC], in every form tools write: ``T`` or a space, any
    number of fractional digits (beyond 9 — pyarrow's finest — they are cut), a zone of ``Z``,
    ``±hh``, ``±hh:mm``, ``±hhmm`` or none (taken as UTC)."""
    text = pc.utf8_trim_whitespace(arr)
    text = pc.replace_substring_regex(text, r"(\.\d{9})\d+", r"\1")
    zoned = pc.match_substring_regex(text, _ZONE_AT_END)
    text = pc.if_else(zoned, text, pc.binary_join_element_wise(text, "Z", ""))
    ns = pa.timestamp("ns", tz="UTC")
    try:
        times = pc.cast(text, ns)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as e:
        index = _first_failure(text, ns)
        raise IngestError("is not a time", file=label, column="time",
                          row=None if index is None else row_offset + index + 1,
                          value=None if index is None else _py(arr[index]),
                          hint="ISO-8601 such as 2021-06-01T14:00:00.25Z, or seconds since the Unix epoch") from e
    return pc.cast(times, TIME_TYPE, safe=False)


def _bool_column(arr: pa.Array, label: str, row_offset: int) -> pa.Array:
    typ = arr.type
    if pa.types.is_boolean(typ):
        return arr
    if pa.types.is_integer(typ) or pa.types.is_floating(typ):
        as_float = pc.cast(arr, pa.float64()).to_numpy(zero_copy_only=False)
        missing = np.isnan(as_float)
        return pa.array(np.nan_to_num(as_float) != 0, mask=missing if missing.any() else None)
    return _cast_column(arr, "gps_valid", pa.bool_(), label, row_offset)


def conform_batch(batch: pa.RecordBatch | pa.Table, label: str, row_offset: int,
                  extra_types: dict | None = None) -> pa.RecordBatch:
    """A batch with any column types, converted to :data:`storage.schema.TRIAL_SCHEMA`, followed
    by the batch's columns beyond the contract (their stored names: :func:`stored_column_names`).

    Absent optional float columns become null; an absent ``gps_valid`` becomes "a GNSS course
    is present". NaN becomes null. Conversion failures name the column and first data row.
    ``extra_types`` (stored name → Arrow type) casts the extra columns to the types the trial's
    first batch gave them, so every batch of a trial has one schema.
    """
    names = stored_column_names(batch.schema.names)
    n = batch.num_rows
    extras = [(i, name) for i, name in enumerate(names) if name not in TRIAL_COLUMNS]
    if n == 0:
        fields = [pa.field(name, (extra_types or {}).get(name, batch.schema.field(i).type)) for i, name in extras]
        return pa.RecordBatch.from_pylist([], schema=pa.schema(list(_CONFORMED_SCHEMA) + fields))

    def column(name):
        col = batch.column(names.index(name))
        return col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col

    arrays = [_time_column(column("time"), label, row_offset)]
    floats = {}
    for name in FLOAT_COLUMNS:
        if name in names:
            arr = column(name)
            if arr.type != pa.float64():
                arr = _cast_column(arr, name, pa.float64(), label, row_offset)
            values = arr.to_numpy(zero_copy_only=False)
            if arr.null_count != int(np.isnan(values).sum()):  # NaN present, not only nulls
                arr = pa.array(values, type=pa.float64(), from_pandas=True)
            if name in WRAPPED_COLUMNS and np.any((values < 0) | (values >= WRAPPED_COLUMNS[name])):
                values = np.mod(values, WRAPPED_COLUMNS[name])  # a heading of -90 or 450 is 270 or 90
                arr = pa.array(values, type=pa.float64(), from_pandas=True)
            floats[name] = (arr, values)
        else:
            floats[name] = (pa.nulls(n, pa.float64()), None)
    if "gps_valid" in names:
        valid = _bool_column(column("gps_valid"), label, row_offset)
    else:
        valid = pc.is_valid(floats["gps_course_deg"][0])
    for name in TRIAL_COLUMNS[1:]:
        arrays.append(valid if name == "gps_valid" else floats[name][0])
    if not extras:
        return pa.RecordBatch.from_arrays(arrays, schema=_CONFORMED_SCHEMA)
    fields = list(_CONFORMED_SCHEMA)
    for i, name in extras:
        arr = batch.column(i)
        arr = arr.combine_chunks() if isinstance(arr, pa.ChunkedArray) else arr
        for matches, check in EXTRA_COLUMN_CHECKS:
            if matches(name):
                arr = check(arr, name, label, row_offset)
        typ = (extra_types or {}).get(name, arr.type)
        if arr.type != typ:
            try:
                arr = pc.cast(arr, typ)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as e:
                index = _first_failure(arr, typ)
                raise IngestError(f"is not {typ} as in the first rows of this extra column", file=label, column=name,
                                  row=None if index is None else row_offset + index + 1,
                                  value=None if index is None else _py(arr[index]),
                                  hint="write the column with one type throughout, or leave it out") from e
        arrays.append(arr)
        fields.append(pa.field(name, typ))
    return pa.RecordBatch.from_arrays(arrays, schema=pa.schema(fields))


# --------------------------------------------------------------------------------------------
# Checks across batches


class TrialChecker:
    """Checks canonical batches in order and accumulates the trial's summary figures."""

    def __init__(self, label: str, *, keep_mag: bool = True):
        self.label = label
        self.n_rows = 0
        self.start_us: int | None = None
        self.end_us: int | None = None
        self._lat_sum = self._lon_sum = 0.0
        self._pos_count = 0
        # (n, 3) per batch, for the whole-log checks; not kept by the checker of a whole log cut
        # to a window, whose window's checker is the one the checks read
        self._keep_mag = keep_mag
        self._mag: list[np.ndarray] = []

    def check(self, batch: pa.RecordBatch) -> pa.RecordBatch:
        """Check one canonical batch; return it with ``time`` marked non-nullable."""
        offset = self.n_rows
        n = batch.num_rows
        time = batch.column(0)
        if time.null_count:
            i = int(np.flatnonzero(time.is_null().to_numpy(zero_copy_only=False))[0])
            raise IngestError("time is missing", file=self.label, column="time", row=offset + i + 1)
        t = time.cast(pa.int64()).to_numpy()
        if n:
            steps = np.diff(t, prepend=self.end_us if self.end_us is not None else t[0] - 1)
            if (steps <= 0).any():
                i = int(np.flatnonzero(steps <= 0)[0])
                previous = t[i - 1] if i > 0 else self.end_us
                raise IngestError(
                    f"time is not strictly increasing (the row before has {_iso(previous)})",
                    file=self.label, column="time", row=offset + i + 1, value=_iso(t[i]))
        for name, (low, high) in RANGE_LIMITS.items():
            values = batch.column(TRIAL_SCHEMA.get_field_index(name)).to_numpy(zero_copy_only=False)
            bad = (values < low) | (values > high)  # NaN compares False: missing is allowed
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise IngestError(f"is outside [{low:g}, {high:g}] degrees", file=self.label, column=name,
                                  row=offset + i + 1, value=float(values[i]))
        lat = batch.column(TRIAL_SCHEMA.get_field_index("lat_deg")).to_numpy(zero_copy_only=False)
        lon = batch.column(TRIAL_SCHEMA.get_field_index("lon_deg")).to_numpy(zero_copy_only=False)
        ok = np.isfinite(lat) & np.isfinite(lon)
        self._lat_sum += float(lat[ok].sum())
        self._lon_sum += float(lon[ok].sum())
        self._pos_count += int(ok.sum())
        if self._keep_mag:
            self._mag.append(np.column_stack([batch.column(TRIAL_SCHEMA.get_field_index(c)).to_numpy(
                zero_copy_only=False) for c in ("mag_x", "mag_y", "mag_z")]))
        if n:
            if self.start_us is None:
                self.start_us = int(t[0])
            self.end_us = int(t[-1])
        self.n_rows += n
        schema = TRIAL_SCHEMA if batch.num_columns == len(TRIAL_SCHEMA) else pa.schema(
            list(TRIAL_SCHEMA) + list(batch.schema)[len(TRIAL_SCHEMA):])
        return pa.RecordBatch.from_arrays(batch.columns, schema=schema)

    def finish(self) -> None:
        if self.n_rows == 0:
            raise IngestError("the file has no data rows", file=self.label)

    @property
    def site(self) -> tuple[float | None, float | None]:
        if self._pos_count == 0:
            return None, None
        return self._lat_sum / self._pos_count, self._lon_sum / self._pos_count

    @property
    def mag(self) -> np.ndarray:
        """mag_x/y/z of every row so far, shape (n_rows, 3) [sensor units]."""
        return np.concatenate(self._mag) if self._mag else np.empty((0, 3))


def _iso(micros) -> str:
    return str(np.datetime64(int(micros), "us")) + "Z"


# --------------------------------------------------------------------------------------------
# Staging


class _StagingWriter:
    """Writes canonical batches to ``<staging>/part-0.parquet`` on a background thread."""

    def __init__(self, staging_dir: Path):
        self.path = staging_dir / DATA_FILE
        self._writer = None  # opened with the first batch's schema (the contract + any extra columns)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="magcal-parquet")
        self._pending = None

    def _open(self, schema: pa.Schema) -> None:
        # Floats gain nothing from dictionaries; statistics on time let DuckDB skip row groups.
        self._writer = pq.ParquetWriter(self.path, schema, compression=COMPRESSION,
                                        compression_level=COMPRESSION_LEVEL, use_dictionary=False,
                                        write_statistics=["time"])

    def write(self, batch: pa.RecordBatch) -> None:
        if self._writer is None:
            self._open(batch.schema)
        if self._pending is not None:
            self._pending.result()  # at most one batch in flight: memory stays bounded
        self._pending = self._pool.submit(self._writer.write_batch, batch)

    def add_metadata(self, metadata: dict[str, str]) -> None:
        """Key-value metadata for the footer (call before :meth:`close`)."""
        if self._pending is not None:
            self._pending.result()
        self._writer.add_key_value_metadata(metadata)

    def close(self) -> None:
        try:
            if self._pending is not None:
                self._pending.result()
        finally:
            self._pool.shutdown(wait=True)
            if self._writer is None:
                self._open(TRIAL_SCHEMA)
            self._writer.close()
        fsync_path(self.path)

    def abort(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        try:
            if self._writer is not None:
                self._writer.close()
        except Exception:  # the staging folder is removed anyway
            pass


def trial_file_facts(facts: dict, staged: StagedTrial) -> dict:
    """What a stored trial file carries in its footer (:data:`TRIAL_METADATA_KEY`): the catalog's
    facts given by the store (vehicle_id, kind, units, source_name, ingested_at, metadata) and
    those found while staging (trial id, hash, rows, times [µs since the epoch and ISO], site)."""
    return dict(facts, format=TRIAL_METADATA_FORMAT, trial_id="t_" + staged.content_sha256[:16],
                content_sha256=staged.content_sha256, n_rows=staged.n_rows, start_us=staged.start_us,
                end_us=staged.end_us, start_time=_iso(staged.start_us), end_time=_iso(staged.end_us),
                site_lat_deg=staged.site_lat_deg, site_lon_deg=staged.site_lon_deg,
                columns_present=list(staged.columns_present))


def read_trial_file_facts(path: Path) -> dict | None:
    """The facts a stored trial file carries (see :func:`trial_file_facts`), or None for a file
    written before they were recorded. Raises OSError / pyarrow errors for an unreadable file."""
    metadata = pq.read_metadata(path).metadata or {}
    raw = metadata.get(TRIAL_METADATA_KEY.encode())
    return None if raw is None else json.loads(raw)


def clock_shift_us(first_us: int, options: LogOptions, label: str) -> int:
    """What to add to a log's times [µs]: ``--start`` minus the first sample for a clock that
    counts from boot (refused without ``--start``), 0 for a UTC clock (``--start`` refused)."""
    if first_us < BOOT_CLOCK_BEFORE_S * 1e6:
        if options.start_us is None:
            raise IngestError(f"time counts from boot (first sample at {first_us / 1e6:g} s), not UTC", file=label,
                              column="time", hint="give --start ISO-8601, the UTC time of the log's first sample")
        return int(options.start_us - first_us)
    if options.start_us is not None:
        raise IngestError(f"--start is for a log whose clock counts from boot; this log's times are UTC already "
                          f"(first sample {iso_us(first_us)})", file=label, hint="leave out --start")
    return 0


def _shifted(batch: pa.RecordBatch, shift_us: int) -> pa.RecordBatch:
    if not shift_us:
        return batch
    micros = pc.add(batch.column(0).cast(pa.int64()), pa.scalar(shift_us, pa.int64()))
    return batch.set_column(0, batch.schema.field(0), micros.cast(batch.schema.field(0).type))


def _in_window(batch: pa.RecordBatch, window_us: tuple[int | None, int | None]) -> pa.RecordBatch:
    lo, hi = window_us
    t = batch.column(0).cast(pa.int64()).to_numpy(zero_copy_only=False)
    keep = np.ones(t.shape, dtype=bool)
    if lo is not None:
        keep &= t >= lo
    if hi is not None:
        keep &= t <= hi
    return batch if keep.all() else batch.filter(pa.array(keep))


def with_check_results(metadata: dict, check_warnings, field_check: dict | None) -> dict:
    """The trial's metadata with what the whole-log checks found (a :class:`StagedTrial`'s
    ``check_warnings`` and ``field_check``): the warnings appended to ``warnings``."""
    out = dict(metadata)
    if check_warnings:
        out["warnings"] = list(metadata.get("warnings") or []) + list(check_warnings)
    if field_check is not None:
        out["field_check"] = field_check
    return out


def _whole_log_checks(checker: TrialChecker, label: str, facts: dict | None, site: Site | None):
    """Sensor health and units against the earth's field (storage.log_checks) on the whole log
    (the trial's rows), at the trial's ``site`` (:func:`storage.log_options.trial_site`: the log's
    own position, else the one given with ``--site``; None skips the units check): (rows to drop,
    warnings, field_check, the units check's refusal or None); raises the health checks' IngestError."""
    mag = checker.mag
    health = sensor_health(mag, label=label)
    kept = mag[~health.drop]
    kept = kept[np.all(np.isfinite(kept), axis=1)]
    median_field = float(np.median(np.linalg.norm(kept, axis=1))) if kept.size else float("nan")
    field_check, warnings, refusal = None, health.warnings, None
    if facts is not None and facts.get("units") is not None:
        when_s = (checker.start_us + checker.end_us) / 2e6
        try:
            field_check, skipped = field_units_check(median_field, parse_units(facts["units"]), site, when_s,
                                                     label=label)
        except IngestError as e:
            field_check, skipped, refusal = {"median_field": median_field, "status": "implausible"}, (), e
        warnings = warnings + skipped
    return health.drop, warnings, field_check, refusal


def _kept_rows(path: Path, keep: np.ndarray):
    """The batches of a staged file with only the rows where ``keep`` is True."""
    offset = 0
    for batch in pq.ParquetFile(path).iter_batches(batch_size=PARQUET_BATCH_ROWS):
        yield batch.filter(pa.array(keep[offset:offset + batch.num_rows]))
        offset += batch.num_rows


def stage_batches(batches, label: str, staging_dir: Path, *, content_sha256=None,
                  facts: dict | None = None, options: LogOptions | None = None, whole_log_checks: bool = True,
                  columns_present: tuple[str, ...] = ()) -> StagedTrial:
    """Conform, check and write an iterable of batches; ``content_sha256`` may be a callable
    evaluated after the batches are exhausted (the CSV reader hashes as it reads). ``facts``
    (the catalog's, from the store) go into the file's footer with those found here.
    ``options`` (:mod:`storage.log_options`): the whole log is checked, then moved onto UTC
    (``--start``) and cut to the window (``--since``/``--until``); the site is the log's own
    or the given one (:func:`storage.log_options.trial_site`).

    After the rows, the trial's samples are checked whole (:func:`_whole_log_checks`: sensor
    health, units against the earth's field at the site); samples a stuck or saturated axis
    spoils are then dropped by staging the kept rows again.
    """
    options = NO_OPTIONS if options is None else options
    checker = TrialChecker(label, keep_mag=not options.windowed)
    kept = TrialChecker(label) if options.windowed else checker  # the rows of the trial
    writer = _StagingWriter(staging_dir)
    present: tuple[str, ...] = columns_present
    extra_types = None
    shift_us = None
    window_us = (None, None)
    try:
        for raw in batches:
            if not present:
                present = tuple(c for c in TRIAL_COLUMNS if c in raw.schema.names)
            check_current_columns(raw, label, checker.n_rows)  # current channels: issue 16
            batch = conform_batch(raw, label, checker.n_rows, extra_types)
            if shift_us is None and batch.num_rows and batch.column(0).is_valid()[0].as_py():
                first_us = int(batch.column(0).cast(pa.int64())[0].as_py())
                shift_us = clock_shift_us(first_us, options, label)
                window_us = options.window_us(first_us + shift_us)
            batch = checker.check(_shifted(batch, shift_us or 0))
            if options.windowed:
                batch = kept.check(_in_window(batch, window_us))
            if extra_types is None:
                extra_types = {f.name: f.type for f in list(batch.schema)[len(TRIAL_SCHEMA):]}
            writer.write(batch)
            _faults.hook("ingest_mid_write", staging_dir.parent.parent)
        checker.finish()
        if kept.n_rows == 0:
            raise IngestError(f"the window {options.describe_window()} holds no samples: the log runs from "
                              f"{iso_us(checker.start_us)} to {iso_us(checker.end_us)}", file=label)
        digest = content_sha256() if callable(content_sha256) else content_sha256
        digest = windowed_hash(digest, options, window_us)
        site = trial_site(*kept.site, options.site, label)
        drop, check_warnings, field_check, refusal = (_whole_log_checks(kept, label, facts, site) if whole_log_checks
                                                      else (None, (), None, None))
        if drop is not None and drop.any():
            writer.close()
            unfiltered = staging_dir / f"unfiltered-{DATA_FILE}"
            os.replace(writer.path, unfiltered)
            # The rows are on UTC and in their window already: only the site goes on.
            staged = stage_batches(_kept_rows(unfiltered, ~drop), label, staging_dir, content_sha256=digest,
                                   facts=None if facts is None else dict(facts, metadata=with_check_results(
                                       facts.get("metadata") or {}, check_warnings, field_check)),
                                   options=LogOptions(site=options.site), whole_log_checks=False,
                                   columns_present=present)
            unfiltered.unlink()
            return dataclasses.replace(staged, check_warnings=check_warnings, field_check=field_check,
                                       field_refusal=refusal)
        lat, lon = (None, None) if site is None else (site.lat_deg, site.lon_deg)
        extras = tuple((name, str(typ)) for name, typ in (extra_types or {}).items())
        staged = StagedTrial(staging_dir, digest, kept.n_rows, kept.start_us, kept.end_us, lat, lon,
                             present, extra_columns=extras, check_warnings=check_warnings, field_check=field_check,
                             field_refusal=refusal)
        if facts is not None:
            footer = dict(facts, metadata=with_check_results(facts.get("metadata") or {}, check_warnings, field_check))
            writer.add_metadata({TRIAL_METADATA_KEY: json.dumps(trial_file_facts(footer, staged), sort_keys=True)})
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return dataclasses.replace(staged, file_sha256=_sha256_file(writer.path))


def _check_only(batches, label: str) -> TrialChecker:
    checker = TrialChecker(label)
    for raw in batches:
        checker.check(conform_batch(raw, label, checker.n_rows))
    checker.finish()
    return checker


# --------------------------------------------------------------------------------------------
# CSV


_COLUMN_ERROR = re.compile(r"In CSV column #(\d+): .*?CSV conversion error to ([^:]+): invalid value '(.*)'", re.S)
_FIELDS_ERROR = re.compile(r"Expected (\d+) columns, got (\d+)")


class _CsvReader:
    """Yields record batches of a CSV file, chunk by chunk, hashing every byte read."""

    def __init__(self, path: Path, label: str, chunk_bytes: int | None = None, *, site_given: bool = False):
        self.path = path
        self.site_given = site_given
        self.label = label
        self.chunk_bytes = CSV_CHUNK_BYTES if chunk_bytes is None else chunk_bytes
        self.hasher = hashlib.sha256()

    def _fail_not_csv(self, why: str):
        raise IngestError(f"is not a CSV text file ({why})", file=self.label,
                          hint="a trial log is comma-separated UTF-8 text with a header row, or Parquet")

    def _header(self, head: bytes) -> tuple[list[str], int]:
        if not head:
            raise IngestError("the file is empty", file=self.label)
        if head.startswith(PARQUET_MAGIC):
            self._fail_not_csv("it starts with the Parquet magic bytes; name it .parquet")
        if b"\x00" in head[:65536]:
            self._fail_not_csv("it holds binary NUL bytes")
        nl = head.find(b"\n")
        line = head if nl < 0 else head[:nl]
        try:
            text = line.decode("utf-8-sig").rstrip("\r")
        except UnicodeDecodeError:
            self._fail_not_csv("its first line is not UTF-8 text")
        if not text.strip():
            raise IngestError("the first line (the header) is empty", file=self.label)
        names = [n.strip() for n in csv_fields(text, self.label, "line 1 (the header)")]
        check_column_names(names, self.label, site_given=self.site_given)
        return stored_column_names(names), (len(head) if nl < 0 else nl + 1)

    def _time_type(self, first_line: bytes) -> pa.DataType:
        """Float seconds, or the timestamp type pyarrow parses the first row's ISO form into
        natively (fast); other text is read as strings and normalised (:func:`_text_times`)."""
        fields = csv_fields(first_line.decode("utf-8", "replace").rstrip("\r"), self.label, "data row 1")
        value = fields[self.names.index("time")].strip() if len(fields) > self.names.index("time") else ""
        try:
            float(value)
            return pa.float64()
        except ValueError:
            pass
        native = NATIVE_TIME.fullmatch(value)
        if native is None:
            return pa.string()
        # ns: the finest unit pyarrow parses (9 fractional digits); an ISO time without zone is UTC.
        return pa.timestamp("ns", tz="UTC") if native.group("zone") else pa.timestamp("ns")

    @staticmethod
    def _settled_type(col) -> pa.DataType | None:
        """The type an extra column keeps for the whole file, from its values in the first chunk:
        whole numbers below 2**53 and decimals → float64 (a later row may have a fraction), larger
        whole numbers → int64, true/false → bool, empty → text; None: read it again as text (a
        time or date inferred by pyarrow, whose text must be kept as written)."""
        typ = col.type
        if pa.types.is_integer(typ):
            largest = pc.max(pc.abs_checked(col.cast(pa.int64()))).as_py()
            return pa.int64() if largest is not None and largest >= 2**53 else pa.float64()
        if pa.types.is_floating(typ) or pa.types.is_decimal(typ):
            return pa.float64()
        if pa.types.is_boolean(typ) or pa.types.is_string(typ):
            return typ
        if pa.types.is_null(typ):
            return pa.string()
        return None

    def _options(self, types: dict) -> tuple:
        read = pcsv.ReadOptions(column_names=self.names, use_threads=True, block_size=4 << 20)
        convert = pcsv.ConvertOptions(column_types=types, null_values=NULL_VALUES, true_values=TRUE_VALUES,
                                      false_values=FALSE_VALUES, strings_can_be_null=True,
                                      quoted_strings_can_be_null=True)
        return read, convert

    def _parse(self, chunk: bytes, row_offset: int) -> pa.Table:
        """One chunk as a table. Columns beyond the contract are typed by pyarrow's inference on
        the first chunk, settled (:meth:`_settled_type`) and fixed for the rest of the file."""
        while True:
            read, convert = self._options(self.types)
            try:
                table = pcsv.read_csv(pa.BufferReader(pa.py_buffer(chunk)), read_options=read, convert_options=convert)
            except pa.ArrowInvalid as e:
                m = _COLUMN_ERROR.search(str(e))
                name = self.names[int(m.group(1))] if m else None
                if name == "time" and pa.types.is_timestamp(self.types["time"]):
                    # A time in another ISO form than the first row's: read the times as text from now on.
                    self.types["time"] = pa.string()
                    continue
                if name is not None and name not in self.types:
                    self.types[name] = pa.string()  # the first chunk's values of an extra column are mixed
                    continue
                self._explain(chunk, row_offset, e)
            unsettled = [n for n in table.column_names if n not in self.types]
            if not unsettled:
                return table
            retry = False
            for name in unsettled:
                typ = self._settled_type(table.column(name))
                self.types[name] = pa.string() if typ is None else typ
                retry = retry or typ is None
                if typ is not None and typ != table.schema.field(name).type:
                    index = table.schema.get_field_index(name)
                    table = table.set_column(index, name, pc.cast(table.column(name), typ))
            if not retry:
                return table

    def _explain(self, chunk: bytes, row_offset: int, error: Exception):
        text = str(error)
        m = _COLUMN_ERROR.search(text)
        if m:
            name = self.names[int(m.group(1))]
            as_text = {n: pa.string() for n in self.names}
            read, convert = self._options(as_text)
            convert.include_columns = [name]
            try:
                strings = pcsv.read_csv(pa.BufferReader(pa.py_buffer(chunk)), read_options=read,
                                        convert_options=convert).column(0).combine_chunks()
            except pa.ArrowInvalid:
                strings = None
            index = None if strings is None else _first_failure(strings, self.types[name])
            if index is None and strings is not None:
                found = pc.index(strings, m.group(3)).as_py()
                index = found if found >= 0 else None
            what = ("a number" if name in FLOAT_COLUMNS or is_current_column(name) else "a boolean" if name == "gps_valid" else
                    "a time" if name == "time" else f"{self.types[name]} as in the first rows of this extra column")
            raise IngestError(f"is not {what}", file=self.label, column=name,
                              row=None if index is None else row_offset + index + 1,
                              value=m.group(3)) from error
        m = _FIELDS_ERROR.search(text)
        if m:
            row, line = self._find_ragged_row(chunk, len(self.names), row_offset)
            raise IngestError(f"has {m.group(2)} fields, the header has {m.group(1)} (a truncated or "
                              "damaged line?)", file=self.label,
                              row=None if row is None else row_offset + row,
                              value=None if line is None else line[:80]) from error
        if "UTF8" in text or "utf8" in text.lower():
            self._fail_not_csv("it is not UTF-8 text")
        raise IngestError(f"cannot be read as CSV: {text}", file=self.label) from error

    def _find_ragged_row(self, chunk: bytes, n_fields: int, row_offset: int = 0):
        """First non-empty line (1-based among non-empty lines) whose field count differs."""
        row = 0
        for raw in io.TextIOWrapper(io.BytesIO(bytes(chunk)), encoding="utf-8", errors="replace", newline=""):
            line = raw.rstrip("\r\n")
            if not line:
                continue
            row += 1
            if len(csv_fields(line, self.label, f"data row {row_offset + row}")) != n_fields:
                return row, line
        return None, None

    def batches(self):
        with _open_csv_bytes(self.path, self.label) as f:
            head = _read(f, self.chunk_bytes, self.label)
            self.hasher.update(head)
            self.names, start = self._header(head)
            pending = head[start:]
            first_nl = pending.find(b"\n")
            self.types = {n: (pa.bool_() if n == "gps_valid" else pa.float64()) for n in self.names if n in TRIAL_COLUMNS}
            self.types["time"] = self._time_type(pending if first_nl < 0 else pending[:first_nl])
            rows = 0
            eof = False
            while True:
                if not eof:
                    more = _read(f, self.chunk_bytes, self.label)
                    self.hasher.update(more)
                    eof = not more
                    buf = pending + more if pending and more else (more or pending)
                else:
                    buf = pending
                if not eof:
                    cut = buf.rfind(b"\n") + 1
                    if cut == 0:
                        if len(buf) > 4 * self.chunk_bytes:
                            self._fail_not_csv(f"no line break in {len(buf)} bytes")
                        pending = buf
                        continue
                    view = memoryview(buf)
                    chunk, pending = view[:cut], bytes(view[cut:])
                else:
                    chunk, pending = memoryview(buf), b""
                if _has_text(chunk):
                    if buf.find(b"\x00", 0, len(chunk)) >= 0:
                        self._fail_not_csv(f"binary NUL bytes after data row {rows}")
                    table = self._parse(chunk, rows)
                    rows += table.num_rows
                    yield table  # one piece per chunk: its write overlaps the next chunk's parse
                if eof:
                    break


#: First bytes of the compressed CSV files read (also told by the name: .gz, .zst, .zstd).
COMPRESSION_MAGIC = {b"\x1f\x8b": "gzip", b"\x28\xb5\x2f\xfd": "zstd"}
COMPRESSION_SUFFIXES = {".gz": "gzip", ".gzip": "gzip", ".zst": "zstd", ".zstd": "zstd"}


def csv_compression(path: Path, name: str | None = None) -> str | None:
    """'gzip', 'zstd' or None for a CSV file: by its first bytes, else by its name's extension."""
    with open(path, "rb") as f:
        head = f.read(4)
    for magic, codec in COMPRESSION_MAGIC.items():
        if head.startswith(magic):
            return codec
    return COMPRESSION_SUFFIXES.get(Path(name or path.name).suffix.lower())


def _open_csv_bytes(path: Path, label: str):
    """A binary stream of the CSV text: the file itself, or its decompression (gzip, zstd)."""
    codec = csv_compression(path, label)
    if codec is None:
        return open(path, "rb")
    return pa.CompressedInputStream(pa.OSFile(str(path), "rb"), codec)


def _read(f, n: int, label: str) -> bytes:
    try:
        data = f.read(n)
    except (OSError, pa.ArrowException) as e:
        raise IngestError(f"is a damaged compressed file ({e}); copy it again", file=label) from e
    return data.to_pybytes() if isinstance(data, pa.Buffer) else data


def _has_text(view: memoryview) -> bool:
    """Whether a chunk holds anything but white space (without copying it in the usual case)."""
    return bool(bytes(view[:4096]).strip()) or (len(view) > 4096 and bool(bytes(view).strip()))


def stage_csv(path: Path, label: str, staging_dir: Path, facts: dict | None = None,
              options: LogOptions | None = None) -> StagedTrial:
    reader = _CsvReader(path, label, site_given=options is not None and options.site is not None)
    return stage_batches(reader.batches(), label, staging_dir, content_sha256=lambda: reader.hasher.hexdigest(),
                         facts=facts, options=options)


# --------------------------------------------------------------------------------------------
# Parquet


def _open_parquet(path: Path, label: str, site_given: bool = False) -> pq.ParquetFile:
    size = path.stat().st_size
    if size == 0:
        raise IngestError("the file is empty", file=label)
    with open(path, "rb") as f:
        head = f.read(4)
        f.seek(max(0, size - 4))
        tail = f.read(4)
    if head != PARQUET_MAGIC:
        raise IngestError("is not a Parquet file (it does not start with the PAR1 magic bytes)", file=label,
                          hint="CSV logs must be named .csv")
    if tail != PARQUET_MAGIC or size < 12:
        raise IngestError("is a truncated Parquet file (the footer is missing); copy it again", file=label)
    try:
        pf = pq.ParquetFile(path)
    except (pa.ArrowException, OSError) as e:
        raise IngestError(f"is a corrupt Parquet file ({e}); copy it again", file=label) from e
    check_column_names(pf.schema_arrow.names, label, site_given=site_given)
    return pf


def _parquet_batches(pf: pq.ParquetFile, label: str):
    rows = 0
    try:
        for batch in pf.iter_batches(batch_size=PARQUET_BATCH_ROWS, use_threads=True):
            rows += batch.num_rows
            yield batch
    except (pa.ArrowException, OSError) as e:
        raise IngestError(f"is a corrupt Parquet file: reading failed after data row {rows} ({e}); "
                          "copy it again", file=label) from e


def _sha256_file(path: Path, copy_to: Path | None = None) -> str:
    hasher = hashlib.sha256()
    with open(path, "rb") as src:
        dst = open(copy_to, "wb") if copy_to is not None else None
        try:
            while block := src.read(8 << 20):
                hasher.update(block)
                if dst is not None:
                    dst.write(block)
            if dst is not None:
                dst.flush()
                os.fsync(dst.fileno())
        finally:
            if dst is not None:
                dst.close()
    return hasher.hexdigest()


def stage_parquet(path: Path, label: str, staging_dir: Path, facts: dict | None = None,
                  options: LogOptions | None = None) -> StagedTrial:
    # Even a file already in the stored form is rewritten: the stored file's footer carries the
    # catalog's facts (a lost catalog is rebuilt from them), which the source cannot have.
    pf = _open_parquet(path, label, site_given=options is not None and options.site is not None)
    digest = _sha256_file(path)
    return stage_batches(_parquet_batches(pf, label), label, staging_dir, content_sha256=digest, facts=facts,
                         options=options)


def stage_file(path: Path, label: str, staging_dir: Path, facts: dict | None = None,
               options: LogOptions | None = None) -> StagedTrial:
    """Stage a CSV or Parquet trial log; the format is told by the first bytes, not the name."""
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except FileNotFoundError as e:
        raise IngestError("the file does not exist", file=label) from e
    except IsADirectoryError as e:
        raise IngestError("is a folder, not a file", file=label) from e
    suffix = path.suffix.lower()
    if magic == PARQUET_MAGIC or suffix in (".parquet", ".pq"):
        return stage_parquet(path, label, staging_dir, facts, options)
    return stage_csv(path, label, staging_dir, facts, options)


def table_sha256(table: pa.Table) -> str:
    """A content hash of a table (its Arrow IPC stream), for tables that come from no file."""
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return hashlib.sha256(sink.getvalue()).hexdigest()


def stage_table(table, label: str, staging_dir: Path, content_sha256: str | None,
                facts: dict | None = None, options: LogOptions | None = None) -> StagedTrial:
    """Stage an in-memory table (or a RecordBatchReader) with any column types."""
    if isinstance(table, pa.RecordBatchReader):
        if content_sha256 is None:
            raise IngestError("a content hash is required when ingesting a stream", file=label)
        names = table.schema.names
        batches = table
    else:
        names = table.schema.names
        if content_sha256 is None:
            content_sha256 = table_sha256(table)
        batches = table.to_batches(max_chunksize=PARQUET_BATCH_ROWS)
    check_column_names(names, label, site_given=options is not None and options.site is not None)
    return stage_batches(batches, label, staging_dir, content_sha256=content_sha256, facts=facts, options=options)


def remove_tree(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)
