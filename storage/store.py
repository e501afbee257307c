"""The store: trial logs as Parquet, the DuckDB catalog, coefficient versions, tokens.

One directory (its *home*) holds everything::

    <home>/catalog.duckdb            the catalog (see storage.catalog for the locking rules)
    <home>/catalog.lock              the flock file every catalog access takes
    <home>/trials/vehicle=<id>/trial=<trial id>/part-0.parquet   trial data, written once
    <home>/published/<id>.json       the published coefficient document (docs/coefficient-document.md) of each vehicle
    <home>/versions/<id>/v<N>.json   every coefficient version as created; audit.json its audit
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
from pathlib import Path

import duckdb
import pyarrow as pa

from calibration.document import CoefficientDocumentError, check_coefficient_document
from storage import _faults, candidates
from storage.atomic import atomic_write_bytes, left_by_dead_writer
from storage.catalog import load_sql, transaction
from storage.catalog_backend import migrate_catalog, open_catalog
from storage.errors import CatalogMissingError, ConflictError, InvalidDocumentError, NotFoundError, StoreError
from storage.ingest import remove_tree
from storage.paths import check_vehicle_id, resolve_home
from storage.repositories.drift import DriftRepository
from storage.repositories.runs import RunRepository, mark_abandoned_in
from storage.repositories.tokens import TokenRepository, hash_secret  # noqa: F401  (storage.hash_secret)
from storage.repositories.trials import TrialRecord, TrialRepository  # noqa: F401  (storage.TrialRecord)
from storage.rows import (epoch_us, fetch_dicts, history_detail, iso_utc, json_ready, json_text, json_value,
                          reason_records, stored_reasons, utc_bound, utc_now)
from storage.schema import TRIAL_SCHEMA
from storage.trial_files import TrialFiles, samples_source
from storage.units import DEFAULT_UNITS  # noqa: F401  (storage.repair imports it from here)
from storage.vehicles import ensure_vehicle, vehicle_rows

# --------------------------------------------------------------------------------------------
# Small helpers


def check_document(document: dict, *, strict: bool) -> None:
    """Refuse a coefficient document a vehicle could not apply: the one validator,
    :func:`calibration.document.check_coefficient_document` (``strict`` for a version that may be
    served), its refusal raised as the store's :class:`InvalidDocumentError` (same code and field)."""
    try:
        check_coefficient_document(document, strict=strict)
    except CoefficientDocumentError as e:
        raise InvalidDocumentError(str(e), code=e.code, field=e.field) from e


VERSION_RECORD_FORMAT = "magcal.version/1"
AUDIT_RECORD_FORMAT = "magcal.audit/1"


def version_record(row: dict) -> dict:
    """A coefficient version's record file (see :meth:`Store.version_record_path`) from its catalog row."""
    return {"format": VERSION_RECORD_FORMAT, "vehicle_id": row["vehicle_id"], "version": int(row["version"]),
            "document": json.loads(row["document"]), "run_id": row["run_id"], "input_key": row["input_key"],
            "reasons": json_value(row["reasons"]), "created_at": iso_utc(row["created_at"]),
            "created_at_us": epoch_us(row["created_at"]), "status_when_written": row["status"]}


def audit_entry(row: dict) -> dict:
    """One audit row as the audit file holds it (times as ISO text and exact µs since the epoch)."""
    return {"acted_at": iso_utc(row["acted_at"]), "acted_at_us": epoch_us(row["acted_at"]), "actor": row["actor"],
            "action": row["action"], "version": row["version"], "previous_version": row["previous_version"],
            "reason": row["reason"]}


