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

import dataclasses
import datetime as _dt
import hashlib
import json
import os
import secrets
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from calibration.reasons import upgrade_gates
from calibration.record import SCHEMA_VERSION as RECORD_SCHEMA_VERSION, RunRecord, read_run_record
from calibration.trial import TRIAL_KINDS, TrialData
from storage import _faults, candidates, leases
from storage.repositories.versions import VersionRepository, check_document  # noqa: F401  (re-exported)
from storage.catalog import load_sql, transaction
from storage.catalog_backend import migrate_catalog, open_catalog
from storage.errors import CatalogMissingError, ConflictError, NotFoundError, StoreError
from storage.atomic import (HOST, PENDING_PREFIX, atomic_write_bytes, fsync_dir,
                             left_by_dead_writer, pid_alive, temp_name)
from storage.ingest import DATA_FILE, StagedTrial, remove_tree, stage_file, stage_table
from storage.names import FINAL_RUN_STATUSES, RUN_STATUSES, TOKEN_ROLES, VERSION_STATUSES  # noqa: F401  (declared there)
from storage.paths import (check_run_id, check_trial_id, check_vehicle_id, inside, resolve_home,
                           safe_source_name)
from storage.redact import home_relative
from storage.rows import (epoch_us, fetch_dicts, from_epoch_us, gate_records, has_failed_gate, history_detail,
                          iso_utc, json_ready, json_text, json_value, reason_records, stored_reasons, utc_bound,
                          utc_now)
from storage.schema import TRIAL_SCHEMA
from storage.sensors import check_sensor_id
from storage.units import DEFAULT_UNITS, parse_units, stored_units

TOKEN_PREFIX = "mc_"


# --------------------------------------------------------------------------------------------
# Small helpers


def hash_secret(secret: str) -> str:
    """The SHA-256 (hex) under which a token secret is stored and looked up."""
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


# --------------------------------------------------------------------------------------------
# Records


@dataclass(frozen=True)
class TrialRecord:
    """A catalogued trial. ``created`` is False when an ingest found the same file already stored."""

    trial_id: str
    vehicle_id: str
    kind: str
    start_time: str
    end_time: str
    n_rows: int
    site_lat_deg: float | None
    site_lon_deg: float | None
    units: str
    content_sha256: str
    source_name: str
    ingested_at: str
    data_path: str
    columns_present: tuple[str, ...]
    metadata: dict
    created: bool = False

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_row(cls, row: dict, created: bool = False) -> "TrialRecord":
        return cls(trial_id=row["trial_id"], vehicle_id=row["vehicle_id"], kind=row["kind"],
                   start_time=iso_utc(row["start_time"]), end_time=iso_utc(row["end_time"]),
                   n_rows=int(row["n_rows"]), site_lat_deg=row["site_lat_deg"], site_lon_deg=row["site_lon_deg"],
                   units=str(stored_units(row["units"])), content_sha256=row["content_sha256"], source_name=row["source_name"],
                   ingested_at=iso_utc(row["ingested_at"]), data_path=row["data_path"],
                   columns_present=tuple(row["columns_present"] or ()), metadata=json_value(row["metadata"]) or {},
                   created=created)


_TRIAL_COLUMNS_SQL = ("trial_id, vehicle_id, kind, start_time, end_time, n_rows, site_lat_deg, site_lon_deg, units, "
                      "content_sha256, source_name, ingested_at, data_path, columns_present, metadata")


def _file_facts(args: dict) -> dict:
    """The catalog's facts of a trial being ingested, for its file's footer (storage.ingest.trial_file_facts)."""
    return {"vehicle_id": args["vehicle_id"], "kind": args["kind"], "units": args["units"],
            "source_name": args["source_name"], "ingested_at": iso_utc(args["ingested_at"]),
            "ingested_at_us": epoch_us(args["ingested_at"]),
            "metadata": json.loads(args["metadata_json"])}


def _lease_expiry(now: _dt.datetime) -> _dt.datetime:
    return now + _dt.timedelta(seconds=leases.run_lease_s())


def _abandoned_runs(con) -> list[dict]:
    """Running runs whose process is gone, each ``{"run_id", "error"}`` with the reason in words."""
    rows = con.execute("SELECT run_id, owner_host, owner_pid, lease_expires_at, created_at FROM calibration_runs "
                       "WHERE status = 'running'").fetchall()
    now = utc_now()
    found = []
    for run_id, host, pid, expires, created in rows:
        if host == HOST and pid is not None and pid != os.getpid() and not pid_alive(pid):
            why = f"its process {pid} on {host} is gone"
        elif expires is not None and expires < now:
            why = f"its lease ran out at {iso_utc(expires)} (process {pid} on {host} stopped renewing it)"
        elif expires is None and (now - created).total_seconds() > leases.LEGACY_RUN_STALE_S:
            why = f"it has no lease (started by an older magcal) and was still running after " \
                  f"{leases.LEGACY_RUN_STALE_S / 3600:g} h"
        else:
            continue
        found.append({"run_id": run_id, "error": f"abandoned: {why}; start the calibration again"})
    return found


