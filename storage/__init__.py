"""Storage of trial logs, the calibration catalog and coefficient versions (issue 3).

Trial logs (docs/trial-log.md) are checked and stored as zstd Parquet, partitioned by vehicle and trial;
everything else lives in one DuckDB catalog file; the published coefficient document of each
vehicle (docs/coefficient-document.md) is also kept as a plain JSON file for the vehicles' hot path. Start with
:meth:`Store.open`. See ``storage/README.md`` for the layout, the concurrency and crash-safety
design and how to query a store with DuckDB. The package itself holds only the light names (the
errors, the record names, the path rules): ``from storage.store import Store`` loads DuckDB,
pyarrow and the numerics, where a command needs them.

May import: calibration (types and constants only), pyarrow, duckdb, numpy, the standard library.
"""

from storage.errors import (ConflictError, IngestError, InvalidDocumentError, InvalidIdentifierError,
                            NotFoundError, StoreError)
from storage.names import RunStatus, TokenRole, VersionStatus
from storage.paths import check_vehicle_id, resolve_home, safe_source_name

__all__ = [
    "resolve_home", "check_vehicle_id", "safe_source_name",
    "StoreError", "IngestError", "NotFoundError", "ConflictError", "InvalidIdentifierError", "InvalidDocumentError",
    "RunStatus", "TokenRole", "VersionStatus",
]
