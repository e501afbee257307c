"""Trials: ingest of trial logs into Parquet, their catalog rows, and reading them back.

Owns the ``trials`` table and ``<home>/trials/vehicle=<id>/trial=<trial id>/part-0.parquet``
(see storage/README.md, "Crash safety": staged in ``tmp/`` with no lock held, renamed in with a
pending marker and committed under the exclusive lock; a trial exists when its row exists).
The trial-log contract is docs/trial-log.md.

May import: calibration (trial types and kinds), storage's helper modules, pyarrow, the standard library.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

from calibration.trial import TRIAL_KINDS, TrialData
from storage import _faults
from storage.atomic import temp_name
from storage.catalog import note_change, transaction
from storage.currents import current_arrays
from storage.errors import ConflictError, NotFoundError, StoreError
from storage.trial_files import TrialFiles
from storage.ingest import StagedTrial, remove_tree, stage_file, stage_table, with_check_results
from storage.log_checks import check_counts_scale
from storage.log_options import LogOptions, given_facts
from storage.paths import check_trial_id, check_vehicle_id, safe_source_name
from storage.rows import epoch_us, fetch_dicts, fetch_page, from_epoch_us, iso_utc, json_text, json_value, utc_now
from storage.schema import TRIAL_SCHEMA, trial_arrays
from storage.units import DEFAULT_UNITS, parse_units, stored_units
from storage.vehicles import ensure_vehicle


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


@dataclass(frozen=True)
class TrialSource:
    """One trial of a bulk ingest (:meth:`TrialRepository.ingest_many`): a log file (``path``) or
    an Arrow table (``table``), exactly one, with the facts :meth:`TrialRepository.ingest_file` and
    :meth:`TrialRepository.ingest_table` take (``content_hash``: a table's only)."""

    vehicle_id: str
    kind: str
    path: str | os.PathLike | None = None
    table: pa.Table | pa.RecordBatchReader | None = None
    units: str | None = None
    source_name: str | None = None
    content_hash: str | None = None
    metadata: dict | None = None
    options: LogOptions | None = None


#: Trials :meth:`TrialRepository.ingest_many` stages at once.
STAGING_THREADS = 4

TRIAL_COLUMNS_SQL = ("trial_id, vehicle_id, kind, start_time, end_time, n_rows, site_lat_deg, site_lon_deg, units, "
                     "content_sha256, source_name, ingested_at, data_path, columns_present, metadata")


def file_facts(args: dict) -> dict:
    """The catalog's facts of a trial being ingested, for its file's footer (storage.ingest.trial_file_facts)."""
    return {"vehicle_id": args["vehicle_id"], "kind": args["kind"], "units": args["units"],
            "source_name": args["source_name"], "ingested_at": iso_utc(args["ingested_at"]),
            "ingested_at_us": epoch_us(args["ingested_at"]),
            "metadata": json.loads(args["metadata_json"])}


def ingest_args(vehicle_id, kind, units, metadata) -> dict:
    """The checked catalog facts of an ingest (vehicle, kind, units, metadata, time); StoreError if one is wrong."""
    check_vehicle_id(vehicle_id)
    if kind not in TRIAL_KINDS:
        raise StoreError(f"trial kind must be one of {', '.join(TRIAL_KINDS)}, got {kind!r}")
    units_given = units is not None
    units = str(parse_units(DEFAULT_UNITS if units is None else units))
    if metadata is not None and not isinstance(metadata, dict):
        raise StoreError(f"metadata must be a dict, got {type(metadata).__name__}")
    return {"vehicle_id": vehicle_id, "kind": kind, "units": units, "units_given": units_given,
            "metadata_json": json_text(metadata or {}), "ingested_at": utc_now()}


def _counts_scale(trial_id: str, metadata: dict) -> tuple[str, str | None, float | None]:
    """(trial id, sensor, median |raw|) of a trial in counts, from its metadata (the units check's result)."""
    return trial_id, metadata.get("sensor_id"), (metadata.get("field_check") or {}).get("median_field")


class TrialRepository:
    """The trials of the store at ``home`` (built by :class:`storage.store.Store` as ``store.trials``)."""

    def __init__(self, home: Path, catalog, files: TrialFiles):
        self.home = home
        self._catalog = catalog
        #: Where the trial files live (MAGCAL_TRIALS_URL, default <home>/trials; storage.trial_files).
        self.files = files

    # ---- ingest ----------------------------------------------------------------------------

    def ingest_file(self, path: str | os.PathLike, *, vehicle_id: str, kind: str, units: str | None = None,
                    source_name: str | None = None, metadata: dict | None = None,
                    options: LogOptions | None = None) -> TrialRecord:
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
        options : what the caller tells about the log (:class:`storage.log_options.LogOptions`: site,
            start of a boot clock, window), kept in ``metadata["given"]``

        Returns the :class:`TrialRecord`; ``created`` is False when the same bytes were already
        stored for this vehicle and kind (nothing new is stored). Raises :class:`IngestError`.
        """
        return self.ingest_many([TrialSource(vehicle_id, kind, path=path, units=units, source_name=source_name,
                                             metadata=metadata, options=options)])[0]

    def ingest_table(self, table: pa.Table | pa.RecordBatchReader, *, vehicle_id: str, kind: str,
                     units: str | None = None, source_name: str | None = None, content_hash: str | None = None,
                     metadata: dict | None = None, options: LogOptions | None = None) -> TrialRecord:
        """Check and store a trial given as an Arrow table with docs/trial-log.md column names.

        The entry point for importers of other formats (a MAVLink log converted to a table):
        ``content_hash`` should be the SHA-256 (hex) of the original file, so importing it again
        is recognised; without it the table's Arrow IPC bytes are hashed.
        """
        return self.ingest_many([TrialSource(vehicle_id, kind, table=table, units=units, source_name=source_name,
                                             content_hash=content_hash, metadata=metadata, options=options)])[0]

    def ingest_many(self, sources) -> list[TrialRecord]:
        """Check and store many trials (:class:`TrialSource`: each a log file or an Arrow table, with
        what :meth:`ingest_file` / :meth:`ingest_table` take) in one catalog transaction: the
        import of a fleet's archive, where one transaction per trial would cost a catalog
        connection and a commit each.

        Every trial is checked and staged first, with no lock held; then, under the writers' lock,
        every file is placed and every row inserted in one transaction, checked as one
        :meth:`ingest_file` checks it (the same bytes already stored — by an earlier ingest or
        earlier in ``sources`` — give that trial, ``created`` False; another vehicle, kind or
        units for the same bytes, or a scale in counts unlike the vehicle's other trials, are
        refused). All or nothing: any refusal raises it (naming its file) and leaves the store as
        it was — no row, no trial file, no staging folder. Returns the records in the order of
        ``sources``. Keep a call to what fits in one staging folder per trial under ``tmp/`` (a
        few thousand small trials); the writers' lock is held while the rows go in.
        """
        sources = list(sources)
        if not sources:
            return []
        checked = [self._checked_args(source) for source in sources]  # a wrong fact refuses before any staging
        staging_dirs = [self._staging_dir() for _ in sources]
        try:
            if len(sources) == 1:  # one trial (ingest_file, ingest_table): staged in the calling thread,
                # where a signal (SIGTERM to a watcher, Ctrl-C) interrupts it instead of waiting for a pool
                staged = [(self._stage(sources[0], checked[0], staging_dirs[0]), checked[0])]
            else:
                # Staging is mostly waiting for the disk (each file is fsynced): a few at once. The
                # first refusal in the order of ``sources`` is the one raised.
                with ThreadPoolExecutor(max_workers=min(STAGING_THREADS, len(sources)),
                                        thread_name_prefix="magcal-staging") as pool:
                    futures = [pool.submit(self._stage, source, args, staging)
                               for source, args, staging in zip(sources, checked, staging_dirs)]
                    staged = [(future.result(), args) for future, args in zip(futures, checked)]
            return self._commit_many(staged)
        finally:
            for staging in staging_dirs:  # a placed trial's folder has moved: nothing left to remove
                remove_tree(staging)

    @staticmethod
    def _checked_args(source: "TrialSource") -> dict:
        """The checked catalog facts of one source (StoreError when one is wrong)."""
        if (source.path is None) == (source.table is None):
            raise StoreError("a trial to ingest is a file (path) or a table, exactly one of them")
        args = ingest_args(source.vehicle_id, source.kind, source.units, given_facts(source.metadata, source.options))
        if source.path is not None:
            args["source_name"] = safe_source_name(source.source_name or Path(source.path).name)
            return args
        content_hash = source.content_hash
        if content_hash is not None and not (isinstance(content_hash, str) and len(content_hash) >= 16
                                             and all(c in "0123456789abcdef" for c in content_hash)):
            raise StoreError(f"content_hash must be a lower-case hex digest, got {content_hash!r}")
        args["source_name"] = safe_source_name(source.source_name or "(table)")
        return args

    @staticmethod
    def _stage(source: "TrialSource", args: dict, staging: Path) -> StagedTrial:
        """Check and write one source's Parquet file in ``staging`` (no lock held)."""
        if source.path is not None:
            label = safe_source_name(source.source_name) if source.source_name else str(source.path)
            return stage_file(Path(source.path), label, staging, file_facts(args), source.options)
        return stage_table(source.table, source.source_name or "(table)", staging, source.content_hash,
                           file_facts(args), source.options)

    def _staging_dir(self) -> Path:
        path = self.home / "tmp" / temp_name("ingest")
        path.mkdir(parents=True)
        return path

    def _commit_many(self, staged: list[tuple[StagedTrial, dict]]) -> list[TrialRecord]:
        """Place the staged trials and insert their rows in one transaction under the writers'
        lock; on any refusal or error, roll back and take the placed files out again."""
        placed, outcome, vehicles, scales = [], [], set(), {}
        with self._catalog.exclusive() as con:
            try:
                # Not noted for the analytics copy unless a row goes in (a file given again changes nothing).
                with transaction(con, analytics=False):
                    known = self._stored_with_same_bytes(con, [one for one, _ in staged])
                    for one, args in staged:
                        outcome.append(self._insert_staged(con, one, known, placed, vehicles, scales, **args))
                    if placed:
                        _faults.hook("ingest_before_commit", self.home)
            except BaseException:
                for trial in placed:
                    trial.discard()
                raise
            if placed:
                note_change(con)
                _faults.hook("ingest_after_commit", self.home)
            for trial in placed:
                trial.settle()
            rows = fetch_dicts(con.execute(f"SELECT {TRIAL_COLUMNS_SQL} FROM trials WHERE list_contains(?, trial_id)",
                                           [sorted({trial_id for trial_id, _ in outcome})]))
        by_id = {r["trial_id"]: r for r in rows}
        return [TrialRecord.from_row(by_id[trial_id], created=created) for trial_id, created in outcome]

    @staticmethod
    def _stored_with_same_bytes(con, staged: list[StagedTrial]) -> dict[str, dict]:
        """The stored trials any of ``staged`` would repeat (same content hash, or its trial id),
        by content hash and by trial id: ``{"trial_id", "vehicle_id", "kind", "units"}`` each."""
        hashes = sorted({one.content_sha256 for one in staged})
        ids = sorted({"t_" + h[:16] for h in hashes})
        rows = fetch_dicts(con.execute("SELECT trial_id, vehicle_id, kind, units, content_sha256 FROM trials "
                                       "WHERE list_contains(?, content_sha256) OR list_contains(?, trial_id)",
                                       [hashes, ids]))
        known = {}
        for r in rows:
            facts = {"trial_id": r["trial_id"], "vehicle_id": r["vehicle_id"], "kind": r["kind"],
                     "units": str(stored_units(r["units"]))}
            known[r["content_sha256"]] = known[r["trial_id"]] = facts
        return known

    def _insert_staged(self, con, staged: StagedTrial, known: dict, placed: list, vehicles: set, scales: dict, *,
                       vehicle_id: str, kind: str, units: str, source_name: str, metadata_json: str,
                       ingested_at: _dt.datetime, units_given: bool = True) -> tuple[str, bool]:
        """(trial id, created) of one staged trial inside the caller's transaction: the trial
        already stored with the same bytes (``known``: :meth:`_stored_with_same_bytes`, and the
        trials inserted before it in this transaction; refused if for another vehicle, kind or
        units), or its file placed (appended to ``placed``) and its row inserted."""
        trial_id = "t_" + staged.content_sha256[:16]
        stored = known.get(staged.content_sha256) or known.get(trial_id)
        if stored is not None:
            if stored["vehicle_id"] != vehicle_id:
                raise ConflictError(
                    f"{source_name}: the same file is already stored as trial {stored['trial_id']} of vehicle "
                    f"{stored['vehicle_id']}; a log belongs to one vehicle — check the vehicle id")
            if stored["kind"] != kind:
                raise ConflictError(
                    f"{source_name}: the same file is already stored as trial {stored['trial_id']} of kind "
                    f"{stored['kind']!r}, not {kind!r}")
            if units_given and stored["units"] != units:  # not given: the stored units stand
                raise ConflictError(
                    f"{source_name}: the same file is already stored as trial {stored['trial_id']} in "
                    f"{stored['units']}, not {units}; a log's units do not change — check --units")
            return stored["trial_id"], False
        metadata_json = self._checked_metadata(con, staged, vehicle_id, units, source_name, metadata_json, scales)
        if staged.extra_columns:
            # Listed for people and for later checks of specific channels; kept in the Parquet.
            metadata_json = json_text(dict(json_value(metadata_json),
                                        extra_columns=[{"name": n, "type": t} for n, t in staged.extra_columns]))
        placed.append(self.files.place(staged.staging_dir, vehicle_id, trial_id))
        if vehicle_id not in vehicles:
            ensure_vehicle(con, vehicle_id)
            vehicles.add(vehicle_id)
        con.execute(
            f"INSERT INTO trials ({TRIAL_COLUMNS_SQL}, file_sha256) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            [trial_id, vehicle_id, kind, from_epoch_us(staged.start_us), from_epoch_us(staged.end_us),
             staged.n_rows, staged.site_lat_deg, staged.site_lon_deg, units, staged.content_sha256,
             source_name, ingested_at, placed[-1].data_path, list(staged.columns_present), metadata_json,
             staged.file_sha256])
        known[staged.content_sha256] = known[trial_id] = {"trial_id": trial_id, "vehicle_id": vehicle_id,
                                                          "kind": kind, "units": units}
        if (vehicle_id, units) in scales:
            scales[vehicle_id, units].append(_counts_scale(trial_id, json_value(metadata_json) or {}))
        return trial_id, True

    @staticmethod
    def _checked_metadata(con, staged: StagedTrial, vehicle_id: str, units: str, source_name: str,
                          metadata_json: str, scales: dict) -> str:
        """The metadata with the whole-log checks' results; a trial in counts whose scale is not
        that of the vehicle's other trials of the sensor is refused (storage.log_checks).
        ``scales``: the transaction's ``{(vehicle, units): [(trial_id, sensor, median |raw|)]}``,
        read from the catalog once per (vehicle, units) and added to as trials go in."""
        if staged.field_refusal is not None:
            raise staged.field_refusal
        metadata = with_check_results(json_value(metadata_json) or {}, staged.check_warnings, staged.field_check)
        if staged.field_check is not None and not stored_units(units).physical:
            sensor = metadata.get("sensor_id")
            if (vehicle_id, units) not in scales:
                rows = con.execute("SELECT trial_id, metadata FROM trials WHERE vehicle_id = ? AND units = ?",
                                   [vehicle_id, units]).fetchall()
                scales[vehicle_id, units] = [_counts_scale(trial_id, json_value(md) or {}) for trial_id, md in rows]
            others = [(trial_id, median) for trial_id, of, median in scales[vehicle_id, units] if of == sensor]
            check_counts_scale(staged.field_check["median_field"], units, others, label=source_name)
        return json_text(metadata)

    def recover_folders(self, con) -> None:
        """Tidy the trial folders a dead ingest left (call under the exclusive lock, on open): a
        folder still carrying the pending marker of a dead process and no row is removed; a
        marker beside a committed row (killed after the commit) is removed alone. The catalog is
        asked only about the folders that carry a marker."""
        def is_committed(data_path: str) -> bool:
            return con.execute("SELECT count(*) FROM trials WHERE data_path = ?", [data_path]).fetchone()[0] > 0

        self.files.remove_dead_pending(is_committed)

    # ---- reading ---------------------------------------------------------------------------

    def _get(self, con, trial_id: str, created: bool = False) -> TrialRecord:
        rows = fetch_dicts(con.execute(f"SELECT {TRIAL_COLUMNS_SQL} FROM trials WHERE trial_id = ?", [trial_id]))
        if not rows:
            raise NotFoundError(f"no trial {trial_id} in the store at {self.home}")
        return TrialRecord.from_row(rows[0], created=created)

    def get(self, trial_id: str) -> TrialRecord:
        check_trial_id(trial_id)
        with self._catalog.shared() as con:
            return self._get(con, trial_id)

    def records(self, trials: dict[str, str]) -> dict[str, TrialRecord]:
        """``{kind: record}`` of trials given as ``{kind: trial_id}``, in one catalog read (a
        calibration's set is looked at by several checks)."""
        for trial_id in trials.values():
            check_trial_id(trial_id)
        with self._catalog.shared() as con:
            return {kind: self._get(con, trial_id) for kind, trial_id in trials.items()}

    def list(self, vehicle_id: str | None = None, kind: str | None = None, since=None, until=None,
             limit: int = 50, offset: int = 0) -> tuple[list[TrialRecord], int]:
        """Trials, newest first, filtered by vehicle, kind and start time; returns (page, total)."""
        equal = {"vehicle_id": None if vehicle_id is None else check_vehicle_id(vehicle_id), "kind": kind}
        with self._catalog.shared() as con:
            rows, total = fetch_page(con, "trials", TRIAL_COLUMNS_SQL, equal, "start_time", since, until,
                                     "start_time DESC, trial_id", limit, offset)
        return [TrialRecord.from_row(r) for r in rows], int(total)

    def path(self, trial_id: str) -> Path:
        """The Parquet file of a catalogued trial (a local path; a URL's location on an object store)."""
        data_path = self.get(trial_id).data_path
        return self.files.local_path(data_path) or Path(self.files.location(data_path))

    def table(self, trial_id: str) -> pa.Table:
        """A trial's samples in the canonical schema (:data:`storage.schema.TRIAL_SCHEMA`)."""
        return self._read_table(trial_id, self.get(trial_id).data_path)

    def _read_table(self, trial_id: str, data_path: str) -> pa.Table:
        try:
            return self.files.read_table(data_path, schema=TRIAL_SCHEMA)
        except (OSError, pa.ArrowException) as e:
            raise StoreError(f"trial {trial_id}: its data file {self.files.location(data_path)} cannot be read "
                             f"({e}); restore the trials/ folder from a backup") from e

    def load(self, trial_id: str) -> TrialData:
        """A trial as :class:`calibration.trial.TrialData` (nulls become NaN, or False for gps_valid).

        The one road from the store to the numerics: ``mag`` in a physical unit is converted to
        nT here by its exact factor (``units`` is then ``"nT"``); counts stay as stored.
        """
        return self._load(self.get(trial_id))  # one catalog read: the record gives the path too

    def load_set(self, trials: dict[str, str]) -> dict[str, TrialData]:
        """``{kind: trial}`` of trials given as ``{kind: trial_id}`` (:meth:`load`), with one catalog read."""
        return {kind: self._load(record) for kind, record in self.records(trials).items()}

    def _load(self, record: TrialRecord) -> TrialData:
        trial_id = record.trial_id
        table = self._read_table(trial_id, record.data_path)
        units = stored_units(record.units)
        columns = trial_arrays(table, units.nT_per_unit)
        with self.files.open_input(record.data_path) as data_file:
            columns.update(current_arrays(data_file))  # current_*_a when stored (issue 16)
        trial = TrialData.from_columns(columns, units=units.fitted_units, kind=record.kind, trial_id=trial_id)
        # The catalog's site: the log's mean position, or the site given for a log without one (issue 24).
        site = None if record.site_lat_deg is None or record.site_lon_deg is None else \
            (float(record.site_lat_deg), float(record.site_lon_deg))
        return dataclasses.replace(trial, extra=dict(record.metadata), site_deg=site)

    def latest_set(self, vehicle_id: str) -> dict[str, str]:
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


__all__ = ["TrialRepository", "TrialRecord", "TrialSource", "TRIAL_COLUMNS_SQL"]
