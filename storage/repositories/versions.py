"""Coefficient versions and their audit: the version series, candidates, comparisons, minimum
levels, publish / roll-back / reject, the published document files and the version records
(:class:`VersionRepository`, built by :class:`storage.store.Store` as ``store.versions``).

Files it owns::

    <home>/published/<id>.json           the published document (docs/coefficient-document.md) of a vehicle's
                                         unnamed sensor (``default``): the layout of stores made before sensors
    <home>/published/<id>/<sensor>.json  the published document of each named magnetometer (issue 17)
    <home>/versions/<id>/v<N>.json       every coefficient version as created; audit.json its audit

A version belongs to (vehicle, sensor): its sensor is its document's ``sensor_id`` (``default``
when it names none); numbers are one gap-free series per vehicle, and at most one version per
(vehicle, sensor) is published. Publishing, rolling back, rejecting and the champion of a
challenger all act within the version's sensor.

Every publication event of a (vehicle, sensor) — an automatic publication, a reviewed publish, a
roll-back — takes the next number of the vehicle's one monotonic publication sequence
(:func:`next_publication_seq`, migration 014) in its transaction; the published document carries
it with the time (``publication: {sequence, published_at}``, :func:`served_document`) and vehicles
refuse a lower sequence than one they accepted (docs/coefficient-document.md, "Anti-rollback").

A coefficient version is one transaction (number, insert, superseding, and the outcome of the
run that made it: ``finishes=``); the published document
file is written after the commit, atomically (temporary file, fsync, rename), with the version's
record and the audit file, and rewritten on open (:meth:`VersionRepository.recover_files`) if a
crash left it behind the catalog. The vehicles' hot path reads only that file.

May import: storage (not storage.store), calibration (types and constants), the standard library.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from calibration.reasons import Reason, ReasonCode
from calibration.document import CoefficientDocumentError, check_coefficient_document
from storage import _faults, candidates, leases
from storage.atomic import atomic_write_bytes
from storage.catalog import transaction
from storage.errors import ConflictError, InvalidDocumentError, NotFoundError, StoreError
from storage.levels import read_min_level, write_min_level
from storage.paths import check_vehicle_id
from storage.repositories.runs import RunOutcome, finish_in
from storage.rows import (epoch_us, fetch_dicts, iso_utc, json_ready, json_text, json_value, reason_records,
                          stored_reasons, utc_bound, utc_now)
from storage.sensors import (DEFAULT_SENSOR, SensorRequiredError, check_sensor_id, document_sensor_id,
                             published_file, published_files)
from storage.vehicles import ensure_vehicle, unknown_vehicle_error, vehicle_rows

#: ``champion_version`` of :meth:`VersionRepository.add` when no comparison decided the status.
NOT_COMPARED = "not compared"
#: The reason code of a version stored as a candidate because the version in service changed
#: between the champion/challenger comparison and the store (docs/coefficient-document.md).
CHAMPION_CHANGED = ReasonCode.CHAMPION_CHANGED.value


def check_document(document: dict, *, strict: bool) -> None:
    """Refuse a coefficient document a vehicle could not apply: the one validator,
    :func:`calibration.document.check_coefficient_document` (``strict`` for a version that may be
    served), its refusal raised as the store's :class:`InvalidDocumentError` (same code and field)."""
    try:
        check_coefficient_document(document, strict=strict)
    except CoefficientDocumentError as e:
        raise InvalidDocumentError(str(e), code=e.code, field=e.field) from e


VERSION_RECORD_FORMAT = "magcal.version/1"
#: A vehicle's audit file in its folder of version records.
AUDIT_FILE = "audit.json"
AUDIT_RECORD_FORMAT = "magcal.audit/1"


def version_record(row: dict) -> dict:
    """A coefficient version's record file (see :meth:`VersionRepository.record_path`) from its catalog row."""
    return {"format": VERSION_RECORD_FORMAT, "vehicle_id": row["vehicle_id"], "version": int(row["version"]),
            "document": json.loads(row["document"]), "run_id": row["run_id"], "input_key": row["input_key"],
            "reasons": json_value(row["reasons"]), "created_at": iso_utc(row["created_at"]),
            "created_at_us": epoch_us(row["created_at"]), "status_when_written": row["status"]}


def record_name(version: int) -> str:
    """A version record's file name in its vehicle's folder: ``v<NNNNNN>.json``."""
    return f"v{int(version):06d}.json"


