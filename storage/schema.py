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

#: Limits checked on ingest: column -> (low, high) inclusive [deg].
RANGE_LIMITS = {
    "roll_deg": (-90.0, 90.0),
    "pitch_deg": (-90.0, 90.0),
    "lat_deg": (-90.0, 90.0),
    "lon_deg": (-180.0, 180.0),
}

#: Text a CSV field may hold to mean "missing" (an empty field is always missing).
NULL_VALUES = ["", "NaN", "nan", "NAN", "NA", "N/A", "null", "NULL", "None"]
TRUE_VALUES = ["true", "True", "TRUE", "1"]
FALSE_VALUES = ["false", "False", "FALSE", "0"]

#: Parquet compression of stored trials (level 1: floats barely compress further, writing is faster).
COMPRESSION = "zstd"
COMPRESSION_LEVEL = 1

__all__ = ["TRIAL_SCHEMA", "TIME_TYPE", "FLOAT_COLUMNS", "RANGE_LIMITS", "REQUIRED_COLUMNS",
           "OPTIONAL_COLUMNS", "TRIAL_COLUMNS", "NULL_VALUES", "TRUE_VALUES", "FALSE_VALUES",
           "COMPRESSION", "COMPRESSION_LEVEL"]
