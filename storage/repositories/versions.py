"""Coefficient versions and their audit: the version series, candidates, comparisons, minimum
levels, publish / roll-back / reject, the published document files and the version records
(:class:`VersionRepository`, built by :class:`storage.store.Store` as ``store.versions``).

Files it owns::

    <home>/published/<id>.json       the published coefficient document (docs/coefficient-document.md) of each vehicle
    <home>/versions/<id>/v<N>.json   every coefficient version as created; audit.json its audit

A coefficient version is one transaction (number, insert, superseding); the published document
file is written after the commit, atomically (temporary file, fsync, rename), with the version's
record and the audit file, and rewritten on open (:meth:`VersionRepository.recover_files`) if a
crash left it behind the catalog. The vehicles' hot path reads only that file.

May import: storage (not storage.store), calibration (types and constants), the standard library.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from storage import _faults, candidates
from storage.atomic import atomic_write_bytes
from storage.catalog import transaction
from storage.errors import ConflictError, InvalidDocumentError, NotFoundError, StoreError
from storage.paths import check_vehicle_id
from storage.rows import (epoch_us, fetch_dicts, iso_utc, json_ready, json_text, json_value, reason_records,
                          stored_reasons, utc_bound, utc_now)
from storage.vehicles import ensure_vehicle


def check_document(document: dict, *, strict: bool) -> None:
    """Refuse a coefficient document a vehicle could not apply (docs/coefficient-document.md).

    ``strict`` (for published versions) requires ``bias`` and ``scale`` as three finite numbers
    each, every scale > 0.
    """
    if not isinstance(document, dict):
        raise InvalidDocumentError(f"a coefficient document must be a dict, got {type(document).__name__}")
    if not strict:
        return
    for name in ("bias", "scale"):
        values = document.get(name)
        if (not isinstance(values, (list, tuple)) or len(values) != 3
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                           for v in values)):
            raise InvalidDocumentError(f"document field {name!r} must be 3 finite numbers, got {values!r}")
    if not all(v > 0 for v in document["scale"]):
        raise InvalidDocumentError(f"document field 'scale' must be > 0 on every axis, got {document['scale']!r}")


VERSION_RECORD_FORMAT = "magcal.version/1"
AUDIT_RECORD_FORMAT = "magcal.audit/1"


def version_record(row: dict) -> dict:
    """A coefficient version's record file (see :meth:`VersionRepository.record_path`) from its catalog row."""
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
    """A vehicle's audit file (see :meth:`VersionRepository.audit_record_path`) from its audit rows, oldest first."""
    return {"format": AUDIT_RECORD_FORMAT, "vehicle_id": vehicle_id, "entries": [audit_entry(r) for r in rows]}