def audit_record(vehicle_id: str, rows: list[dict]) -> dict:
    """A vehicle's audit file (see :meth:`Store.audit_record_path`) from its audit rows, oldest first."""
    return {"format": AUDIT_RECORD_FORMAT, "vehicle_id": vehicle_id, "entries": [audit_entry(r) for r in rows]}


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
        trials = self.trials.files.count()
        published = sum(1 for _ in (self.home / "published").glob("*.json"))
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
        for entry in (self.home / "tmp").iterdir():
            if left_by_dead_writer(entry):
                remove_tree(entry) if entry.is_dir() else entry.unlink(missing_ok=True)
        self.trials.recover_folders(con)
        for folder in ("published", "auth"):
            for stray in (self.home / folder).glob(".tmp-*"):
                stray.unlink(missing_ok=True)
        # Published documents and token snapshot behind the catalog (a published file the catalog
        # does not know is kept: `magcal store check` reports it).
        published = {row[0] for row in con.execute(
            "SELECT vehicle_id FROM coefficient_versions WHERE status = 'published'").fetchall()}
        for vehicle_id in published:
            self._materialise_published(con, vehicle_id, only_if_stale=True)
        self.tokens.write_snapshot(con, only_if_stale=True)
        # Version records and audit files behind the catalog (a crash after the commit, or a
        # store made before they were written).
        for vehicle_id, version in con.execute("SELECT vehicle_id, version FROM coefficient_versions").fetchall():
            if not self.versions.record_path(vehicle_id, version).exists():
                self._write_version_record(con, vehicle_id, version)
        for (vehicle_id,) in con.execute("SELECT DISTINCT vehicle_id FROM audit_log").fetchall():
            self._write_audit_record(con, vehicle_id, only_if_stale=True)
        with transaction(con):
            mark_abandoned_in(con)

    def _ensure_vehicle(self, con, vehicle_id: str) -> None:
        # Kept for the coefficient-versions section until it moves to its repository (issue 14 item 6).
        ensure_vehicle(con, vehicle_id)

    def list_vehicles(self) -> list[dict]:
        """Every vehicle the store knows (``{"vehicle_id", "created_at"}``), by id."""
        with self._catalog.shared() as con:
            return vehicle_rows(con)

    # ---- coefficient versions --------------------------------------------------------------

    @staticmethod
    def _served(row) -> dict:
        """The stored (immutable) document with the version's current status."""
        document = json.loads(row["document"])
        document["status"] = row["status"]
        return document

    def add_version(self, vehicle_id: str, document: dict, *, status: str, run_id: str | None = None,
                    input_key: str | None = None, reasons: list | None = None,
                    actor: str = "pipeline", comparison: dict | None = None) -> dict:
        """Store a new coefficient version (numbered max + 1 for the vehicle) and return it.

        ``vehicle_id``, ``version``, ``status`` and ``created_at`` are filled into the document.
        A published version supersedes the previously published one (audited as ``publish``
        by ``actor``). If a version with the same ``input_key`` exists, it is returned and
        nothing is added (re-runs on identical inputs are idempotent). A ``candidate`` (issue 17:
        passed its gates, validated worse than the published one) is stored and not served; the
        champion/challenger ``comparison`` that decided the status is recorded with it.
        """
        check_vehicle_id(vehicle_id)
        if status not in ("published", "rejected", "candidate"):
            raise StoreError(f"a new version's status must be 'published', 'candidate' or 'rejected', got {status!r}")
        check_document(document, strict=status != "rejected")
        plain = json_ready(document)
        with self._catalog.exclusive() as con:
            with transaction(con):
                if input_key is not None:
                    rows = fetch_dicts(con.execute("SELECT document, status FROM coefficient_versions "
                                             "WHERE vehicle_id = ? AND input_key = ?", [vehicle_id, input_key]))
                    if rows:
                        return self._served(rows[0])
                self._ensure_vehicle(con, vehicle_id)
                version = con.execute("SELECT coalesce(max(version), 0) + 1 FROM coefficient_versions "
                                      "WHERE vehicle_id = ?", [vehicle_id]).fetchone()[0]
                now = utc_now()
                stored = dict(plain, vehicle_id=vehicle_id, version=int(version), status=status, created_at=iso_utc(now))
                previous = None
                if status == "published":
                    previous = self._current_version(con, vehicle_id)
                    con.execute("UPDATE coefficient_versions SET status = 'superseded', status_changed_at = ? "
                                "WHERE vehicle_id = ? AND status = 'published'", [now, vehicle_id])
                con.execute("INSERT INTO coefficient_versions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                            [vehicle_id, version, status, json.dumps(stored, sort_keys=True), run_id, input_key,
                             json_text(reason_records(reasons)), now, now])
                if comparison is not None:
                    candidates.insert_comparison(con, vehicle_id, int(version), comparison, now)
                if status == "published":
                    self._audit(con, now, actor, "publish", vehicle_id, version, previous,
                                f"new version from run {run_id}" if run_id else "new version")
                _faults.hook("publish_before_commit", self.home)
            _faults.hook("publish_after_commit", self.home)
            self._write_version_record(con, vehicle_id, int(version))
            if status == "published":
                self._write_audit_record(con, vehicle_id)
            # Also repairs a file a crashed process left behind the catalog.
            self._materialise_published(con, vehicle_id, only_if_stale=status != "published")
        return stored

    @staticmethod
    def _current_version(con, vehicle_id: str) -> int | None:
        row = con.execute("SELECT version FROM coefficient_versions WHERE vehicle_id = ? AND status = 'published'",
                          [vehicle_id]).fetchone()
        return None if row is None else row[0]

    @staticmethod
    def _audit(con, at, actor, action, vehicle_id, version, previous, reason) -> None:
        con.execute("INSERT INTO audit_log (acted_at, actor, action, vehicle_id, version, previous_version, reason) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?)", [at, actor, action, vehicle_id, version, previous, reason])

    def _version_row(self, con, vehicle_id: str, version: int) -> dict:
        rows = fetch_dicts(con.execute("SELECT * FROM coefficient_versions WHERE vehicle_id = ? AND version = ?",
                                 [vehicle_id, int(version)]))
        if not rows:
            raise NotFoundError(f"vehicle {vehicle_id} has no coefficient version {version}")
        return rows[0]

    def _make_current(self, vehicle_id: str, version: int, actor: str, reason: str, *, action: str,
                      allowed: tuple[str, ...]) -> dict:
        check_vehicle_id(vehicle_id)
        if not isinstance(actor, str) or not actor.strip():
            raise StoreError(f"{action} needs the actor (who does it), got {actor!r}")
        if not isinstance(reason, str) or not reason.strip():
            raise StoreError(f"{action} needs a reason (why), got {reason!r}")
        with self._catalog.exclusive() as con:
            with transaction(con):
                row = self._version_row(con, vehicle_id, version)
                if row["status"] == "published":
                    raise ConflictError(f"version {version} of vehicle {vehicle_id} is already the published one")
                if row["status"] not in allowed:
                    hint = ("use rollback to return to a version that was published before" if row["status"] ==
                            "superseded" else "use publish_version for a reviewed rejected version")
                    raise ConflictError(f"version {version} of vehicle {vehicle_id} is {row['status']}; {hint}")
                check_document(json.loads(row["document"]), strict=True)
                previous = self._current_version(con, vehicle_id)
                now = utc_now()
                con.execute("UPDATE coefficient_versions SET status = 'superseded', status_changed_at = ? "
                            "WHERE vehicle_id = ? AND status = 'published'", [now, vehicle_id])
                con.execute("UPDATE coefficient_versions SET status = 'published', status_changed_at = ? "
                            "WHERE vehicle_id = ? AND version = ?", [now, vehicle_id, int(version)])
                self._audit(con, now, actor.strip(), action, vehicle_id, int(version), previous, reason.strip())
                _faults.hook("publish_before_commit", self.home)
            _faults.hook("publish_after_commit", self.home)
            self._write_audit_record(con, vehicle_id)
            self._materialise_published(con, vehicle_id)
            return self._served(self._version_row(con, vehicle_id, version))

    def publish_version(self, vehicle_id: str, version: int, actor: str, reason: str) -> dict:
        """Publish a reviewed, rejected version; the published one becomes superseded. Audited."""
        return self._make_current(vehicle_id, version, actor, reason, action="publish_reviewed",
                                  allowed=("rejected", "candidate"))

    def reject_version(self, vehicle_id: str, version: int, actor: str, reason: str) -> dict:
        """Reject a candidate version (issue 17): it stays stored and is never served; the
        published one stays. Audited as ``reject``."""
        check_vehicle_id(vehicle_id)
        if not isinstance(actor, str) or not actor.strip():
            raise StoreError(f"reject needs the actor (who does it), got {actor!r}")
        if not isinstance(reason, str) or not reason.strip():
            raise StoreError(f"reject needs a reason (why), got {reason!r}")
        with self._catalog.exclusive() as con:
            with transaction(con):
                candidates.check_candidate(self._version_row(con, vehicle_id, version), vehicle_id, version)
                now = utc_now()
                con.execute("UPDATE coefficient_versions SET status = 'rejected', status_changed_at = ? "
                            "WHERE vehicle_id = ? AND version = ?", [now, vehicle_id, int(version)])
                self._audit(con, now, actor.strip(), "reject", vehicle_id, int(version),
                            self._current_version(con, vehicle_id), reason.strip())
            self._write_audit_record(con, vehicle_id)
            return self._served(self._version_row(con, vehicle_id, version))

    def list_candidates(self, vehicle_id: str | None = None) -> list[dict]:
        """Candidate versions awaiting an engineer (issue 17), with the comparison of each."""
        with self._catalog.shared() as con:
            return candidates.candidate_rows(con, None if vehicle_id is None else check_vehicle_id(vehicle_id))

    def set_min_level(self, vehicle_id: str, level: str, actor: str, reason: str) -> dict:
        """Set the lowest calibration level the automatic processing produces for a known
        vehicle (issue 17: ``spin`` for a vehicle without GPS); returns the setting."""
        from storage.levels import read_min_level, write_min_level
        check_vehicle_id(vehicle_id)
        for name, value in (("actor", actor), ("reason", reason)):
            if not isinstance(value, str) or not value.strip():
                raise StoreError(f"setting a minimum level needs the {name}, got {value!r}")
        with self._catalog.exclusive() as con:
            with transaction(con):
                if con.execute("SELECT count(*) FROM vehicles WHERE vehicle_id = ?", [vehicle_id]).fetchone()[0] == 0:
                    raise NotFoundError(f"no vehicle {vehicle_id} in the store; ingest one of its trials first")
                write_min_level(con, vehicle_id, level, actor.strip(), reason.strip(), utc_now())
            return read_min_level(con, vehicle_id)

    def min_level(self, vehicle_id: str) -> dict:
        """The vehicle's minimum level for automatic processing (``swing`` unless set)."""
        from storage.levels import read_min_level
        check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            return read_min_level(con, vehicle_id)

    def list_comparisons(self, vehicle_id: str | None = None) -> list[dict]:
        """Every champion/challenger comparison recorded (issue 17), oldest first."""
        with self._catalog.shared() as con:
            return candidates.comparison_rows(con, None if vehicle_id is None else check_vehicle_id(vehicle_id))

    def rollback(self, vehicle_id: str, to_version: int, actor: str, reason: str) -> dict:
        """Make an earlier, once-published (now superseded) version the published one again.

        The version that was published becomes ``superseded``; documents do not change, only
        their status. Audited as ``rollback`` with the version rolled back from.
        """
        return self._make_current(vehicle_id, to_version, actor, reason, action="rollback",
                                  allowed=("superseded",))

    def latest_published(self, vehicle_id: str) -> dict | None:
        """The published document of a vehicle from the catalog, or None."""
        check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT document, status FROM coefficient_versions WHERE vehicle_id = ? "
                                     "AND status = 'published'", [vehicle_id]))
        return self._served(rows[0]) if rows else None

    def get_version(self, vehicle_id: str, version: int) -> dict:
        check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            return self._served(self._version_row(con, vehicle_id, version))

    def find_version_by_input_key(self, vehicle_id: str, input_key: str) -> dict | None:
        """The version made from these inputs before, if any (see :meth:`add_version`)."""
        check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT document, status FROM coefficient_versions WHERE vehicle_id = ? "
                                     "AND input_key = ? ORDER BY version LIMIT 1", [vehicle_id, input_key]))
        return self._served(rows[0]) if rows else None

    def list_versions(self, vehicle_id: str, since=None, until=None, reason: str | None = None) -> list[dict]:
        """A vehicle's versions, oldest first, created in [since, until]; ``reason``: only those
        rejected with a reason of that code."""
        check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute(
                "SELECT * FROM coefficient_versions WHERE vehicle_id = ? AND (? IS NULL OR created_at >= ?) "
                "AND (? IS NULL OR created_at <= ?) ORDER BY version",
                [vehicle_id, *[utc_bound(since, "since")] * 2, *[utc_bound(until, "until")] * 2]))
        return [{"vehicle_id": r["vehicle_id"], "version": r["version"], "status": r["status"],
                 "created_at": iso_utc(r["created_at"]), "status_changed_at": iso_utc(r["status_changed_at"]),
                 "run_id": r["run_id"], "input_key": r["input_key"], "reasons": stored_reasons(r["reasons"]),
                 "document": self._served(r)} for r in rows
                if reason is None or any(x["code"] == reason for x in stored_reasons(r["reasons"]))]

    def audit_log(self, vehicle_id: str | None = None) -> list[dict]:
        """Publish and roll-back actions, oldest first."""
        if vehicle_id is not None:
            check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT * FROM audit_log WHERE ? IS NULL OR vehicle_id = ? ORDER BY id",
                                     [vehicle_id, vehicle_id]))
        return [dict(r, acted_at=iso_utc(r["acted_at"])) for r in rows]

    # ---- the published document (the vehicles' hot path) -----------------------------------

    def published_document_path(self, vehicle_id: str) -> Path:
        return self.home / "published" / f"{check_vehicle_id(vehicle_id)}.json"

    def read_published_document(self, vehicle_id: str) -> dict | None:
        """The vehicle's published coefficient document (docs/coefficient-document.md) from its file (no catalog access), or None."""
        try:
            return json.loads(self.versions.published_path(vehicle_id).read_bytes())
        except FileNotFoundError:
            return None

    def _materialise_published(self, con, vehicle_id: str, only_if_stale: bool = False) -> None:
        """Write (or remove) ``published/<id>.json`` from the catalog; call under the exclusive lock."""
        path = self.versions.published_path(vehicle_id)
        rows = fetch_dicts(con.execute("SELECT document, status FROM coefficient_versions WHERE vehicle_id = ? "
                                 "AND status = 'published'", [vehicle_id]))
        if not rows:
            path.unlink(missing_ok=True)
            return
        data = json.dumps(self._served(rows[0]), sort_keys=True, indent=1).encode()
        if only_if_stale and path.exists() and path.read_bytes() == data:
            return
        atomic_write_bytes(path, data)

    # ---- version records: what a lost catalog's versions and audit are rebuilt from ---------

    def version_record_path(self, vehicle_id: str, version: int) -> Path:
        """``versions/<vehicle id>/v<NNNNNN>.json``: a version as created (document, run, inputs), immutable."""
        return self.home / "versions" / check_vehicle_id(vehicle_id) / f"v{int(version):06d}.json"

    def audit_record_path(self, vehicle_id: str) -> Path:
        """``versions/<vehicle id>/audit.json``: the vehicle's publish / roll-back audit, oldest first."""
        return self.home / "versions" / check_vehicle_id(vehicle_id) / "audit.json"

    def _write_version_record(self, con, vehicle_id: str, version: int) -> None:
        row = self._version_row(con, vehicle_id, version)
        atomic_write_bytes(self.versions.record_path(vehicle_id, version),
                           json.dumps(version_record(row), sort_keys=True, indent=1).encode())

    def _write_audit_record(self, con, vehicle_id: str, only_if_stale: bool = False) -> None:
        rows = fetch_dicts(con.execute("SELECT * FROM audit_log WHERE vehicle_id = ? ORDER BY id", [vehicle_id]))
        data = json.dumps(audit_record(vehicle_id, rows), sort_keys=True, indent=1).encode()
        path = self.versions.audit_record_path(vehicle_id)
        if only_if_stale and path.exists() and path.read_bytes() == data:
            return
        atomic_write_bytes(path, data)

    # ---- queries ---------------------------------------------------------------------------

    def history(self, vehicle_id: str, since=None, until=None) -> list[dict]:
        """A vehicle's calibration history in [since, until] as time-ordered events: trials
        ingested, runs, versions created, publish / roll-back / reject actions, drift checks,
        champion/challenger comparisons (their detail: the comparison's summary)."""
        check_vehicle_id(vehicle_id)
        params = {"vehicle_id": vehicle_id, "since": utc_bound(since, "since"), "until": utc_bound(until, "until")}
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute(load_sql("history"), params))
        return [dict(r, at=iso_utc(r["at"]), detail=history_detail(r)) for r in rows]

    def fleet_summary(self) -> list[dict]:
        """Per vehicle: current published version, its age, quality figures, the last drift check
        (when, flagged, reasons, the version checked and its metrics)."""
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
                "candidates": [c for c in pending if c["vehicle_id"] == r["vehicle_id"]],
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

    def _samples_view_sql(self, data_paths: list[str], extra_columns: bool = False, con=None) -> str:
        """The ``samples`` view: the contract's columns, then (when any trial has them) every
        extra column of any trial by name, null in the trials without it."""
        columns = ", ".join(f'"{n}"' for n in TRIAL_SCHEMA.names)
        if not data_paths:
            typed = ", ".join(f"CAST(NULL AS {'TIMESTAMPTZ' if n == 'time' else 'BOOLEAN' if n == 'gps_valid' else 'DOUBLE'}) AS \"{n}\""
                              for n in TRIAL_SCHEMA.names)
            return (f"CREATE OR REPLACE TEMP VIEW samples AS SELECT CAST(NULL AS VARCHAR) AS vehicle_id, "
                    f"CAST(NULL AS VARCHAR) AS trial_id, {typed} WHERE false")
        files = samples_source(self.trials.files, data_paths, con)  # storage.trial_files
        extras, union = "", ""
        if extra_columns:  # reading every file's schema costs a little: only when there is something to union
            extras = f", * EXCLUDE (vehicle, trial, {columns})"
            union = "union_by_name = true, "
        return (f"CREATE OR REPLACE TEMP VIEW samples AS SELECT vehicle AS vehicle_id, trial AS trial_id, {columns}"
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