def audit_entry(row: dict) -> dict:
    """One audit row as the audit file holds it (times as ISO text and exact µs since the epoch)."""
    entry = {"acted_at": iso_utc(row["acted_at"]), "acted_at_us": epoch_us(row["acted_at"]), "actor": row["actor"],
             "action": row["action"], "version": row["version"], "previous_version": row["previous_version"],
             "reason": row["reason"], "sensor_id": row.get("sensor_id") or DEFAULT_SENSOR}
    if row.get("publication_seq") is not None:  # issue 25: absent from the entries made before it
        entry["publication_seq"] = int(row["publication_seq"])
    return entry


def served_document(row) -> dict:
    """The document of a catalog row as served: the stored (immutable) document with the version's
    current status, and, while it is published, its publication (``sequence``, ``published_at``:
    migration 014) — the one place this is built (the published files, the API, store check)."""
    document = json.loads(row["document"])
    document["status"] = row["status"]
    seq = row.get("publication_seq")
    if row["status"] == "published" and seq is not None:
        document["publication"] = {"sequence": int(seq), "published_at": iso_utc(row["published_at"])}
    return document


def next_publication_seq(con, vehicle_id: str) -> int:
    """The vehicle's next publication sequence number: one more than any of its versions had
    (a version's ``publication_seq`` is its latest publication's, so the maximum is the last
    event's); call inside the publication's transaction under the exclusive lock."""
    return int(con.execute("SELECT coalesce(max(publication_seq), 0) + 1 FROM coefficient_versions "
                           "WHERE vehicle_id = ?", [vehicle_id]).fetchone()[0])


def audit_record(vehicle_id: str, rows: list[dict]) -> dict:
    """A vehicle's audit file (see :meth:`VersionRepository.audit_record_path`) from its audit rows, oldest first."""
    return {"format": AUDIT_RECORD_FORMAT, "vehicle_id": vehicle_id, "entries": [audit_entry(r) for r in rows]}


def move_action(to_version: int, published_version: int | None) -> str:
    """How making a superseded version published again is audited: ``rollback`` when it goes
    back (to a version older than the one published, or none is), ``publish`` when it moves
    forward to a newer one (issue 27: ``rollback --to-version`` past the published version is
    no roll-back)."""
    return "publish" if published_version is not None and int(to_version) > int(published_version) else "rollback"


def _check_actor_and_reason(action: str, actor, reason) -> None:
    """Refuse a publish, roll-back or reject without who does it and why (both are audited)."""
    if not isinstance(actor, str) or not actor.strip():
        raise StoreError(f"{action} needs the actor (who does it), got {actor!r}")
    if not isinstance(reason, str) or not reason.strip():
        raise StoreError(f"{action} needs a reason (why), got {reason!r}")


def _created_status(row: dict) -> str:
    """The status a version was created with: its stored document's (immutable; the row's
    ``status`` is the current one)."""
    return json.loads(row["document"]).get("status") or row["status"]