class VersionRepository:
    """The coefficient versions of a store at ``home`` in its ``catalog`` (holds no connection)."""

    def __init__(self, home: Path, catalog):
        self.home = home
        self._catalog = catalog


    @staticmethod
    def _served(row) -> dict:
        """The stored (immutable) document with the version's current status."""
        document = json.loads(row["document"])
        document["status"] = row["status"]
        return document

    def add(self, vehicle_id: str, document: dict, *, status: str, run_id: str | None = None,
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
                ensure_vehicle(con, vehicle_id)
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
            self.write_version_record(con, vehicle_id, int(version))
            if status == "published":
                self.write_audit_record(con, vehicle_id)
            # Also repairs a file a crashed process left behind the catalog.
            self.materialise_published(con, vehicle_id, only_if_stale=status != "published")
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
                            "superseded" else "use publish for a reviewed rejected version")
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
            self.write_audit_record(con, vehicle_id)
            self.materialise_published(con, vehicle_id)
            return self._served(self._version_row(con, vehicle_id, version))

    def publish(self, vehicle_id: str, version: int, actor: str, reason: str) -> dict:
        """Publish a reviewed, rejected version; the published one becomes superseded. Audited."""
        return self._make_current(vehicle_id, version, actor, reason, action="publish_reviewed",
                                  allowed=("rejected", "candidate"))

    def reject(self, vehicle_id: str, version: int, actor: str, reason: str) -> dict:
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
            self.write_audit_record(con, vehicle_id)
            return self._served(self._version_row(con, vehicle_id, version))

    def candidates(self, vehicle_id: str | None = None) -> list[dict]:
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

    def comparisons(self, vehicle_id: str | None = None) -> list[dict]:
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

    def get(self, vehicle_id: str, version: int) -> dict:
        check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            return self._served(self._version_row(con, vehicle_id, version))

    def find_by_input_key(self, vehicle_id: str, input_key: str) -> dict | None:
        """The version made from these inputs before, if any (see :meth:`add`)."""
        check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT document, status FROM coefficient_versions WHERE vehicle_id = ? "
                                     "AND input_key = ? ORDER BY version LIMIT 1", [vehicle_id, input_key]))
        return self._served(rows[0]) if rows else None

    def list(self, vehicle_id: str, since=None, until=None, reason: str | None = None) -> list[dict]:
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

    def published_path(self, vehicle_id: str) -> Path:
        return self.home / "published" / f"{check_vehicle_id(vehicle_id)}.json"

    def read_published(self, vehicle_id: str) -> dict | None:
        """The vehicle's published coefficient document (docs/coefficient-document.md) from its file (no catalog access), or None."""
        try:
            return json.loads(self.published_path(vehicle_id).read_bytes())
        except FileNotFoundError:
            return None

    def materialise_published(self, con, vehicle_id: str, only_if_stale: bool = False) -> None:
        """Write (or remove) ``published/<id>.json`` from the catalog; call under the exclusive lock."""
        path = self.published_path(vehicle_id)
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

    def record_path(self, vehicle_id: str, version: int) -> Path:
        """``versions/<vehicle id>/v<NNNNNN>.json``: a version as created (document, run, inputs), immutable."""
        return self.home / "versions" / check_vehicle_id(vehicle_id) / f"v{int(version):06d}.json"

    def audit_record_path(self, vehicle_id: str) -> Path:
        """``versions/<vehicle id>/audit.json``: the vehicle's publish / roll-back audit, oldest first."""
        return self.home / "versions" / check_vehicle_id(vehicle_id) / "audit.json"

    def write_version_record(self, con, vehicle_id: str, version: int) -> None:
        row = self._version_row(con, vehicle_id, version)
        atomic_write_bytes(self.record_path(vehicle_id, version),
                           json.dumps(version_record(row), sort_keys=True, indent=1).encode())

    def write_audit_record(self, con, vehicle_id: str, only_if_stale: bool = False) -> None:
        rows = fetch_dicts(con.execute("SELECT * FROM audit_log WHERE vehicle_id = ? ORDER BY id", [vehicle_id]))
        data = json.dumps(audit_record(vehicle_id, rows), sort_keys=True, indent=1).encode()
        path = self.audit_record_path(vehicle_id)
        if only_if_stale and path.exists() and path.read_bytes() == data:
            return
        atomic_write_bytes(path, data)

    # ---- recovery on open -------------------------------------------------------------------

    def recover_files(self, con) -> None:
        """Rewrite the published documents, version records and audit files a crash (or an older
        magcal) left behind the catalog; call under the exclusive lock. A published file the
        catalog does not know is kept (`magcal store check` reports it)."""
        published = {row[0] for row in con.execute(
            "SELECT vehicle_id FROM coefficient_versions WHERE status = 'published'").fetchall()}
        for vehicle_id in published:
            self.materialise_published(con, vehicle_id, only_if_stale=True)
        for vehicle_id, version in con.execute("SELECT vehicle_id, version FROM coefficient_versions").fetchall():
            if not self.record_path(vehicle_id, version).exists():
                self.write_version_record(con, vehicle_id, version)
        for (vehicle_id,) in con.execute("SELECT DISTINCT vehicle_id FROM audit_log").fetchall():
            self.write_audit_record(con, vehicle_id, only_if_stale=True)


__all__ = ["VersionRepository", "check_document", "version_record", "audit_entry", "audit_record",
           "VERSION_RECORD_FORMAT", "AUDIT_RECORD_FORMAT"]
