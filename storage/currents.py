"""Checks of the current channels of a trial log (issue 16): ``current_a``, ``current_<name>_a``.

A current channel [A] feeds the thruster-current compensation (calibration/current.py), so a
bad value would bend the calibration; ingest refuses, with the usual one-line message naming
the file, the row, the column and the value:

- NaN (or empty) on a row that has a magnetometer sample — the compensation needs the current
  wherever it corrects a reading;
- below −:data:`NEGATIVE_TOLERANCE_A` (a current sensor's offset may read slightly negative
  at rest; a regenerating thruster or a sign error does not belong in the channel);
- above :data:`MAX_CURRENT_A`;
- text that is not a number.

Called by :func:`storage.ingest.stage_batches` on every raw batch, before the batch is
converted to the stored schema. May import: calibration (constants), pyarrow, numpy.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

import pyarrow.parquet as pq
from calibration.current import MAX_CURRENT_A
from calibration.trial import current_columns
from storage.errors import IngestError

#: A current below zero by more than this is refused [A].
NEGATIVE_TOLERANCE_A = 0.5

_MAG = ("mag_x", "mag_y", "mag_z")


def _floats(col, name: str, label: str, row_offset: int) -> np.ndarray:
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if pa.types.is_floating(arr.type) or pa.types.is_integer(arr.type) or pa.types.is_null(arr.type):
        return pc.cast(arr, pa.float64()).to_numpy(zero_copy_only=False)
    try:
        return pc.cast(arr, pa.float64()).to_numpy(zero_copy_only=False)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as e:
        values = arr.to_pylist()
        for i, v in enumerate(values):
            try:
                float(v) if v is not None else None
            except (TypeError, ValueError):
                raise IngestError("is not a number", file=label, column=name, row=row_offset + i + 1,
                                  value=v) from e
        raise IngestError(f"type {arr.type} cannot be read as a current [A]: {e}", file=label, column=name) from e


def check_current_columns(batch, label: str, row_offset: int) -> tuple[str, ...]:
    """Refuse bad values in the current channels of one raw batch; return the channel names.

    batch : a pyarrow RecordBatch or Table with the file's own column names and types
    row_offset : data rows before this batch (messages count rows from 1)
    """
    names = list(batch.schema.names)
    channels = current_columns(names)
    if not channels:
        return ()
    has_mag = np.zeros(batch.num_rows, dtype=bool)
    for m in _MAG:
        if m in names:
            has_mag |= np.isfinite(_floats(batch.column(names.index(m)), m, label, row_offset))
    for name in channels:
        values = _floats(batch.column(names.index(name)), name, label, row_offset)
        checks = (
            (np.isnan(values) & has_mag, "is missing on a row with a magnetometer sample: the thruster-current "
             "compensation needs the current wherever it corrects a reading", "log the current on every "
             "magnetometer row, or leave the column out"),
            (values < -NEGATIVE_TOLERANCE_A, f"is negative beyond the {NEGATIVE_TOLERANCE_A} A tolerance of a "
             "current sensor's offset", "check the sign of the current sensor"),
            (values > MAX_CURRENT_A, f"exceeds {MAX_CURRENT_A:g} A", "the channel must be in amperes"),
            (np.isinf(values), "is not finite", None),
        )
        for bad, problem, hint in checks:
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                v = values[i]
                raise IngestError(problem, file=label, column=name, row=row_offset + i + 1,
                                  value="NaN" if np.isnan(v) else float(v), hint=hint)
    return channels


def current_arrays(source) -> dict:
    """The current channels of a stored trial as float arrays, nulls as NaN [A]
    (:meth:`storage.repositories.trials.TrialRepository.load` hands them to :class:`calibration.trial.TrialData`).

    source : a pyarrow Table, or the path of a trial's Parquet file (only the current columns
    are read; the store's canonical reads leave columns beyond the contract out)
    """
    if not isinstance(source, (pa.Table, pa.RecordBatch)):
        names = current_columns(pq.read_schema(source).names)
        if not names:
            return {}
        source = pq.read_table(source, columns=list(names))
    table = source
    out = {}
    for name in current_columns(table.schema.names):
        col = table.column(name)
        col = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
        out[name] = pc.cast(col, pa.float64()).to_numpy(zero_copy_only=False)
    return out


__all__ = ["check_current_columns", "current_arrays", "NEGATIVE_TOLERANCE_A"]
