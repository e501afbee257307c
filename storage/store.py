"""The store: trial logs as Parquet, the DuckDB catalog, coefficient versions, tokens.

One directory (its *home*) holds everything::

    <home>/catalog.duckdb            the catalog (see storage.catalog for the locking rules)
    <home>/catalog.lock              the flock file every catalog access takes
    <home>/trials/vehicle=<id>/trial=<trial id>/part-0.parquet   trial data, written once
    <home>/published/<id>[/<sensor>].json  the published coefficient document of each vehicle and sensor
    <home>/versions/<id>/v<N>.json   every coefficient version as created; audit.json its audit
                                     (both owned by storage.repositories.versions: ``store.versions``)
    <home>/auth/tokens.json          hashes and roles of the active API tokens
    <home>/tmp/                      staging of ingests in progress, uploads (same file system)

Crash safety: a trial is parsed, checked and written in ``tmp/`` with no lock held (its footer
carries the catalog's facts); then, under the exclusive catalog lock, its folder is renamed into
``trials/`` with a pending marker and its catalog row committed. A trial exists when its row
exists. No file is removed because the catalog lacks a row: :meth:`Store.open` removes only the
store's own leftovers of dead processes (staging folders, uploads, a trial folder still carrying
a dead ingest's marker) and refuses a missing or empty catalog beside data (``magcal store
repair`` rebuilds it, see :mod:`storage.repair`). A coefficient version is
one transaction (number, insert, superseding); the published document file is written after the
commit, atomically (temporary file, fsync, rename), with the version's record and the audit file,
and rewritten on open if a crash left it behind the catalog. The vehicles' hot path reads only
that file. Runs carry a lease their process renews (:mod:`storage.leases`).

May import: calibration (types and constants), pyarrow, duckdb, numpy, the standard library.
"""

from __future__ import annotations

import json
import os
import shutil
from contextlib import contextmanager
from pathlib import Path

import duckdb
import pyarrow as pa

from storage import candidates
from storage.atomic import atomic_write_bytes, left_by_dead_writer
from storage.analytics import (RAW_SCHEMA, SECRET_TABLES, STAGING_WORD, add_views, analytics_path, memory_copy,
                               open_copy, publish_or_warn, unit_factor_rows)
from storage.pg_schema import CATALOG_TABLES, table_as_arrow
from storage.catalog import load_sql, note_change, transaction
from storage.catalog_backend import migrate_catalog, open_catalog
from storage.errors import CatalogMissingError, StoreError
from storage.ingest import remove_tree
from storage.paths import check_vehicle_id, resolve_home
from storage.repositories.drift import DriftRepository
from storage.repositories.versions import VersionRepository, check_document  # noqa: F401  (re-exported)
from storage.repositories.signing_keys import SigningKeyRepository
from storage.freshness import fleet_freshness
from storage.repositories.runs import RunRepository, mark_abandoned_in
from storage.repositories.tokens import TokenRepository, hash_secret  # noqa: F401  (storage.hash_secret)
from storage.repositories.trials import TrialRecord, TrialRepository  # noqa: F401  (storage.TrialRecord)
from storage.rows import (fetch_dicts, history_detail, iso_utc, json_value,
                          stored_reasons, utc_bound, utc_now)
from storage.schema import TRIAL_SCHEMA
from storage.sensors import check_sensor_id
from storage.trial_files import TrialFiles, samples_source
from storage.units import DEFAULT_UNITS  # noqa: F401  (storage.repair imports it from here)
from storage.vehicles import vehicle_rows

# --------------------------------------------------------------------------------------------
# Small helpers




# --------------------------------------------------------------------------------------------
# The store


