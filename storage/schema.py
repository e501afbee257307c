"""The canonical schema of a stored trial log (docs/trial-log.md), the one place it is defined.

Column names come from :mod:`calibration.trial`. ``time`` is stored as ``timestamp[us, UTC]``
whatever the input had (float seconds since the epoch or ISO-8601 text); every float column
stores a missing value (empty field or NaN in the input) as null; ``gps_valid`` is a boolean,
derived from "a GNSS course is present" when the input has no such column (as
:meth:`calibration.trial.TrialData.from_columns` does).
"""

from __future__ import annotations

import pyarrow as pa

from calibration.trial import OPTIONAL_COLUMNS, REQUIRED_COLUMNS, TRIAL_COLUMNS

TIME_TYPE = pa.timestamp("us", tz="UTC")

#: Float columns of the contract [their units are in the names; mag_* in the trial's sensor units].
FLOAT_COLUMNS = tuple(c for c in TRIAL_COLUMNS if c not in ("time", "gps_valid"))

TRIAL_SCHEMA = pa.schema(
    [pa.field("time", TIME_TYPE, nullable=False)]
    + [pa.field(c, pa.bool_() if c == "gps_valid" else pa.float64()) for c in TRIAL_COLUMNS[1:]]
)

#: Limits checked on ingest: column -> (low, high) inclusive [deg]. Roll is an Euler angle of
#: [-180, 180] (a vehicle tumbled on the bench, a ROV rolled by a diver), pitch of [-90, 90].
RANGE_LIMITS = {
    "roll_deg": (-180.0, 180.0),
    "pitch_deg": (-90.0, 90.0),
    "lat_deg": (-90.0, 90.0),
    "lon_deg": (-180.0, 180.0),
}

#: Angles stored wrapped into [0, period) whatever the log wrote: column -> period [deg].
WRAPPED_COLUMNS = {"yaw_deg": 360.0}

#: Text a CSV field may hold to mean "missing" (an empty field is always missing).
NULL_VALUES = ["", "NaN", "nan", "NAN", "NA", "N/A", "null", "NULL", "None"]
TRUE_VALUES = ["true", "True", "TRUE", "1"]
FALSE_VALUES = ["false", "False", "FALSE", "0"]

#: Parquet compression of stored trials (level 1: floats barely compress further, writing is faster).
COMPRESSION = "zstd"
COMPRESSION_LEVEL = 1

__all__ = ["TRIAL_SCHEMA", "TIME_TYPE", "FLOAT_COLUMNS", "RANGE_LIMITS", "WRAPPED_COLUMNS", "REQUIRED_COLUMNS",
           "OPTIONAL_COLUMNS", "TRIAL_COLUMNS", "NULL_VALUES", "TRUE_VALUES", "FALSE_VALUES",
           "COMPRESSION", "COMPRESSION_LEVEL"]


def trial_arrays(table: pa.Table, nT_per_unit: float | None = None) -> dict:
    """The columns of a stored trial table (:data:`TRIAL_SCHEMA`) as the numpy arrays
    :meth:`calibration.trial.TrialData.from_columns` takes: time in seconds since the epoch, a
    missing ``gps_valid`` as no fix, ``mag_*`` times ``nT_per_unit`` when given (the stored
    numbers are as logged)."""
    columns = {}
    for name in TRIAL_SCHEMA.names:
        col = table.column(name)
        if name == "time":
            columns[name] = col.cast(pa.int64()).to_numpy() / 1e6
        elif name == "gps_valid":
            columns[name] = col.fill_null(False).to_numpy(zero_copy_only=False)
        elif name in ("mag_x", "mag_y", "mag_z") and nT_per_unit is not None and nT_per_unit != 1.0:
            columns[name] = col.to_numpy(zero_copy_only=False) * nT_per_unit
        else:
            columns[name] = col.to_numpy(zero_copy_only=False)
    return columns

