"""Apply a coefficient document to a trial log: the calibrated field and headings as new columns.

Adds ``field_x_nT``, ``field_y_nT``, ``field_z_nT``, ``field_total_nT`` [nT], ``heading_mag_deg``
(tilt-compensated magnetic heading) and ``heading_deg`` (swing-corrected true heading) [deg,
in [0, 360)] to every row, keeping the log's own columns. Reads CSV or Parquet (by content),
writes CSV or Parquet by the output's extension, in batches (a 10-hour 100 Hz log never sits in
memory whole). No Prefect here: ``magcal apply`` is a quick command.

A document with ``current_comp`` (thruster-current compensation, issue 16) is applied with the
log's current columns (``current_a``, ``current_<name>_a``); a log without a channel the
document names is refused before anything is written, naming the channel.

The log's magnetometer units: by default the readings are taken to be in the document's
``raw_units``; ``raw_units=`` names others (``mG`` for an ArduPilot log against a document
fitted in nT), converted exactly first (:func:`raw_unit_factor`). ``magcal apply`` passes the
units the vehicle's trials of that sensor were stored in (:func:`stored_log_units`) unless
``--units`` says otherwise (issue 24: a log in mG applied as nT gave headings 90° off).

An ArduPilot log (.BIN / .tlog, told by content as ingest does) is read by ingest's own reader
(:func:`storage.formats.read_log_table`, ``compass=`` the instance) and is in mG.

Every refusal is one line with a stable ``code``, before anything is written: a log that cannot
be applied is an :class:`storage.errors.IngestError` (``log_column_missing``, ``log_empty``,
``log_unreadable``), a missing current channel the numerics'
:class:`calibration.current.MissingCurrentError` (``missing_current_channel``), units that do
not convert :class:`storage.errors.UnitsNotConvertibleError` (``units_not_convertible``), and
what was asked of the command :class:`ApplyOutputError` (``apply_output_invalid``) or
:class:`CompassNotApplicableError` (``compass_not_applicable``).

May import: calibration, storage (units, formats, errors), pyarrow, numpy, the standard library.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pyarrow as pa

import pyarrow.csv as pcsv
import pyarrow.parquet as pq
from calibration.coefficients import CoefficientSet
from calibration.current import MissingCurrentError
from storage.errors import IngestError, UnitsNotConvertibleError
from storage.formats import ARDUPILOT_UNITS, detect_format, read_log_table
from storage.units import parse_units, stored_units

ADDED_COLUMNS = ("field_x_nT", "field_y_nT", "field_z_nT", "field_total_nT", "heading_mag_deg", "heading_deg")
NEEDED = ("mag_x", "mag_y", "mag_z", "roll_deg", "pitch_deg")
BATCH_ROWS = 262_144


class ApplyOutputError(ValueError):
    """The output is not a .csv or .parquet file, or is the input itself (``value``: the output)."""

    code = "apply_output_invalid"
    limit = None

    def __init__(self, message: str, *, output: str):
        super().__init__(message)
        self.value = output


class CompassNotApplicableError(ValueError):
    """``compass=`` (``--compass``) given for a CSV or Parquet log, which holds one magnetometer
    (``value``: the compass asked for)."""

    code = "compass_not_applicable"
    limit = None

    def __init__(self, message: str, *, compass: int):
        super().__init__(message)
        self.value = compass


def _is_parquet(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(4) == b"PAR1"


def stored_log_units(store, document: dict) -> str | None:
    """The units a log of the document's vehicle and sensor is taken to be in: those of the
    trials the document was fitted on (its calibration trial first), else of the vehicle's
    newest trial of that sensor; None when the store holds none."""
    trial_ids = [t for _, t in sorted((document.get("trials") or {}).items(), key=lambda kv: kv[0] != "calibration")
                 if t]
    for trial_id in trial_ids:
        try:
            return store.trials.get(trial_id).units
        except LookupError:  # a trial removed since: look further
            continue
    sensor = document.get("sensor_id")
    records, _ = store.trials.list(vehicle_id=document.get("vehicle_id"), limit=1000)
    for record in records:
        if sensor is None or record.metadata.get("sensor_id") in (sensor, None):
            return record.units
    return None


def log_units(store, document: dict, source, given: str | None) -> str | None:
    """The units to read ``source``'s readings in: ``given`` (``--units``) when given; an
    ArduPilot log's own (None: mG, :func:`apply_to_file` knows); else :func:`stored_log_units`."""
    if given is not None or detect_format(Path(source)) != "table":
        return given
    return stored_log_units(store, document)