class Store:
    """A magcal store rooted at one directory. Create with :meth:`Store.open`.

    Safe to use from several processes and threads at once: it holds no open connection.
    """

    def __init__(self, home: Path, catalog_url: str | None = None):
        self.home = home
        self._catalog = open_catalog(home, catalog_url)
        self.trials = TrialRepository(home, self._catalog, TrialFiles(home))
        self.runs = RunRepository(home, self._catalog)
        self.drift = DriftRepository(home, self._catalog)
        self.tokens = TokenRepository(home, self._catalog)
        self.versions = VersionRepository(home, self._catalog)
        self.signing_keys = SigningKeyRepository(home, self._catalog)  # issue 25
        if self._catalog.dialect == "duckdb":  # PostgreSQL's readers never block its writers: no copy
            self._catalog.after_commit = self._publish_analytics

    # ---- opening, layout, recovery ---------------------------------------------------------

    @classmethod
    def open(cls, home: str | os.PathLike | None = None, catalog_url: str | None = None) -> "Store":
        """Open (creating or upgrading) the store at ``home`` (see :func:`resolve_home`) and tidy
        up after any crashed process: unreferenced trial folders, dead staging folders, published
        documents and the token snapshot behind the catalog. ``catalog_url`` (default
        ``MAGCAL_CATALOG_URL``) ``postgresql://…`` puts the catalog in PostgreSQL
        (:mod:`storage.catalog_pg`); unset, it is ``<home>/catalog.duckdb``."""
        root = resolve_home(home)
        for sub in ("", "trials", "published", "auth", "tmp"):
            try:
                (root / sub).mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise StoreError(f"cannot create the store folder {root / sub}: {e.strerror}; "
                                 "choose another --home or MAGCAL_HOME") from e
        store = cls(root, catalog_url)
        with store._catalog.shared_lock():
            store._refuse_missing_catalog()
        with store._catalog.exclusive() as con:
            migrate_catalog(store._catalog, con)
            store._refuse_empty_catalog(con)
            store._recover(con)
        return store

    def session(self):
        """A block of work that reaches the catalog many times over one connection
        (:meth:`storage.catalog.Catalog.session`: it holds the writers' lock throughout, so keep
        it short): ``with store.session(): ...``."""
        return self._catalog.session()

    def data_files(self) -> dict[str, int]:
        """What the store holds outside the catalog: trial folders, published documents, version
        records and active tokens in the snapshot (counts)."""
        # A folder still carrying an ingest's pending marker is not data yet (see _recover).
        trials = self.trials.files.count()
        published = sum(1 for _ in (self.home / "published").glob("*.json")) + \
            sum(1 for _ in (self.home / "published").glob("*/*.json"))
        versions = sum(1 for _ in (self.home / "versions").glob("*/v*.json"))
        try:
            tokens = len(json.loads(self.tokens.snapshot_path.read_bytes()).get("tokens") or {})
        except (FileNotFoundError, ValueError, AttributeError):
            tokens = 0
        return {"trial folders": trials, "published documents": published, "version records": versions,
                "active tokens": tokens}

    def _data_description(self) -> str | None:
        found = {k: n for k, n in self.data_files().items() if n}
        return ", ".join(f"{n} {k}" for k, n in found.items()) or None

    def _refuse_missing_catalog(self) -> None:
        # Opening would create an empty catalog beside data it does not describe, and the
        # recovery would then take that data for leftovers. Refuse, name the situation and the fix.
        if self._catalog.exists():
            return
        held = self._data_description()
        if held and self._catalog.dialect == "postgres":
            raise CatalogMissingError(
                f"the store at {self.home} holds {held} but the PostgreSQL catalog {self._catalog.describe()} holds "
                "no magcal catalog: check MAGCAL_CATALOG_URL (database and schema), or restore the database from "
                "its backup; nothing was changed")
        if held:
            raise CatalogMissingError(
                f"the store at {self.home} holds {held} but its catalog {self.catalog_path.name} is missing: run "
                f"`magcal store repair --home {self.home}` to rebuild it from those files (or put the catalog "
                "file back); nothing was changed")

    def _refuse_empty_catalog(self, con) -> None:
        counts = con.execute("SELECT (SELECT count(*) FROM trials) + (SELECT count(*) FROM coefficient_versions) "
                             "+ (SELECT count(*) FROM tokens)").fetchone()[0]
        if counts:
            return
        held = self._data_description()
        if held:
            raise CatalogMissingError(
                f"the catalog {self._catalog.describe()} is empty but the store holds {held}: run `magcal store repair "
                f"--home {self.home}` to rebuild it from those files; nothing was changed")

    @property
    def catalog_path(self) -> Path | None:
        """The DuckDB catalog file; None when the catalog is in PostgreSQL."""
        return self._catalog.path

    @property
    def catalog_dialect(self) -> str:
        """``"duckdb"`` (the file in the home) or ``"postgres"`` (MAGCAL_CATALOG_URL)."""
        return self._catalog.dialect

    def _recover(self, con) -> None:
        # Only what the store itself left is removed, and only once its writer is gone: staging
        # folders and uploads in tmp/ (named by temp_name) and trial folders still carrying the
        # pending marker of a dead ingest. A file is never removed because the catalog lacks a
        # row for it: that is a disagreement for `magcal store check` / `repair` to report and mend.
        republish = not analytics_path(self.home).exists()
        for entry in (self.home / "tmp").iterdir():
            if left_by_dead_writer(entry):
                remove_tree(entry) if entry.is_dir() else entry.unlink(missing_ok=True)
                republish = republish or entry.name.startswith(STAGING_WORD + "-")  # a publication cut short
        self.trials.recover_folders(con)
        for folder in ("published", "published/*", "auth"):
            for stray in self.home.glob(f"{folder}/.tmp-*"):
                stray.unlink(missing_ok=True)
        # Published documents, version records and audit files behind the catalog (a crash after
        # the commit, or a store made before they were written), and the token snapshot.
        self.versions.recover_files(con)
        self.tokens.write_snapshot(con, only_if_stale=True)
        with transaction(con, analytics=False):
            abandoned = mark_abandoned_in(con)
        if abandoned or republish:
            note_change(con)  # the analytics copy follows (none yet, or its last publication was cut short)

    def list_vehicles(self) -> list[dict]:
        """Every vehicle the store knows (``{"vehicle_id", "created_at"}``), by id."""
        with self._catalog.shared() as con:
            return vehicle_rows(con)


    # ---- queries ---------------------------------------------------------------------------

    def history(self, vehicle_id: str, since=None, until=None, sensor_id: str | None = None) -> list[dict]:
        """A vehicle's calibration history in [since, until] as time-ordered events: trials
        ingested, runs, versions created, publish / roll-back / reject actions, drift checks,
        champion/challenger comparisons (their detail: the comparison's summary). A version's
        events carry its ``sensor_id``; ``sensor_id`` given: only that sensor's version events
        (and the events that belong to no sensor: trials, runs, drift checks)."""
        check_vehicle_id(vehicle_id)
        if sensor_id is not None:
            check_sensor_id(sensor_id)
        params = {"vehicle_id": vehicle_id, "since": utc_bound(since, "since"), "until": utc_bound(until, "until")}
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute(load_sql("history"), params))
        return [dict(r, at=iso_utc(r["at"]), detail=history_detail(r)) for r in rows
                if sensor_id is None or r["sensor_id"] in (None, sensor_id)]

    def fleet_summary(self) -> list[dict]:
        """Per vehicle and sensor (issue 17): the sensor's current published version, its age,
        quality figures, its candidates; the vehicle's last drift check (when, flagged, reasons,
        the version checked and its metrics). A vehicle without versions has one row, sensor
        ``default``."""
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute(load_sql("fleet_summary")))
            pending = candidates.candidate_rows(con)
        now = utc_now()
        out = []
        for r in rows:
            document = json_value(r.pop("current_document"))
            quality = (document or {}).get("quality") or {}
            created = r["current_created_at"]
            out.append({
                "vehicle_id": r["vehicle_id"],
                "sensor_id": r["sensor_id"],
                "current_version": r["current_version"],
                "current_created_at": iso_utc(created),
                "current_since": iso_utc(r["current_since"]),
                "age_days": None if created is None else (now - created).total_seconds() / 86400.0,
                "latest_version": r["latest_version"],
                "n_versions": r["n_versions"],
                "n_trials": r["n_trials"],
                "last_trial_end": iso_utc(r["last_trial_end"]),
                "validation_heading_rms_deg": _find_quality(quality, "heading_rms_deg"),
                "quality": quality,
                "last_drift_at": iso_utc(r["last_drift_at"]),
                "last_drift_flagged": r["last_drift_flagged"],
                "last_drift_reasons": None if r["last_drift_reasons"] is None
                else stored_reasons(r["last_drift_reasons"]),
                "last_drift_version": r["last_drift_version"],
                "last_drift_metrics": json_value(r["last_drift_metrics"]),
                "candidates": [c for c in pending if c["vehicle_id"] == r["vehicle_id"]
                               and c["sensor_id"] == r["sensor_id"]],
                **fleet_freshness(self.home, r, now),  # issue 25
            })
        return out

    def sql(self, query: str, params=None) -> pa.Table:
        """Run read-only SQL over the catalog and a view ``samples`` of every catalogued trial's
        rows (the contract's columns plus ``vehicle_id`` and ``trial_id``); returns an Arrow table."""
        with self._catalog.analytics(query) as con:
            rows = con.execute("SELECT data_path, json_exists(metadata, '$.extra_columns') FROM trials "
                               "ORDER BY trial_id").fetchall()
            con.execute(self._samples_view_sql([r[0] for r in rows], extra_columns=any(r[1] for r in rows), con=con))
            try:
                return con.sql(query, params=params).to_arrow_table()
            except duckdb.Error as e:  # the caller's query, not the store, is at fault
                raise StoreError(f"query failed: {str(e).splitlines()[0]}") from e

    def _publish_analytics(self, con) -> None:
        """Publish the analytics copy from the catalog connection ``con`` (Catalog.after_commit)."""
        rows = con.execute("SELECT data_path, json_exists(metadata, '$.extra_columns') FROM trials "
                           "ORDER BY trial_id").fetchall()
        # A view in a file can name only files DuckDB reads itself (no pyarrow dataset of an object store).
        paths = [r[0] for r in rows] if self.trials.files.duckdb_sources([]) is not None else []
        view = self._samples_view_sql(paths, extra_columns=any(r[1] for r in rows), con=con,
                                      view=f"VIEW {RAW_SCHEMA}.samples")
        publish_or_warn(con, self.home, view)

    def publish_analytics(self) -> Path | None:
        """Publish the analytics copy now (as after a commit; ``magcal sql`` when there is none yet)."""
        if self._catalog.dialect != "duckdb":
            return None
        with self._catalog.exclusive() as con:
            note_change(con)  # the copy is published as after any commit: when the connection closes
        return self.analytics_path

    @contextmanager
    def analytics(self):
        """A DuckDB connection on the analytics views and tables (storage.analytics,
        docs/queries.md): the copy's file read-only (published first when missing), or, with a
        PostgreSQL catalog, the same in memory from its tables read through the driver now."""
        if self._catalog.dialect == "duckdb":
            if not self.analytics_path.exists():
                self.publish_analytics()
            con = open_copy(self.analytics_path)
        else:
            with self._catalog.shared() as pg:  # one snapshot of every table (REPEATABLE READ)
                tables = {t: table_as_arrow(pg, t) for t in CATALOG_TABLES if t not in SECRET_TABLES}
            con = memory_copy(tables)
            rows = con.execute(f"SELECT data_path, json_exists(metadata, '$.extra_columns') FROM {RAW_SCHEMA}.trials "
                               "ORDER BY trial_id").fetchall()
            view = self._samples_view_sql([r[0] for r in rows], extra_columns=any(r[1] for r in rows), con=con,
                                          view=f"VIEW {RAW_SCHEMA}.samples")
            add_views(con, unit_factor_rows(con, f"{RAW_SCHEMA}.trials"), view)
        try:
            yield con
        finally:
            con.close()

    @property
    def analytics_path(self) -> Path | None:
        """The analytics copy engineers query (storage.analytics); None when the catalog is in PostgreSQL."""
        return analytics_path(self.home) if self._catalog.dialect == "duckdb" else None

    def _samples_view_sql(self, data_paths: list[str], extra_columns: bool = False, con=None,
                          view: str = "TEMP VIEW samples") -> str:
        """The ``samples`` view (``view``: what to create): the contract's columns, then (when any
        trial has them) every extra column of any trial by name, null in the trials without it."""
        columns = ", ".join(f'"{n}"' for n in TRIAL_SCHEMA.names)
        if not data_paths:
            typed = ", ".join(f"CAST(NULL AS {'TIMESTAMPTZ' if n == 'time' else 'BOOLEAN' if n == 'gps_valid' else 'DOUBLE'}) AS \"{n}\""
                              for n in TRIAL_SCHEMA.names)
            return (f"CREATE OR REPLACE {view} AS SELECT CAST(NULL AS VARCHAR) AS vehicle_id, "
                    f"CAST(NULL AS VARCHAR) AS trial_id, {typed} WHERE false")
        files = samples_source(self.trials.files, data_paths, con)  # storage.trial_files
        extras, union = "", ""
        if extra_columns:  # reading every file's schema costs a little: only when there is something to union
            extras = f", * EXCLUDE (vehicle, trial, {columns})"
            union = "union_by_name = true, "
        return (f"CREATE OR REPLACE {view} AS SELECT vehicle AS vehicle_id, trial AS trial_id, {columns}"
                f"{extras} FROM {files.format(union=union)}")

    def snapshot_catalog(self, dest: str | os.PathLike) -> Path:
        """Copy the catalog to ``dest`` (under the shared lock) for long ad-hoc sessions that must
        not block the store's writers."""
        dest = Path(dest)
        if self._catalog.dialect == "postgres":
            raise StoreError(f"the catalog is in PostgreSQL ({self._catalog.describe()}), not a file: query it "
                             "directly (readers never block its writers) or back it up with pg_dump")
        with self._catalog.shared_lock():
            shutil.copyfile(self.catalog_path, dest)
            wal = self.catalog_path.with_name(self.catalog_path.name + ".wal")
            if wal.exists():
                shutil.copyfile(wal, dest.with_name(dest.name + ".wal"))
        return dest

def _find_quality(quality, key: str):
    """A figure in the document's quality section, at the top or one level down (e.g. validation.*)."""
    if not isinstance(quality, dict):
        return None
    for name in (f"validation_{key}", key):
        if isinstance(quality.get(name), (int, float)):
            return quality[name]
    validation = quality.get("validation")
    if isinstance(validation, dict) and isinstance(validation.get(key), (int, float)):
        return validation[key]
    return None


__all__ = ["Store", "TrialRecord", "hash_secret", "check_document", "atomic_write_bytes", "resolve_home"]
