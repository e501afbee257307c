"""Storage of trial logs, the calibration catalog and coefficient versions (issue 3).

Trial logs (docs/trial-log.md) are checked and stored as zstd Parquet, partitioned by vehicle and trial;
everything else lives in one DuckDB catalog file; the published coefficient document of each
vehicle (docs/coefficient-document.md) is also kept as a plain JSON file for the vehicles' hot path. Start with
:meth:`Store.open`. See ``storage/README.md`` for the layout, the concurrency and crash-safety
design and how to query a store with DuckDB.

May import: calibration (types and constants only), pyarrow, duckdb, numpy, the standard library.
"""

import importlib

from storage.errors import (ConflictError, IngestError, InvalidDocumentError, InvalidIdentifierError,
                            NotFoundError, StoreError)
from storage.names import RunStatus, TokenRole, VersionStatus
from storage.paths import check_vehicle_id, resolve_home, safe_source_name

#: Names loaded on first use: the store loads DuckDB, pyarrow and the numerics (~1.2 s), which a
#: command that only resolves its home and tells its refusals (``magcal config``: services/cli/dispatch.py
#: and exits.py import storage.paths, storage.errors) must not pay. ``from storage import Store`` works as before.
_LOADED_ON_USE = {"Store": "storage.store", "TrialRecord": "storage.store", "hash_secret": "storage.store",
                  "TRIAL_SCHEMA": "storage.schema"}


def __getattr__(name: str):
    module = _LOADED_ON_USE.get(name)
    if module is None:
        raise AttributeError(f"module 'storage' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = [
    "Store", "TrialRecord", "TRIAL_SCHEMA", "resolve_home", "check_vehicle_id", "safe_source_name", "hash_secret",
    "StoreError", "IngestError", "NotFoundError", "ConflictError", "InvalidIdentifierError", "InvalidDocumentError",
    "RunStatus", "TokenRole", "VersionStatus",
]