class VersionRepository:
    """The coefficient versions of a store at ``home`` in its ``catalog`` (holds no connection)."""

    def __init__(self, home: Path, catalog):
        self.home = home
        self._catalog = catalog

    @staticmethod
    def _served(row) -> dict:
        return served_document(row)

    def add(self, vehicle_id: str, document: dict, *, status: str, run_id: str | None = None,
            input_key: str | None = None, reasons: list | None = None, actor: str = "pipeline",
            comparison: dict | None = None, champion_version: int | None | str = NOT_COMPARED,
            finishes: RunOutcome | None = None) -> dict:
        """Store a new coefficient version (numbered max + 1 for the vehicle) and return it.

        ``vehicle_id``, ``version``, ``status`` and ``created_at`` are filled into the document;
        its ``sensor_id`` (``default`` when absent) names the magnetometer it is for. A published
        version supersedes the published one of the same sensor (audited as ``publish`` by
        ``actor``). If a version with the same ``input_key`` exists, it is returned and nothing is
        added (re-runs on identical inputs are idempotent). A ``candidate`` (issue 17: passed its
        gates, validated worse than the published one) is stored and not served; the
        champion/challenger ``comparison`` that decided the status is recorded with it.

        ``champion_version``: the published version of the sensor the comparison was made
        against (None: there was none). If, inside this transaction, the sensor's published
        version is another one (someone published or rolled back meanwhile), a ``published``
        version is stored as ``candidate`` with the reason ``champion_changed``: never published
        on a stale comparison.

        ``finishes``: the outcome of the run that made this version, recorded in the same
        transaction (issue 25 item 5) with the version linked — the found one when the
        ``input_key`` was stored before — so no crash leaves a stored version and its run
        'running' (later 'failed'), nor a finished run without its version.
        """
        entry = NewVersion(vehicle_id, document, status, run_id=run_id, input_key=input_key, reasons=reasons,
                           actor=actor, comparison=comparison, champion_version=champion_version)
        return self._store_versions([entry], finishes)[0]

    def add_many(self, versions) -> list[dict]:
        """Store many new coefficient versions (:class:`NewVersion`: each what :meth:`add` takes)
        in one catalog transaction, in order, and return them: the import of a fleet's archive
        of versions, where a transaction per version would cost a catalog connection and a
        commit each. Every version is numbered, superseded, audited and compared exactly as
        :meth:`add` does it, one after the other (a later version of a vehicle sees the earlier
        ones of the same call; an ``input_key`` given twice gives the first's version).

        All or nothing: every document is checked before the catalog is touched, and any
        refusal raises it and leaves the store as it was (no row, no audit entry, no file).
        After the commit each new version's record is written, and each (vehicle, sensor)'s
        audit file and published document once.
        """
        return self._store_versions(list(versions), None)

    def _store_versions(self, entries: list["NewVersion"], finishes: RunOutcome | None) -> list[dict]:
        """:meth:`add` and :meth:`add_many`: ``finishes`` only with one entry (a run makes one version)."""
        checked = [_checked_version(entry) for entry in entries]  # refusals before the catalog is touched
        if not checked:
            return []
        out, created, vehicles = [], [], set()
        with self._catalog.exclusive() as con:
            with transaction(con):
                for entry, (plain, sensor_id, reasons) in zip(entries, checked):
                    found = self._found_by_input_key(con, entry.vehicle_id, entry.input_key)
                    if found is not None:
                        if finishes is not None:
                            finish_in(con, finishes, version=int(found["version"]), home=self.home)
                            leases.HEARTBEAT.release(finishes.run_id)  # should the commit fail, the run is found abandoned
                        out.append(found)
                        continue
                    now = utc_now()
                    if entry.vehicle_id not in vehicles:
                        ensure_vehicle(con, entry.vehicle_id)
                        vehicles.add(entry.vehicle_id)
                    stored = self._insert_version(con, entry, plain, sensor_id, reasons, now)
                    if finishes is not None:
                        finish_in(con, finishes, version=int(stored["version"]), home=self.home, at=now)
                    out.append(stored)
                    created.append((entry.vehicle_id, int(stored["version"]), stored["status"], sensor_id))
                if created:
                    _faults.hook("publish_before_commit", self.home)
            if not created:
                return out
            _faults.hook("publish_after_commit", self.home)
            if finishes is not None:
                leases.HEARTBEAT.release(finishes.run_id)
            self._write_files_of(con, created)
        return out

    def _found_by_input_key(self, con, vehicle_id: str, input_key: str | None) -> dict | None:
        """The version of ``vehicle_id`` made from ``input_key`` before (in this transaction too), or None."""
        if input_key is None:
            return None
        rows = fetch_dicts(con.execute("SELECT document, status, publication_seq, published_at "
                                       "FROM coefficient_versions WHERE vehicle_id = ? AND input_key = ?",
                                       [vehicle_id, input_key]))
        return self._served(rows[0]) if rows else None

    def _insert_version(self, con, entry: "NewVersion", plain: dict, sensor_id: str, reasons: list, now) -> dict:
        """Number, supersede, insert, compare and audit one new version of a vehicle whose row
        is there (:func:`storage.vehicles.ensure_vehicle`) inside the caller's transaction; the
        stored document (with its publication while published)."""
        vehicle_id, status, comparison = entry.vehicle_id, entry.status, entry.comparison
        version = con.execute("SELECT coalesce(max(version), 0) + 1 FROM coefficient_versions "
                              "WHERE vehicle_id = ?", [vehicle_id]).fetchone()[0]
        previous = self._current_version(con, vehicle_id, sensor_id)
        if status == "published" and entry.champion_version != NOT_COMPARED and previous != entry.champion_version:
            status, comparison, reason = _champion_changed(sensor_id, entry.champion_version, previous, comparison)
            reasons = reasons + [reason]
        stored = dict(plain, vehicle_id=vehicle_id, version=int(version), status=status, created_at=iso_utc(now))
        seq = None
        if status == "published":
            seq = next_publication_seq(con, vehicle_id)
            con.execute("UPDATE coefficient_versions SET status = 'superseded', status_changed_at = ? "
                        "WHERE vehicle_id = ? AND sensor_id = ? AND status = 'published'",
                        [now, vehicle_id, sensor_id])
        con.execute("INSERT INTO coefficient_versions (vehicle_id, version, status, document, run_id, input_key, "
                    "reasons, created_at, status_changed_at, sensor_id, publication_seq, published_at) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    [vehicle_id, version, status, json.dumps(stored, sort_keys=True), entry.run_id, entry.input_key,
                     json_text(reasons), now, now, sensor_id, seq, now if seq is not None else None])
        if comparison is not None:
            candidates.insert_comparison(con, vehicle_id, int(version), comparison, now, sensor_id)
        if status == "published":
            self._audit(con, now, entry.actor, "publish", vehicle_id, version, previous,
                        f"new version from run {entry.run_id}" if entry.run_id else "new version", sensor_id, seq)
            stored["publication"] = {"sequence": seq, "published_at": iso_utc(now)}
        return stored

    def _write_files_of(self, con, created: list[tuple[str, int, str, str]]) -> None:
        """After the commit of new versions ``(vehicle, version, status, sensor)``: each one's
        record, and once per vehicle its audit file, once per (vehicle, sensor) its published
        document (also repairing a file a crashed process left behind the catalog)."""
        published: dict[tuple[str, str], bool] = {}
        numbers: dict[str, list[int]] = {}
        for vehicle_id, version, status, sensor_id in created:
            numbers.setdefault(vehicle_id, []).append(version)
            key = (vehicle_id, sensor_id)
            published[key] = published.get(key, False) or status == "published"
        for vehicle_id, versions in numbers.items():  # one read of the new rows per vehicle
            for row in fetch_dicts(con.execute("SELECT * FROM coefficient_versions WHERE vehicle_id = ? AND "
                                               "list_contains(?, version) ORDER BY version", [vehicle_id, versions])):
                self._write_record(row)
        for vehicle_id in dict.fromkeys(v for (v, _), p in published.items() if p):
            self.write_audit_record(con, vehicle_id)
        for (vehicle_id, sensor_id), any_published in published.items():
            self.materialise_published(con, vehicle_id, sensor_id, only_if_stale=not any_published)

    @staticmethod
    def _current_version(con, vehicle_id: str, sensor_id: str) -> int | None:
        row = con.execute("SELECT version FROM coefficient_versions WHERE vehicle_id = ? AND sensor_id = ? "
                          "AND status = 'published'", [vehicle_id, sensor_id]).fetchone()
        return None if row is None else row[0]

    @staticmethod
    def _audit(con, at, actor, action, vehicle_id, version, previous, reason, sensor_id, publication_seq=None) -> None:
        con.execute("INSERT INTO audit_log (acted_at, actor, action, vehicle_id, version, previous_version, reason, "
                    "sensor_id, publication_seq) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    [at, actor, action, vehicle_id, version, previous, reason, sensor_id, publication_seq])

    def _version_row(self, con, vehicle_id: str, version: int) -> dict:
        rows = fetch_dicts(con.execute("SELECT * FROM coefficient_versions WHERE vehicle_id = ? AND version = ?",
                                       [vehicle_id, int(version)]))
        if not rows:
            raise NotFoundError(f"vehicle {vehicle_id} has no coefficient version {version}")
        return rows[0]

    def _make_current(self, vehicle_id: str, version: int, actor: str, reason: str, *, action: str,
                      allowed: tuple[str, ...]) -> dict:
        check_vehicle_id(vehicle_id)
        _check_actor_and_reason(action, actor, reason)
        with self._catalog.exclusive() as con:
            with transaction(con):
                row = self._version_row(con, vehicle_id, version)
                sensor_id = row["sensor_id"]
                if row["status"] == "published":
                    raise ConflictError(f"version {version} of vehicle {vehicle_id} is already the published one"
                                        + _for_sensor(sensor_id))
                if row["status"] not in allowed:
                    hint = ("use rollback to return to a version that was published before" if row["status"] ==
                            "superseded" else "use publish_version for a reviewed rejected version")
                    raise ConflictError(f"version {version} of vehicle {vehicle_id} is {row['status']}; {hint}")
                check_document(json.loads(row["document"]), strict=True)
                previous = self._current_version(con, vehicle_id, sensor_id)
                if action == "rollback":
                    action = move_action(version, previous)
                now = utc_now()
                seq = next_publication_seq(con, vehicle_id)  # a roll-back too: a new publication, taken
                con.execute("UPDATE coefficient_versions SET status = 'superseded', status_changed_at = ? "
                            "WHERE vehicle_id = ? AND sensor_id = ? AND status = 'published'",
                            [now, vehicle_id, sensor_id])
                con.execute("UPDATE coefficient_versions SET status = 'published', status_changed_at = ?, "
                            "publication_seq = ?, published_at = ? WHERE vehicle_id = ? AND version = ?",
                            [now, seq, now, vehicle_id, int(version)])
                self._audit(con, now, actor.strip(), action, vehicle_id, int(version), previous, reason.strip(),
                            sensor_id, seq)
                _faults.hook("publish_before_commit", self.home)
            _faults.hook("publish_after_commit", self.home)
            self.write_audit_record(con, vehicle_id)
            self.materialise_published(con, vehicle_id, sensor_id)
            return self._served(self._version_row(con, vehicle_id, version))

    def publish(self, vehicle_id: str, version: int, actor: str, reason: str) -> dict:
        """Publish a reviewed candidate or rejected version; the published one of its sensor
        becomes superseded. Audited."""
        return self._make_current(vehicle_id, version, actor, reason, action="publish_reviewed",
                                  allowed=("rejected", "candidate"))

    def reject(self, vehicle_id: str, version: int, actor: str, reason: str) -> dict:
        """Reject a candidate version (issue 17): it stays stored and is never served; the
        published one stays. Audited as ``reject``."""
        check_vehicle_id(vehicle_id)
        _check_actor_and_reason("reject", actor, reason)
        with self._catalog.exclusive() as con:
            with transaction(con):
                row = self._version_row(con, vehicle_id, version)
                candidates.check_candidate(row, vehicle_id, version)
                now = utc_now()
                con.execute("UPDATE coefficient_versions SET status = 'rejected', status_changed_at = ? "
                            "WHERE vehicle_id = ? AND version = ?", [now, vehicle_id, int(version)])
                self._audit(con, now, actor.strip(), "reject", vehicle_id, int(version),
                            self._current_version(con, vehicle_id, row["sensor_id"]), reason.strip(), row["sensor_id"])
            self.write_audit_record(con, vehicle_id)
            return self._served(self._version_row(con, vehicle_id, version))

    def candidates(self, vehicle_id: str | None = None) -> list[dict]:
        """Candidate versions awaiting an engineer (issue 17), with the comparison of each."""
        with self._catalog.shared() as con:
            return candidates.candidate_rows(con, None if vehicle_id is None else check_vehicle_id(vehicle_id))

    def set_min_level(self, vehicle_id: str, level: str, actor: str, reason: str) -> dict:
        """Set the lowest calibration level the automatic processing produces for a known
        vehicle (issue 17: ``spin`` for a vehicle without GPS); returns the setting."""
        check_vehicle_id(vehicle_id)
        for name, value in (("actor", actor), ("reason", reason)):
            if not isinstance(value, str) or not value.strip():
                raise StoreError(f"setting a minimum level needs the {name}, got {value!r}")
        with self._catalog.exclusive() as con:
            with transaction(con):
                if con.execute("SELECT count(*) FROM vehicles WHERE vehicle_id = ?", [vehicle_id]).fetchone()[0] == 0:
                    raise unknown_vehicle_error(vehicle_id, [v["vehicle_id"] for v in vehicle_rows(con)], self.home)
                write_min_level(con, vehicle_id, level, actor.strip(), reason.strip(), utc_now())
            return read_min_level(con, vehicle_id)

    def min_level(self, vehicle_id: str) -> dict:
        """The vehicle's minimum level for automatic processing (``swing`` unless set)."""
        check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            return read_min_level(con, vehicle_id)

    def comparisons(self, vehicle_id: str | None = None) -> list[dict]:
        """Every champion/challenger comparison recorded (issue 17), oldest first."""
        with self._catalog.shared() as con:
            return candidates.comparison_rows(con, None if vehicle_id is None else check_vehicle_id(vehicle_id))

    def rollback(self, vehicle_id: str, to_version: int, actor: str, reason: str) -> dict:
        """Make an earlier, once-published (now superseded) version the published one of its
        sensor again.

        The version that was published for that sensor becomes ``superseded``; documents do not
        change, only their status. Audited as ``rollback`` with the version rolled back from;
        as ``publish`` when ``to_version`` is newer than the published one (:func:`move_action`).
        """
        return self._make_current(vehicle_id, to_version, actor, reason, action="rollback",
                                  allowed=("superseded",))

    def published_sensors(self, vehicle_id: str) -> list[str]:
        """The sensors of the vehicle that have a published version, from the catalog, sorted."""
        check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            return [r[0] for r in con.execute("SELECT sensor_id FROM coefficient_versions WHERE vehicle_id = ? AND "
                                              "status = 'published' ORDER BY sensor_id", [vehicle_id]).fetchall()]

    def latest_published(self, vehicle_id: str, sensor_id: str | None = None) -> dict | None:
        """The published document of a vehicle's sensor from the catalog, or None. Without
        ``sensor_id``: the vehicle's one published document; :class:`SensorRequiredError` when
        several sensors have one."""
        check_vehicle_id(vehicle_id)
        if sensor_id is not None:
            check_sensor_id(sensor_id)
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT document, status, sensor_id, publication_seq, published_at "
                                           "FROM coefficient_versions WHERE "
                                           "vehicle_id = ? AND status = 'published' AND (? IS NULL OR sensor_id = ?) "
                                           "ORDER BY sensor_id", [vehicle_id, sensor_id, sensor_id]))
        if len(rows) > 1:
            raise SensorRequiredError(vehicle_id, [r["sensor_id"] for r in rows])
        return self._served(rows[0]) if rows else None

    def every_published(self) -> list[tuple[str, str, dict]]:
        """(vehicle, sensor, published document) of every (vehicle, sensor) with one, from the
        catalog in one query (the API's hot-path cache is primed with them at start)."""
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT vehicle_id, sensor_id, document, status, publication_seq, "
                                           "published_at FROM coefficient_versions WHERE status = 'published' "
                                           "ORDER BY vehicle_id, sensor_id"))
        return [(r["vehicle_id"], r["sensor_id"], self._served(r)) for r in rows]

    def published_for_log(self, vehicle_id: str, sensor_id: str) -> dict | None:
        """The published document a log of magnetometer ``sensor_id`` is checked against (drift
        checks): that sensor's; else the vehicle's one published document (a named log of
        another sensor: the check flags the swap), or the first of several for a named sensor
        none of them is for; None when the vehicle has none, or when an unnamed log cannot tell
        which of several sensors it comes from."""
        sensors = self.published_sensors(vehicle_id)
        if sensor_id in sensors:
            return self.latest_published(vehicle_id, sensor_id)
        if len(sensors) == 1 or (sensors and sensor_id != DEFAULT_SENSOR):
            return self.latest_published(vehicle_id, sensors[0])
        return None

    def get(self, vehicle_id: str, version: int) -> dict:
        check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            return self._served(self._version_row(con, vehicle_id, version))

    def find_by_input_key(self, vehicle_id: str, input_key: str) -> dict | None:
        """The version made from these inputs before, if any (see :meth:`add`)."""
        check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT document, status, publication_seq, published_at FROM "
                                           "coefficient_versions WHERE vehicle_id = ? AND input_key = ? "
                                           "ORDER BY version LIMIT 1", [vehicle_id, input_key]))
        return self._served(rows[0]) if rows else None

    def list(self, vehicle_id: str, since=None, until=None, reason: str | None = None,
             sensor_id: str | None = None) -> list[dict]:
        """A vehicle's versions, oldest first, created in [since, until]; ``reason``: only those
        rejected with a reason of that code; ``sensor_id``: only that sensor's. Each has its
        current ``status`` and the ``created_status`` it was created with."""
        check_vehicle_id(vehicle_id)
        if sensor_id is not None:
            check_sensor_id(sensor_id)
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute(
                "SELECT * FROM coefficient_versions WHERE vehicle_id = ? AND (? IS NULL OR created_at >= ?) "
                "AND (? IS NULL OR created_at <= ?) AND (? IS NULL OR sensor_id = ?) ORDER BY version",
                [vehicle_id, *[utc_bound(since, "since")] * 2, *[utc_bound(until, "until")] * 2, sensor_id, sensor_id]))
        return [{"vehicle_id": r["vehicle_id"], "version": r["version"], "sensor_id": r["sensor_id"],
                 "status": r["status"], "created_status": _created_status(r), "created_at": iso_utc(r["created_at"]),
                 "status_changed_at": iso_utc(r["status_changed_at"]), "run_id": r["run_id"],
                 "input_key": r["input_key"], "reasons": stored_reasons(r["reasons"]),
                 "document": self._served(r)} for r in rows
                if reason is None or any(x["code"] == reason for x in stored_reasons(r["reasons"]))]

    def audit_log(self, vehicle_id: str | None = None) -> list[dict]:
        """Publish, roll-back and reject actions, oldest first (each with its version's sensor)."""
        if vehicle_id is not None:
            check_vehicle_id(vehicle_id)
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT * FROM audit_log WHERE ? IS NULL OR vehicle_id = ? ORDER BY id",
                                           [vehicle_id, vehicle_id]))
        return [dict(r, acted_at=iso_utc(r["acted_at"])) for r in rows]

    # ---- the published documents (the vehicles' hot path) ----------------------------------

    def published_path(self, vehicle_id: str, sensor_id: str = DEFAULT_SENSOR) -> Path:
        """``published/<id>.json`` for the unnamed sensor (the layout before sensors), else
        ``published/<id>/<sensor>.json``."""
        return published_file(self.home / "published", check_vehicle_id(vehicle_id), check_sensor_id(sensor_id))

    def read_published(self, vehicle_id: str, sensor_id: str | None = None) -> dict | None:
        """A published coefficient document (docs/coefficient-document.md) from its file (no
        catalog access), or None. Without ``sensor_id``: the vehicle's one published document
        (:func:`storage.sensors.published_files` says which); :class:`SensorRequiredError` when
        several sensors have one."""
        if sensor_id is None:
            found = published_files(self.home / "published", check_vehicle_id(vehicle_id))
            if len(found) > 1:
                raise SensorRequiredError(vehicle_id, sorted(found))
            if not found:
                return None
            sensor_id = next(iter(found))
        try:
            return json.loads(self.published_path(vehicle_id, sensor_id).read_bytes())
        except FileNotFoundError:
            return None

    def materialise_published(self, con, vehicle_id: str, sensor_id: str = DEFAULT_SENSOR,
                              only_if_stale: bool = False) -> None:
        """Write (or remove) a sensor's published document file from the catalog; call under the
        exclusive lock."""
        path = self.published_path(vehicle_id, sensor_id)
        rows = fetch_dicts(con.execute("SELECT document, status, publication_seq, published_at FROM coefficient_versions "
                                       "WHERE vehicle_id = ? AND sensor_id = ? AND status = 'published'",
                                       [vehicle_id, sensor_id]))
        if not rows:
            path.unlink(missing_ok=True)
            return
        self._write_published(path, self._served(rows[0]), only_if_stale)

    @staticmethod
    def _write_published(path: Path, served: dict, only_if_stale: bool) -> None:
        """Write a published document file (atomically); ``only_if_stale``: not when the file
        already holds that document (as `magcal store check` compares them: parsed)."""
        if only_if_stale and _read_json(path) == served:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, json.dumps(served, sort_keys=True, indent=1).encode())

    def materialise_every_published(self, con) -> int:
        """Rewrite every published document file that differs from the catalog (recovery, the
        replicas of a PostgreSQL catalog), reading the published rows in one query; return the
        number of (vehicle, sensor) published."""
        rows = fetch_dicts(con.execute("SELECT vehicle_id, sensor_id, document, status, publication_seq, published_at "
                                       "FROM coefficient_versions WHERE status = 'published' "
                                       "ORDER BY vehicle_id, sensor_id"))
        for row in rows:
            self._write_published(self.published_path(row["vehicle_id"], row["sensor_id"]), self._served(row),
                                  only_if_stale=True)
        return len(rows)

    def _retire_old_layout_files(self, con) -> None:
        """A store made before sensors kept a named magnetometer's published document at
        ``published/<id>.json``; it is at ``published/<id>/<sensor>.json`` now (written just
        before), so the old file is removed when the vehicle's unnamed sensor has no published
        version (else it would be served as the unnamed sensor's)."""
        named = con.execute("SELECT vehicle_id, sensor_id, version FROM coefficient_versions WHERE status = 'published' "
                            "AND sensor_id <> 'default'").fetchall()
        unnamed = {r[0] for r in con.execute("SELECT vehicle_id FROM coefficient_versions WHERE status = 'published' "
                                             "AND sensor_id = 'default'").fetchall()}
        for vehicle_id, sensor_id, version in named:
            old = self.published_path(vehicle_id)
            if vehicle_id in unnamed or not old.exists():
                continue
            try:
                held = json.loads(old.read_bytes())
            except ValueError:
                continue
            if isinstance(held, dict) and document_sensor_id(held) == sensor_id:
                old.unlink(missing_ok=True)

    # ---- version records: what a lost catalog's versions and audit are rebuilt from ---------

    def record_path(self, vehicle_id: str, version: int) -> Path:
        """``versions/<vehicle id>/v<NNNNNN>.json``: a version as created (document, run, inputs), immutable."""
        return self.home / "versions" / check_vehicle_id(vehicle_id) / record_name(version)

    def audit_record_path(self, vehicle_id: str) -> Path:
        """``versions/<vehicle id>/audit.json``: the vehicle's publish / roll-back audit, oldest first."""
        return self.home / "versions" / check_vehicle_id(vehicle_id) / AUDIT_FILE

    def write_version_record(self, con, vehicle_id: str, version: int) -> None:
        self._write_record(self._version_row(con, vehicle_id, version))

    def _write_record(self, row: dict) -> None:
        """The version record file of a ``coefficient_versions`` row."""
        atomic_write_bytes(self.record_path(row["vehicle_id"], row["version"]),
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
        self.materialise_every_published(con)
        self._retire_old_layout_files(con)
        self._recover_version_records(con)
        self._recover_audit_records(con)

    def _recover_version_records(self, con) -> None:
        """Write the version records missing from ``versions/<id>/`` (one listing per vehicle)."""
        held: dict[str, set[str]] = {}
        folder = os.path.join(self.home, "versions")
        for vehicle_id, version in con.execute("SELECT vehicle_id, version FROM coefficient_versions").fetchall():
            if vehicle_id not in held:
                try:
                    held[vehicle_id] = set(os.listdir(os.path.join(folder, check_vehicle_id(vehicle_id))))
                except FileNotFoundError:
                    held[vehicle_id] = set()
            if record_name(version) not in held[vehicle_id]:
                self.write_version_record(con, vehicle_id, version)

    def _recover_audit_records(self, con) -> None:
        """Rewrite each audit file behind the catalog. The audit log only grows (rows are
        inserted, never changed), and a crash leaves a file behind it — fewer entries — so a
        file holding the catalog's number of entries for its vehicle, the newest equal to the
        catalog's, is whole (one query, a window function over every vehicle; `magcal store
        check` compares every entry)."""
        newest = fetch_dicts(con.execute(
            "SELECT * FROM (SELECT *, row_number() OVER (PARTITION BY vehicle_id ORDER BY id DESC) AS newest_first, "
            "count(*) OVER (PARTITION BY vehicle_id) AS n_entries FROM audit_log) AS ranked WHERE newest_first = 1"))
        folder = os.path.join(self.home, "versions")
        for row in newest:
            held = _read_json(os.path.join(folder, check_vehicle_id(row["vehicle_id"]), AUDIT_FILE))
            entries = held.get("entries") if isinstance(held, dict) and held.get("format") == AUDIT_RECORD_FORMAT \
                and held.get("vehicle_id") == row["vehicle_id"] else None
            if isinstance(entries, list) and len(entries) == row["n_entries"] and entries[-1] == audit_entry(row):
                continue
            self.write_audit_record(con, row["vehicle_id"])


@dataclass(frozen=True)
class NewVersion:
    """One new coefficient version of :meth:`VersionRepository.add_many`: what
    :meth:`VersionRepository.add` takes (a run's outcome, ``finishes``, is :meth:`add`'s alone)."""

    vehicle_id: str
    document: dict
    status: str
    run_id: str | None = None
    input_key: str | None = None
    reasons: list | None = None
    actor: str = "pipeline"
    comparison: dict | None = None
    champion_version: int | None | str = NOT_COMPARED


def _checked_version(entry: NewVersion) -> tuple[dict, str, list]:
    """(the document as plain JSON, its sensor, the reasons as records) of a new version; the
    refusal of a wrong vehicle id, status, document or sensor id."""
    check_vehicle_id(entry.vehicle_id)
    if entry.status not in ("published", "rejected", "candidate"):
        raise StoreError(f"a new version's status must be 'published', 'candidate' or 'rejected', got {entry.status!r}")
    check_document(entry.document, strict=entry.status != "rejected")
    sensor_id = check_sensor_id(document_sensor_id(entry.document))
    return json_ready(entry.document), sensor_id, reason_records(entry.reasons)


def _read_json(path) -> object:
    """A JSON file's value; None when it is missing or unreadable."""
    try:
        with open(path, "rb") as f:
            return json.loads(f.read())
    except (OSError, ValueError):
        return None


def _for_sensor(sensor_id: str) -> str:
    return "" if sensor_id == DEFAULT_SENSOR else f" of magnetometer {sensor_id}"


def _champion_changed(sensor_id: str, compared_with, in_service, comparison: dict | None
                      ) -> tuple[str, dict | None, dict]:
    """('candidate', the comparison marked stale, the reason) for a version whose comparison was
    made against another version than the one in service now (see :meth:`VersionRepository.add`)."""
    was = "no version" if compared_with is None else f"version {compared_with}"
    now = "none is" if in_service is None else f"version {in_service} is"
    message = (f"champion_changed: compared with {was} in service{_for_sensor(sensor_id)}, but {now} in service now "
               "(published or rolled back meanwhile): kept as a candidate for an engineer to publish or reject")
    if comparison is not None:
        comparison = dict(comparison, outcome="candidate", summary=message,
                          champion_changed={"compared_with": compared_with, "in_service": in_service})
    return "candidate", comparison, Reason(ReasonCode.CHAMPION_CHANGED, message, None, None).to_dict()


__all__ = ["VersionRepository", "NewVersion", "check_document", "version_record", "audit_entry", "audit_record",
           "VERSION_RECORD_FORMAT", "AUDIT_RECORD_FORMAT", "served_document", "next_publication_seq", "NOT_COMPARED", "CHAMPION_CHANGED"]