def _log_batches(path: Path, compass: int | None, raw_units: str | None):
    """The batches of an ArduPilot log (ingest's reader) and its units [mG]."""
    if raw_units is not None and str(parse_units(raw_units)) != ARDUPILOT_UNITS:
        raise IngestError(f"an ArduPilot log's magnetometer is in {ARDUPILOT_UNITS}, not {raw_units!r}", file=str(path),
                          hint="leave out --units")
    table, _ = read_log_table(path, compass=compass, source_name=path.name)
    return table.to_batches(max_chunksize=BATCH_ROWS), ARDUPILOT_UNITS


def _batches(path: Path, current_names=()):
    if _is_parquet(path):
        yield from pq.ParquetFile(path).iter_batches(batch_size=BATCH_ROWS)
        return
    reader = pcsv.open_csv(path, read_options=pcsv.ReadOptions(block_size=1 << 24),
                           convert_options=pcsv.ConvertOptions(
                               column_types={c: pa.float64() for c in NEEDED + tuple(current_names)},
                               strings_can_be_null=True))
    yield from reader


def _column(batch: pa.RecordBatch, name: str, path: Path) -> np.ndarray:
    idx = batch.schema.get_field_index(name)
    if idx < 0:
        raise IngestError(f"column {name!r} is missing (needed: {', '.join(NEEDED)})", file=str(path),
                          code="log_column_missing")
    return batch.column(idx).cast(pa.float64()).to_numpy(zero_copy_only=False)


def check_current_channels(names, coefficients: CoefficientSet, path: Path) -> None:
    """Refuse a log that lacks a current channel the coefficients compensate (issue 16)."""
    missing = [c for c in coefficients.current_channels if c not in names]
    if missing:
        raise MissingCurrentError(f"{path}: the coefficients compensate the thruster current of {', '.join(missing)} "
                                  f"but the log has no such column; log it, or apply a version without current_comp")


def raw_unit_factor(document: dict, raw_units: str | None) -> float:
    """The factor turning readings in ``raw_units`` into the document's ``raw_units`` [-]: 1 for
    None or the same units, the exact power of ten between physical units; counts against a
    physical unit (or a document that does not say its units) raise UnitsNotConvertibleError."""

    if raw_units is None:
        return 1.0
    given = parse_units(raw_units)
    fitted = document.get("raw_units")
    if fitted is None:
        if given.physical:
            raise UnitsNotConvertibleError(f"the document does not say its raw units, so readings in {given} cannot "
                                           "be converted", given=str(given), fitted=None)
        return 1.0
    target = stored_units(fitted)
    if given.physical and target.physical:
        return given.nT_per_unit / target.nT_per_unit
    if str(given) != str(target):
        raise UnitsNotConvertibleError(f"readings in {given} cannot be applied to a document fitted on {target}",
                                       given=str(given), fitted=str(target))
    return 1.0


def added_columns(batch: pa.RecordBatch, coefficients: CoefficientSet, path: Path,
                  raw_factor: float = 1.0) -> pa.RecordBatch:
    raw = np.column_stack([_column(batch, c, path) for c in ("mag_x", "mag_y", "mag_z")])
    if raw_factor != 1.0:
        raw = raw * raw_factor
    roll, pitch = _column(batch, "roll_deg", path), _column(batch, "pitch_deg", path)
    check_current_channels(batch.schema.names, coefficients, path)
    currents = {c: _column(batch, c, path) for c in coefficients.current_channels}
    raw = coefficients.compensated_raw(raw, currents)  # compensate once, then the plain model
    coefficients = coefficients.without_current_comp()
    field = coefficients.field_nT(raw)
    values = [field[:, 0], field[:, 1], field[:, 2], np.linalg.norm(field, axis=1),
              coefficients.heading_mag_deg(raw, roll, pitch), coefficients.heading_deg(raw, roll, pitch)]
    arrays = list(batch.columns) + [pa.array(v, type=pa.float64()) for v in values]
    names = list(batch.schema.names) + list(ADDED_COLUMNS)
    return pa.RecordBatch.from_arrays(arrays, names=names)