# --------------------------------------------------------------------------------------------
# The store


class Store:
    """A magcal store rooted at one directory. Create with :meth:`Store.open`.

    Safe to use from several processes and threads at once: it holds no open connection.
    """

    def __init__(self, home: Path, catalog_url: str | None = None):
        self.home = home
        self._catalog = open_catalog(home, catalog_url)
        self.versions = VersionRepository(home, self._catalog)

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

    def data_files(self) -> dict[str, int]:
        """What the store holds outside the catalog: trial folders, published documents, version
        records and active tokens in the snapshot (counts)."""
        # A folder still carrying an ingest's pending marker is not data yet (see _recover).
        trials = sum(1 for d in (self.home / "trials").glob("vehicle=*/trial=*")
                     if not any(d.glob(PENDING_PREFIX + "*")))
        published = sum(1 for _ in (self.home / "published").glob("*.json")) + \
            sum(1 for _ in (self.home / "published").glob("*/*.json"))
        versions = sum(1 for _ in (self.home / "versions").glob("*/v*.json"))
        try:
            tokens = len(json.loads(self.token_snapshot_path.read_bytes()).get("tokens") or {})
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
        for entry in (self.home / "tmp").iterdir():
            if left_by_dead_writer(entry):
                remove_tree(entry) if entry.is_dir() else entry.unlink(missing_ok=True)
        known = {row[0] for row in con.execute("SELECT data_path FROM trials").fetchall()}
        for trial_dir in (self.home / "trials").glob("vehicle=*/trial=*"):
            markers = list(trial_dir.glob(PENDING_PREFIX + "*"))
            if not markers:
                continue
            if trial_dir.relative_to(self.home).as_posix() in known:  # committed; killed before the tidy-up
                for marker in markers:
                    marker.unlink(missing_ok=True)
            elif all(left_by_dead_writer(m) for m in markers):  # renamed in, killed before COMMIT
                remove_tree(trial_dir)
        for folder in ("published", "published/*", "auth"):
            for stray in self.home.glob(f"{folder}/.tmp-*"):
                stray.unlink(missing_ok=True)
        # Published documents, version records and audit files behind the catalog (a crash after
        # the commit, or a store made before they were written), and the token snapshot.
        self.versions.recover_files(con)
        self._write_token_snapshot(con, only_if_stale=True)
        with transaction(con):
            self._mark_abandoned(con)

    def _staging_dir(self) -> Path:
        path = self.home / "tmp" / temp_name("ingest")
        path.mkdir(parents=True)
        return path

    def _ensure_vehicle(self, con, vehicle_id: str) -> None:
        con.execute("INSERT INTO vehicles VALUES (?, ?) ON CONFLICT DO NOTHING", [vehicle_id, utc_now()])

    # ---- ingest ----------------------------------------------------------------------------

    def ingest_file(self, path: str | os.PathLike, *, vehicle_id: str, kind: str, units: str | None = None,
                    source_name: str | None = None, metadata: dict | None = None) -> TrialRecord:
        """Check and store a CSV or Parquet trial log (docs/trial-log.md); the format is told by content.

        Parameters
        ----------
        path : the file to read (a server's upload temporary, a CLI argument)
        vehicle_id : the vehicle the log belongs to (see :func:`storage.paths.check_vehicle_id`)
        kind : one of ``calibration.trial.TRIAL_KINDS``
        units : the units of mag_x/y/z, recorded with the trial: ``counts`` (a sensor's own units,
            the default), ``counts:<sensor>``, ``nT``, ``uT``/``µT``, ``mG`` or ``G`` (see
            :mod:`storage.units`); the numbers are stored as logged and converted to nT on load
        source_name : the name the user knows the file by (messages and catalog; never a path)
        metadata : extra JSON-able facts about the trial (for example onboard compass offsets)

        Returns the :class:`TrialRecord`; ``created`` is False when the same bytes were already
        stored for this vehicle and kind (nothing new is stored). Raises :class:`IngestError`.
        """
        path = Path(path)
        label = safe_source_name(source_name) if source_name else str(path)
        args = self._ingest_args(vehicle_id, kind, units, metadata)
        args["source_name"] = safe_source_name(source_name or path.name)
        staging = self._staging_dir()
        try:
            staged = stage_file(path, label, staging, _file_facts(args))
            return self._commit_trial(staged, **args)
        finally:
            remove_tree(staging)

    def ingest_table(self, table: pa.Table | pa.RecordBatchReader, *, vehicle_id: str, kind: str,
                     units: str | None = None, source_name: str | None = None, content_hash: str | None = None,
                     metadata: dict | None = None) -> TrialRecord:
        """Check and store a trial given as an Arrow table with docs/trial-log.md column names.

        The entry point for importers of other formats (a MAVLink log converted to a table):
        ``content_hash`` should be the SHA-256 (hex) of the original file, so importing it again
        is recognised; without it the table's Arrow IPC bytes are hashed.
        """
        args = self._ingest_args(vehicle_id, kind, units, metadata)
        label = source_name or "(table)"
        if content_hash is not None and not (isinstance(content_hash, str) and len(content_hash) >= 16
                                             and all(c in "0123456789abcdef" for c in content_hash)):
            raise StoreError(f"content_hash must be a lower-case hex digest, got {content_hash!r}")
        args["source_name"] = safe_source_name(label)
        staging = self._staging_dir()
        try:
            staged = stage_table(table, label, staging, content_hash, _file_facts(args))
            return self._commit_trial(staged, **args)
        finally:
            remove_tree(staging)

    @staticmethod
    def _ingest_args(vehicle_id, kind, units, metadata) -> dict:
        check_vehicle_id(vehicle_id)
        if kind not in TRIAL_KINDS:
            raise StoreError(f"trial kind must be one of {', '.join(TRIAL_KINDS)}, got {kind!r}")
        units_given = units is not None
        units = str(parse_units(DEFAULT_UNITS if units is None else units))
        if metadata is not None and not isinstance(metadata, dict):
            raise StoreError(f"metadata must be a dict, got {type(metadata).__name__}")
        return {"vehicle_id": vehicle_id, "kind": kind, "units": units, "units_given": units_given,
                "metadata_json": json_text(metadata or {}), "ingested_at": utc_now()}

    def _commit_trial(self, staged: StagedTrial, *, vehicle_id: str, kind: str, units: str, source_name: str,
                      metadata_json: str, ingested_at: _dt.datetime, units_given: bool = True) -> TrialRecord:
        trial_id = "t_" + staged.content_sha256[:16]
        rel = f"trials/vehicle={vehicle_id}/trial={trial_id}"
        final = inside(self.home, "trials", f"vehicle={vehicle_id}", f"trial={trial_id}")
        with self._catalog.exclusive() as con:
            row = con.execute(f"SELECT {_TRIAL_COLUMNS_SQL} FROM trials WHERE content_sha256 = ? OR trial_id = ?",
                              [staged.content_sha256, trial_id])
            existing = fetch_dicts(row)
            if existing:
                record = TrialRecord.from_row(existing[0])
                if record.vehicle_id != vehicle_id:
                    raise ConflictError(
                        f"{source_name}: the same file is already stored as trial {record.trial_id} of vehicle "
                        f"{record.vehicle_id}; a log belongs to one vehicle — check the vehicle id")
                if record.kind != kind:
                    raise ConflictError(
                        f"{source_name}: the same file is already stored as trial {record.trial_id} of kind "
                        f"{record.kind!r}, not {kind!r}")
                if units_given and record.units != units:  # not given: the stored units stand
                    raise ConflictError(
                        f"{source_name}: the same file is already stored as trial {record.trial_id} in {record.units}, "
                        f"not {units}; a log's units do not change — check --units")
                return record
            if staged.extra_columns:
                # Listed for people and for later checks of specific channels; kept in the Parquet.
                metadata_json = json_text(dict(json_value(metadata_json),
                                            extra_columns=[{"name": n, "type": t} for n, t in staged.extra_columns]))
            final.parent.mkdir(parents=True, exist_ok=True)
            if final.exists():  # the same bytes, left by a process killed between rename and commit
                remove_tree(final)
            marker_name = f"{PENDING_PREFIX}{os.getpid()}@{HOST}"
            (staged.staging_dir / marker_name).touch()
            os.rename(staged.staging_dir, final)
            fsync_dir(final.parent)
            try:
                _faults.hook("ingest_before_commit", self.home)
                with transaction(con):
                    self._ensure_vehicle(con, vehicle_id)
                    con.execute(
                        f"INSERT INTO trials ({_TRIAL_COLUMNS_SQL}, file_sha256) "
                        "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        [trial_id, vehicle_id, kind, from_epoch_us(staged.start_us), from_epoch_us(staged.end_us),
                         staged.n_rows, staged.site_lat_deg, staged.site_lon_deg, units, staged.content_sha256,
                         source_name, ingested_at, rel, list(staged.columns_present), metadata_json,
                         staged.file_sha256])
            except BaseException:
                remove_tree(final)
                raise
            _faults.hook("ingest_after_commit", self.home)
            (final / marker_name).unlink(missing_ok=True)
            return self._get_trial(con, trial_id, created=True)

    # ---- trials ----------------------------------------------------------------------------

    def _get_trial(self, con, trial_id: str, created: bool = False) -> TrialRecord:
        rows = fetch_dicts(con.execute(f"SELECT {_TRIAL_COLUMNS_SQL} FROM trials WHERE trial_id = ?", [trial_id]))
        if not rows:
            raise NotFoundError(f"no trial {trial_id} in the store at {self.home}")
        return TrialRecord.from_row(rows[0], created=created)

    def get_trial(self, trial_id: str) -> TrialRecord:
        check_trial_id(trial_id)
        with self._catalog.shared() as con:
            return self._get_trial(con, trial_id)

    def _page(self, table: str, columns: str, equal: dict, time_column: str, since, until, order: str,
              limit: int, offset: int, among: tuple[str, list] | None = None) -> tuple[list[dict], int]:
        """One page of ``table`` and the total: columns equal to the non-None values of ``equal``,
        ``time_column`` within [since, until], ``among`` = (column, values) the column in those
        values; values bound, names from this module only."""
        where, params = ["1=1"], []
        if among is not None:
            where.append(f"list_contains(?, {among[0]})")
            params.append(list(among[1]))
        for column, value in equal.items():
            if value is not None:
                where.append(f"{column} = ?")
                params.append(value)
        if since is not None:
            where.append(f"{time_column} >= ?")
            params.append(utc_bound(since, "since"))
        if until is not None:
            where.append(f"{time_column} <= ?")
            params.append(utc_bound(until, "until"))
        clause = " AND ".join(where)
        with self._catalog.shared() as con:
            total = con.execute(f"SELECT count(*) FROM {table} WHERE {clause}", params).fetchone()[0]
            rows = fetch_dicts(con.execute(f"SELECT {columns} FROM {table} WHERE {clause} ORDER BY {order} LIMIT ? OFFSET ?",
                                     params + [int(limit), int(offset)]))
        return rows, int(total)

    def list_trials(self, vehicle_id: str | None = None, kind: str | None = None, since=None, until=None,
                    limit: int = 50, offset: int = 0) -> tuple[list[TrialRecord], int]:
        """Trials, newest first, filtered by vehicle, kind and start time; returns (page, total)."""
        equal = {"vehicle_id": None if vehicle_id is None else check_vehicle_id(vehicle_id), "kind": kind}
        rows, total = self._page("trials", _TRIAL_COLUMNS_SQL, equal, "start_time", since, until,
                                 "start_time DESC, trial_id", limit, offset)
        return [TrialRecord.from_row(r) for r in rows], int(total)

    def trial_path(self, trial_id: str) -> Path:
        """The Parquet file of a catalogued trial."""
        return self.home / self.get_trial(trial_id).data_path / DATA_FILE

    def trial_table(self, trial_id: str) -> pa.Table:
        """A trial's samples in the canonical schema (:data:`storage.schema.TRIAL_SCHEMA`)."""
        return self._read_trial_table(trial_id, self.trial_path(trial_id))

    def _read_trial_table(self, trial_id: str, path: Path) -> pa.Table:
        try:
            return pq.read_table(path, schema=TRIAL_SCHEMA)
        except (OSError, pa.ArrowException) as e:
            raise StoreError(f"trial {trial_id}: its data file {path} cannot be read ({e}); "
                             "restore the trials/ folder from a backup") from e

    def load_trial(self, trial_id: str) -> TrialData:
        """A trial as :class:`calibration.trial.TrialData` (nulls become NaN, or False for gps_valid).

        The one road from the store to the numerics: ``mag`` in a physical unit is converted to
        nT here by its exact factor (``units`` is then ``"nT"``); counts stay as stored.
        """
        record = self.get_trial(trial_id)  # one catalog read: the record gives the path too
        path = self.home / record.data_path / DATA_FILE
        table = self._read_trial_table(trial_id, path)
        units = stored_units(record.units)
        factor = units.nT_per_unit
        columns = {}
        for name in TRIAL_SCHEMA.names:
            col = table.column(name)
            if name == "time":
                columns[name] = col.cast(pa.int64()).to_numpy() / 1e6
            elif name == "gps_valid":
                columns[name] = col.fill_null(False).to_numpy()
            elif name in ("mag_x", "mag_y", "mag_z") and factor is not None and factor != 1.0:
                columns[name] = col.to_numpy() * factor
            else:
                columns[name] = col.to_numpy()
        from storage.currents import current_arrays
        columns.update(current_arrays(path))  # current_*_a when stored (issue 16)
        trial = TrialData.from_columns(columns, units=units.fitted_units, kind=record.kind, trial_id=trial_id)
        return dataclasses.replace(trial, extra=dict(record.metadata))

    def latest_trial_set(self, vehicle_id: str) -> dict[str, str]:
        """The newest trial of each kind for a vehicle: calibration and out_and_back, and
        validation when there is one. Raises NotFoundError when calibration or out_and_back is missing."""
        check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            rows = con.execute(
                "SELECT kind, trial_id FROM (SELECT kind, trial_id, row_number() OVER (PARTITION BY kind "
                "ORDER BY start_time DESC, trial_id DESC) AS rn FROM trials WHERE vehicle_id = ? "
                "AND kind IN ('calibration', 'out_and_back', 'validation')) AS newest WHERE rn = 1",
                [vehicle_id]).fetchall()
        found = dict(rows)
        missing = [k for k in ("calibration", "out_and_back") if k not in found]
        if missing:
            raise NotFoundError(f"vehicle {vehicle_id} has no {' and no '.join(missing)} trial; "
                                "ingest one before calibrating")
        return found

    def list_vehicles(self) -> list[dict]:
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT vehicle_id, created_at FROM vehicles ORDER BY vehicle_id"))
        return [{"vehicle_id": r["vehicle_id"], "created_at": iso_utc(r["created_at"])} for r in rows]

    # ---- calibration runs ------------------------------------------------------------------

    def create_run(self, vehicle_id: str, inputs: dict, parameters: dict) -> str:
        """Record a calibration run as 'running', owned by this process (see :mod:`storage.leases`:
        its lease is renewed until the run finishes); return its id."""
        check_vehicle_id(vehicle_id)
        run_id = "run_" + uuid.uuid4().hex[:16]
        now = utc_now()
        with self._catalog.exclusive() as con, transaction(con):
            self._ensure_vehicle(con, vehicle_id)
            con.execute("INSERT INTO calibration_runs (run_id, vehicle_id, status, inputs, parameters, created_at, "
                        "owner_host, owner_pid, lease_expires_at) VALUES (?, ?, 'running', ?, ?, ?, ?, ?, ?)",
                        [run_id, vehicle_id, json_text(dict(inputs or {}, schema_version=RECORD_SCHEMA_VERSION)),
                         json_text(parameters or {}), now, HOST, os.getpid(), _lease_expiry(now)])
        leases.HEARTBEAT.hold(self, run_id)
        return run_id

    def claim_run(self, run_id: str) -> None:
        """Take over a running run created by another process (the API hands runs to workers):
        this process now owns it and renews its lease. ConflictError if it is no longer running."""
        check_run_id(run_id)
        with self._catalog.exclusive() as con, transaction(con):
            status = self._check_run_exists(con, run_id)
            if status != "running":
                raise ConflictError(f"run {run_id} is {status}, not running: it cannot be taken over")
            self._own_run(con, run_id)
        leases.HEARTBEAT.hold(self, run_id)

    @staticmethod
    def _own_run(con, run_id: str) -> bool:
        """Make this process the owner of a running run and renew its lease; False if not running."""
        return con.execute("UPDATE calibration_runs SET owner_host = ?, owner_pid = ?, lease_expires_at = ? "
                           "WHERE run_id = ? AND status = 'running' RETURNING run_id",
                           [HOST, os.getpid(), _lease_expiry(utc_now()), run_id]).fetchone() is not None

    def renew_run_leases(self, run_ids: list[str]) -> list[str]:
        """Renew the leases of those of ``run_ids`` this process still owns and that still run;
        return them (the heartbeat thread calls this)."""
        if not run_ids:
            return []
        with self._catalog.exclusive() as con, transaction(con):
            rows = con.execute("UPDATE calibration_runs SET lease_expires_at = ? WHERE status = 'running' "
                               "AND owner_host = ? AND owner_pid = ? AND list_contains(?, run_id) RETURNING run_id",
                               [_lease_expiry(utc_now()), HOST, os.getpid(), list(run_ids)]).fetchall()
        return [r[0] for r in rows]

    def mark_abandoned_runs(self) -> list[dict]:
        """Mark 'failed' every running run whose process is gone (a dead process of this host, or a
        lease that ran out); return them as ``{"run_id", "error"}``. Cheap when there are none."""
        with self._catalog.shared() as con:
            if not _abandoned_runs(con):
                return []
        with self._catalog.exclusive() as con, transaction(con):
            return self._mark_abandoned(con)

    @staticmethod
    def _mark_abandoned(con) -> list[dict]:
        found = _abandoned_runs(con)
        now = utc_now()
        for run in found:
            con.execute("UPDATE calibration_runs SET status = 'failed', error = ?, finished_at = ?, "
                        "metrics = coalesce(metrics, '{}') WHERE run_id = ? AND status = 'running'",
                        [run["error"], now, run["run_id"]])
        return found

    def _check_run_exists(self, con, run_id: str) -> str:
        row = con.execute("SELECT status FROM calibration_runs WHERE run_id = ?", [run_id]).fetchone()
        if row is None:
            raise NotFoundError(f"no calibration run {run_id}")
        return row[0]

    def record_run_step(self, run_id: str, step: str, inputs: dict, outputs: dict, duration_s: float) -> None:
        """Append one step (its inputs, outputs and duration [s]) to a run; the process that
        records into a running run owns it (and renews its lease) from then on."""
        check_run_id(run_id)
        with self._catalog.exclusive() as con, transaction(con):
            self._check_run_exists(con, run_id)
            owned = self._own_run(con, run_id)
            con.execute("INSERT INTO run_steps SELECT ?, coalesce(max(seq), 0) + 1, ?, ?, ?, ?, ? "
                        "FROM run_steps WHERE run_id = ?",
                        [run_id, str(step), json_text(inputs or {}), json_text(outputs or {}), float(duration_s), utc_now(),
                         run_id])
        if owned:
            leases.HEARTBEAT.hold(self, run_id)

    def record_backstep_passes(self, run_id: str, passes: list[dict]) -> None:
        """Store every back-stepping pass of a run (replacing any recorded before), in order."""
        check_run_id(run_id)
        with self._catalog.exclusive() as con, transaction(con):
            self._check_run_exists(con, run_id)
            owned = self._own_run(con, run_id)
            con.execute("DELETE FROM backstep_passes WHERE run_id = ?", [run_id])
            for i, p in enumerate(passes, start=1):
                con.execute("INSERT INTO backstep_passes VALUES (?, ?, ?)", [run_id, i, json_text(p)])
        if owned:
            leases.HEARTBEAT.hold(self, run_id)

    def finish_run(self, run_id: str, status: str, metrics: dict, gates: list[dict], error: str | None = None,
                   version: int | None = None) -> None:
        """Close a running run with its outcome, metrics and gate results (see
        :func:`gate_records`: each with its ``code`` and ``message``)."""
        check_run_id(run_id)
        if status not in FINAL_RUN_STATUSES:
            raise StoreError(f"run status must be one of {', '.join(FINAL_RUN_STATUSES)}, got {status!r}")
        error = home_relative(error, self.home)  # never the server's absolute paths (issue 13 item 8)
        with self._catalog.exclusive() as con, transaction(con):
            current = self._check_run_exists(con, run_id)
            if current != "running":
                raise ConflictError(f"run {run_id} is already finished ({current})")
            con.execute("UPDATE calibration_runs SET status = ?, metrics = ?, error = ?, version = ?, finished_at = ? "
                        "WHERE run_id = ?",
                        [status, json_text(metrics or {}), error, version, utc_now(), run_id])
            con.execute("DELETE FROM gate_results WHERE run_id = ?", [run_id])
            for i, gate in enumerate(gate_records(gates), start=1):
                con.execute("INSERT INTO gate_results VALUES (?, ?, ?, ?, ?)",
                            [run_id, i, str(gate.get("name", f"gate {i}")), gate.get("passed"), json_text(gate)])
        leases.HEARTBEAT.release(run_id)

    def get_run(self, run_id: str) -> dict:
        """A run with its steps, back-stepping passes and gate results."""
        check_run_id(run_id)
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT * FROM calibration_runs WHERE run_id = ?", [run_id]))
            if not rows:
                raise NotFoundError(f"no calibration run {run_id}")
            steps = fetch_dicts(con.execute("SELECT seq, step, inputs, outputs, duration_s, recorded_at FROM run_steps "
                                      "WHERE run_id = ? ORDER BY seq", [run_id]))
            passes = con.execute("SELECT data FROM backstep_passes WHERE run_id = ? ORDER BY pass_index",
                                 [run_id]).fetchall()
            gates = con.execute("SELECT data FROM gate_results WHERE run_id = ? ORDER BY seq", [run_id]).fetchall()
        run = self._run_dict(rows[0])
        run["steps"] = [{"seq": s["seq"], "step": s["step"], "inputs": json_value(s["inputs"]),
                         "outputs": json_value(s["outputs"]), "duration_s": s["duration_s"],
                         "recorded_at": iso_utc(s["recorded_at"])} for s in steps]
        run["passes"] = [json_value(p[0]) for p in passes]
        run["gates"] = upgrade_gates([json_value(g[0]) for g in gates])
        return run

    def get_run_record(self, run_id: str) -> RunRecord:
        """A run as the typed :class:`calibration.record.RunRecord`, a record written by an earlier
        schema version brought forward by its numbered upgrades (RecordError when it cannot be read)."""
        return read_run_record(self.get_run(run_id))

    @staticmethod
    def _run_dict(row: dict) -> dict:
        inputs = json_value(row["inputs"])
        # The record's schema version is kept with the run's inputs; runs written before it have none (version 1).
        version = inputs.pop("schema_version", None) if isinstance(inputs, dict) else None
        return {"run_id": row["run_id"], "vehicle_id": row["vehicle_id"], "status": row["status"],
                **({} if version is None else {"schema_version": version}),
                "inputs": inputs, "parameters": json_value(row["parameters"]),
                "metrics": json_value(row["metrics"]), "error": row["error"], "version": row["version"],
                "created_at": iso_utc(row["created_at"]), "finished_at": iso_utc(row["finished_at"])}

    def list_runs(self, vehicle_id: str | None = None, since=None, until=None, status: str | None = None,
                  limit: int = 50, offset: int = 0, reason: str | None = None) -> tuple[list[dict], int]:
        """Runs, newest first; returns (page, total). Runs whose process is gone are marked
        failed first (:meth:`mark_abandoned_runs`), so 'running' means running. ``reason``: only
        runs with a failed gate of that code or caused by it (``backstep_implausible_sz``…)."""
        if status is not None and status not in RUN_STATUSES:
            raise StoreError(f"run status must be one of {', '.join(RUN_STATUSES)}, got {status!r}")
        self.mark_abandoned_runs()
        equal = {"vehicle_id": None if vehicle_id is None else check_vehicle_id(vehicle_id), "status": status}
        among = None
        if reason is not None:
            with self._catalog.shared() as con:
                gates: dict[str, list] = {}
                for run_id, data in con.execute("SELECT run_id, data FROM gate_results WHERE NOT passed "
                                                "ORDER BY run_id, seq").fetchall():
                    gates.setdefault(run_id, []).append(json_value(data))
            among = ("run_id", [r for r, g in gates.items() if has_failed_gate(g, str(reason))])
        rows, total = self._page("calibration_runs", "*", equal, "created_at", since, until,
                                 "created_at DESC, run_id", limit, offset, among)
        return [self._run_dict(r) for r in rows], int(total)

    # ---- drift checks ----------------------------------------------------------------------

    def record_drift_check(self, vehicle_id: str, trial_id: str, version: int | None, metrics: dict,
                           flagged: bool, reasons: list) -> int:
        """Store a drift check; ``reasons`` are Reason objects or records (see :func:`reason_records`)."""
        check_vehicle_id(vehicle_id)
        check_trial_id(trial_id)
        with self._catalog.exclusive() as con, transaction(con):
            self._ensure_vehicle(con, vehicle_id)
            return con.execute(
                "INSERT INTO drift_checks (vehicle_id, trial_id, version, metrics, flagged, reasons, checked_at) "
                "VALUES (?, ?, ?, ?, ?, ?, ?) RETURNING id",
                [vehicle_id, trial_id, version, json_text(metrics or {}), bool(flagged), json_text(reason_records(reasons)),
                 utc_now()]).fetchone()[0]

    def list_drift_checks(self, vehicle_id: str | None = None, limit: int = 50,
                          offset: int = 0, reason: str | None = None) -> tuple[list[dict], int]:
        """Drift checks, newest first; returns (page, total). ``reason``: only checks with a
        reason of that code (``drift_heading_rms``…; ``legacy`` for ones stored before codes)."""
        if vehicle_id is not None:
            check_vehicle_id(vehicle_id)
        ids = None
        with self._catalog.shared() as con:
            if reason is not None:
                ids = [i for i, text in con.execute("SELECT id, reasons FROM drift_checks WHERE ? IS NULL OR "
                                                    "vehicle_id = ?", [vehicle_id, vehicle_id]).fetchall()
                       if any(x["code"] == reason for x in stored_reasons(text))]
            among = "? IS NULL OR list_contains(?, id)"
            total = con.execute(f"SELECT count(*) FROM drift_checks WHERE (? IS NULL OR vehicle_id = ?) AND ({among})",
                                [vehicle_id, vehicle_id, ids, ids]).fetchone()[0]
            rows = fetch_dicts(con.execute(f"SELECT * FROM drift_checks WHERE (? IS NULL OR vehicle_id = ?) AND ({among}) "
                                     "ORDER BY checked_at DESC, id DESC LIMIT ? OFFSET ?",
                                     [vehicle_id, vehicle_id, ids, ids, int(limit), int(offset)]))
        return [dict(r, metrics=json_value(r["metrics"]), reasons=stored_reasons(r["reasons"]),
                     checked_at=iso_utc(r["checked_at"])) for r in rows], int(total)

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
            })
        return out

    def sql(self, query: str, params=None) -> pa.Table:
        """Run read-only SQL over the catalog and a view ``samples`` of every catalogued trial's
        rows (the contract's columns plus ``vehicle_id`` and ``trial_id``); returns an Arrow table."""
        with self._catalog.analytics(query) as con:
            rows = con.execute("SELECT data_path, json_exists(metadata, '$.extra_columns') FROM trials "
                               "ORDER BY trial_id").fetchall()
            con.execute(self._samples_view_sql([r[0] for r in rows], extra_columns=any(r[1] for r in rows)))
            try:
                return con.sql(query, params=params).to_arrow_table()
            except duckdb.Error as e:  # the caller's query, not the store, is at fault
                raise StoreError(f"query failed: {str(e).splitlines()[0]}") from e

    def _samples_view_sql(self, data_paths: list[str], extra_columns: bool = False) -> str:
        """The ``samples`` view: the contract's columns, then (when any trial has them) every
        extra column of any trial by name, null in the trials without it."""
        columns = ", ".join(f'"{n}"' for n in TRIAL_SCHEMA.names)
        if not data_paths:
            typed = ", ".join(f"CAST(NULL AS {'TIMESTAMPTZ' if n == 'time' else 'BOOLEAN' if n == 'gps_valid' else 'DOUBLE'}) AS \"{n}\""
                              for n in TRIAL_SCHEMA.names)
            return (f"CREATE OR REPLACE TEMP VIEW samples AS SELECT CAST(NULL AS VARCHAR) AS vehicle_id, "
                    f"CAST(NULL AS VARCHAR) AS trial_id, {typed} WHERE false")
        files = ", ".join("'" + str(self.home / p / DATA_FILE).replace("'", "''") + "'" for p in data_paths)
        extras, union = "", ""
        if extra_columns:  # reading every file's schema costs a little: only when there is something to union
            extras = f", * EXCLUDE (vehicle, trial, {columns})"
            union = "union_by_name = true, "
        return (f"CREATE OR REPLACE TEMP VIEW samples AS SELECT vehicle AS vehicle_id, trial AS trial_id, {columns}"
                f"{extras} FROM read_parquet([{files}], hive_partitioning = true, {union}"
                "hive_types = {'vehicle': VARCHAR, 'trial': VARCHAR})")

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

    # ---- tokens ----------------------------------------------------------------------------

    def create_token(self, role: str, vehicle_id: str | None = None, label: str | None = None) -> tuple[str, str]:
        """Create an API token; return (token_id, secret). Only the secret's SHA-256 is stored:
        the secret cannot be shown again."""
        if role not in TOKEN_ROLES:
            raise StoreError(f"token role must be one of {', '.join(TOKEN_ROLES)}, got {role!r}")
        if (role == "vehicle") != (vehicle_id is not None):
            raise StoreError("a vehicle token needs a vehicle_id, and only a vehicle token may have one")
        if vehicle_id is not None:
            check_vehicle_id(vehicle_id)
        token_id = "tok_" + secrets.token_hex(6)
        secret = TOKEN_PREFIX + secrets.token_urlsafe(32)
        with self._catalog.exclusive() as con:
            with transaction(con):
                con.execute("INSERT INTO tokens VALUES (?, ?, ?, ?, ?, NULL, ?)",
                            [token_id, role, vehicle_id, hash_secret(secret), utc_now(), label])
            self._write_token_snapshot(con)
        return token_id, secret

    def revoke_token(self, token_id: str) -> None:
        with self._catalog.exclusive() as con:
            with transaction(con):
                row = con.execute("SELECT revoked_at FROM tokens WHERE token_id = ?", [token_id]).fetchone()
                if row is None:
                    raise NotFoundError(f"no token {token_id!r}")
                if row[0] is None:
                    con.execute("UPDATE tokens SET revoked_at = ? WHERE token_id = ?", [utc_now(), token_id])
            self._write_token_snapshot(con)

    def list_tokens(self) -> list[dict]:
        """Every token (no secrets, no hashes), newest first."""
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT token_id, role, vehicle_id, label, created_at, revoked_at FROM tokens "
                                     "ORDER BY created_at DESC, token_id"))
        return [dict(r, created_at=iso_utc(r["created_at"]), revoked_at=iso_utc(r["revoked_at"]),
                     active=r["revoked_at"] is None) for r in rows]

    @property
    def token_snapshot_path(self) -> Path:
        return self.home / "auth" / "tokens.json"

    def read_token_snapshot(self) -> dict:
        """``{"tokens": {sha256: {"token_id", "role", "vehicle_id"}}}`` of the active tokens, from
        the snapshot file (no catalog access); empty when there are none."""
        try:
            return json.loads(self.token_snapshot_path.read_bytes())
        except FileNotFoundError:
            return {"tokens": {}}

    def _write_token_snapshot(self, con, only_if_stale: bool = False) -> None:
        rows = con.execute("SELECT secret_sha256, token_id, role, vehicle_id FROM tokens WHERE revoked_at IS NULL "
                           "ORDER BY token_id").fetchall()
        data = json.dumps({"tokens": {h: {"token_id": t, "role": r, "vehicle_id": v} for h, t, r, v in rows}},
                          sort_keys=True, indent=1).encode()
        path = self.token_snapshot_path
        if only_if_stale and path.exists() and path.read_bytes() == data:
            return
        atomic_write_bytes(path, data)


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
