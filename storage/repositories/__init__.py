"""One repository per resource of a store, all sharing the store's catalog (issue 14 item 6).

:class:`storage.store.Store` builds them and keeps only what spans resources; callers use
``store.<resource>.<method>(...)``:

- ``store.trials``   — :class:`storage.repositories.trials.TrialRepository`: ingest, trial records, Parquet files;
- ``store.runs``     — :class:`storage.repositories.runs.RunRepository`: calibration runs, steps, passes, gates, leases;
- ``store.versions`` — :class:`storage.repositories.versions.VersionRepository`: coefficient versions, audit,
  the published documents, version records, candidates, comparisons, minimum levels;
- ``store.drift``    — :class:`storage.repositories.drift.DriftRepository`: drift checks;
- ``store.tokens``   — :class:`storage.repositories.tokens.TokenRepository`: API tokens and their snapshot file.

Each is constructed ``Xxx(home, catalog)`` with the store's :class:`storage.catalog.Catalog` (or
its PostgreSQL twin) and holds no connection: every method takes ``catalog.shared()`` or
``catalog.exclusive()``. The SQL and the file writes of a resource live in its repository; a
need shared by several (the vehicle row) is a function in storage/ (:mod:`storage.vehicles`).
No repository imports :mod:`storage.store`.

May import: calibration (types, constants, the document validator), storage's helper modules,
pyarrow, duckdb, the standard library.
"""