def _unreadable_reason(driver_text: str) -> str:
    """Why pyarrow could not read a log, in words that quote nothing of its content."""
    fields = re.search(r"Expected (\d+) columns, got (\d+)", driver_text)
    if fields:
        return f"a line has {fields.group(2)} fields where the header has {fields.group(1)}"
    column = re.search(r"In CSV column #(\d+): CSV conversion error to (\w+)", driver_text)
    if column:
        what = "number" if column.group(2) in ("double", "float") else column.group(2)
        return f"CSV column {int(column.group(1)) + 1} holds a value that is not a {what}"
    if "parquet" in driver_text.lower():
        return "it is not a readable Parquet file"
    return "it is neither a comma-separated CSV with a header row nor a Parquet file"


def apply_to_file(document: dict, source, dest, raw_units: str | None = None, compass: int | None = None) -> int:
    """Write ``dest`` (.csv or .parquet) = ``source`` plus the six columns; return the rows.

    source : a CSV or Parquet trial log, or an ArduPilot .BIN / .tlog (read as ingest reads it)
    raw_units : the units of the log's mag_x/y/z when they are not the document's ``raw_units``
        (an ArduPilot log is in mG: None or ``mG``)
    compass : the compass instance of an ArduPilot log, 0-based (default the first)

    Raises UnknownModelError for a document whose model this code cannot apply, the coded
    refusals of the module's docstring (IngestError for a log without the needed columns …),
    FileNotFoundError for a missing source.
    """
    source, dest = Path(source), Path(dest)
    if not source.is_file():
        raise FileNotFoundError(f"no such file: {source}")
    out_kind = dest.suffix.lower()
    if out_kind not in (".csv", ".parquet"):
        raise ApplyOutputError(f"output {dest} must end in .csv or .parquet", output=str(dest))
    if dest.resolve() == source.resolve():
        raise ApplyOutputError("the output must be another file than the input", output=str(dest))
    coefficients = CoefficientSet.from_document(document)
    if detect_format(source) != "table":
        batches, raw_units = _log_batches(source, compass, raw_units)
    elif compass is not None:
        raise CompassNotApplicableError(f"{source}: --compass applies only to ArduPilot .BIN and .tlog logs, not to "
                                        "a CSV or Parquet trial log", compass=compass)
    else:
        batches = None
    factor = raw_unit_factor(document, raw_units)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.part")
    writer, rows = None, 0
    try:
        for batch in batches if batches is not None else _batches(source, coefficients.current_channels):
            out = added_columns(batch, coefficients, source, factor)
            if writer is None:
                if out_kind == ".csv":
                    writer = pcsv.CSVWriter(str(tmp), out.schema)
                else:
                    writer = pq.ParquetWriter(str(tmp), out.schema, compression="zstd")
            writer.write_batch(out) if out_kind == ".csv" else writer.write_batch(out)
            rows += out.num_rows
        if writer is None:
            raise IngestError("the log has no rows", file=str(source), code="log_empty")
        writer.close()
        writer = None
        tmp.replace(dest)
    except pa.ArrowInvalid as e:  # pyarrow's message quotes the line it read (a .env's password): not shown
        raise IngestError(f"cannot be read as a trial log: {_unreadable_reason(str(e))}", file=str(source),
                          code="log_unreadable") from None
    finally:
        if writer is not None:
            writer.close()
        if tmp.exists():
            tmp.unlink()
    return rows
