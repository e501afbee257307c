"""Checking a store's catalog against its files, and rebuilding a lost or damaged catalog from them.

:func:`check_store` reads (it writes only its memory of the files it found in agreement, so that
the next check reads only what changed: :mod:`storage.check_cache`) and lists every
disagreement: a trial file without a row, a row without its file, a file whose SHA-256 or footer
facts differ from its row, a published document that is not its version as the catalog has it, a
version record or audit file behind the catalog, a token snapshot that is not the active tokens.
:func:`repair_store` builds a new catalog from what the old one still holds (when DuckDB can
open it) and from the files — the facts in each trial file's footer, the version records and
audit files under ``versions/``, the published documents and the token snapshot — then moves the
old catalog aside (never deletes it) and puts the new one in its place. It says what it could
not recover.

May import: storage, pyarrow, duckdb, the standard library.
"""

from __future__ import annotations

import datetime as _dt
import fcntl
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import duckdb
import pyarrow.compute as pc

from storage import _faults
from storage.analytics import analytics_path
from storage.catalog import (CATALOG_FILE, CONFIG, Catalog, is_damage, migrate, migrations, refuse_newer_schema,
                             schema_version, transaction)
from storage.pg_schema import pg_migrations, schema_version as pg_schema_version
from storage.catalog_backend import migrate_catalog, open_catalog
from storage.check_cache import Verified, folder_stamp, load_verified, save_verified, stamp
from storage.errors import CatalogMissingError, StoreError
from storage.ingest import DATA_FILE, read_trial_file_facts
from storage.paths import TRIAL_ID_PATTERN, VEHICLE_ID_PATTERN, resolve_home
from storage.atomic import atomic_write_bytes, fsync_path, left_by_dead_writer, temp_name
from storage.rows import fetch_dicts, utc_now
from storage.repositories.tokens import active_token_rows, snapshot_of_rows
from storage.repositories.signing_keys import keys_in_service
from storage.repositories.versions import AUDIT_FILE, audit_entry, record_name, served_document, version_record
from storage.sensors import DEFAULT_SENSOR, document_sensor_id
from storage.store import DEFAULT_UNITS, Store
from storage.trial_files import TrialFiles

_VERSION_COLUMNS = ("vehicle_id, version, status, document, run_id, input_key, reasons, created_at, status_changed_at, "
                    "sensor_id")
#: Tables copied from a readable old catalog, in an order that respects nothing but readability.
SALVAGED_TABLES = ("vehicles", "trials", "calibration_runs", "run_steps", "backstep_passes", "gate_results",
                   "coefficient_versions", "audit_log", "drift_checks", "tokens")
#: Tables whose ids come from a sequence: copied in id order without the id (the sequence renumbers).
_SEQUENCED = {"audit_log": "id", "drift_checks": "id"}


@dataclass(frozen=True)
class Finding:
    """One disagreement between catalog and files. ``code`` is stable (scripts may match it)."""

    code: str
    path: str     # relative to the store's home
    detail: str

    def line(self) -> str:
        return f"{self.code}: {self.path}: {self.detail}"


@dataclass
class CheckReport:
    home: str
    findings: list[Finding] = field(default_factory=list)
    checked: dict[str, int] = field(default_factory=dict)
    #: the catalog's signing keys in service (issue 25); None when the catalog could not be read
    signing_keys: list[dict] | None = None

    @property
    def ok(self) -> bool:
        return not self.findings

    def add(self, code: str, path: str, detail: str) -> None:
        self.findings.append(Finding(code, path, detail))

    def to_dict(self) -> dict:
        return {"home": self.home, "ok": self.ok, "checked": self.checked,
                "findings": [vars(f) for f in self.findings]}


def _file_rel(files: TrialFiles, data_path: str) -> str:
    """A trial file as findings name it: ``trials/<key>`` (relative to the home for the default root)."""
    return "trials/" + files.key(data_path)


def _catalog_state(catalog: Catalog) -> tuple[str, str | None]:
    """('missing' | 'damaged' | 'readable', why) of the catalog file; call under the lock."""
    if not catalog.path.exists():
        return "missing", None
    try:
        con = duckdb.connect(str(catalog.path), read_only=True, config=CONFIG)
    except duckdb.Error as e:
        if is_damage(e) or not isinstance(e, duckdb.IOException):
            return "damaged", str(e).splitlines()[0]
        raise StoreError(f"catalog {catalog.path} cannot be opened: {str(e).splitlines()[0]} — another program "
                         "holds the file open; close it and run the command again") from e
    try:
        con.execute("SELECT count(*) FROM trials").fetchone()
        return "readable", None
    except duckdb.Error as e:
        return "damaged", str(e).splitlines()[0]
    finally:
        con.close()


#: Per vehicle, how many audit rows the catalog holds and a fingerprint of them, computed by the
#: database (the same SQL on DuckDB and PostgreSQL; each backend's text of a time is its own, and
#: a fingerprint is only ever compared with one the same catalog gave).
AUDIT_FINGERPRINT_SQL = (
    "SELECT vehicle_id, count(*), md5(string_agg(concat_ws('|', CAST(id AS VARCHAR), CAST(acted_at AS VARCHAR), "
    "actor, action, CAST(version AS VARCHAR), coalesce(CAST(previous_version AS VARCHAR), '-'), "
    "coalesce(reason, '-'), coalesce(sensor_id, '-'), coalesce(CAST(publication_seq AS VARCHAR), '-')), "
    "',' ORDER BY id)) FROM audit_log GROUP BY vehicle_id")
#: Per vehicle folder of the trial files (``vehicle=<id>``, the second part of a data path), how
#: many trial rows the catalog holds and a fingerprint of their paths and hashes: the sum, as
#: exact text, of a 64-bit hash of each row — the database's own text hash (DuckDB's ``hash``,
#: PostgreSQL's ``hashtextextended``, the one its hash partitions are stored by, so stable across
#: its versions). An order-free sum: an MD5 of the rows in order costs the sort (100,000 rows:
#: ~25 ms against ~110 ms on DuckDB, ~85 ms against ~240 ms on PostgreSQL).
TRIAL_FINGERPRINT_SQL = {
    "duckdb": "SELECT split_part(data_path, '/', 2), count(*), CAST(sum(hash(data_path || '|' || "
              "coalesce(file_sha256, '-'))) AS VARCHAR) FROM trials GROUP BY 1",
    "postgres": "SELECT split_part(data_path, '/', 2), count(*), CAST(sum(hashtextextended(data_path || '|' || "
                "coalesce(file_sha256, '-'), 0)) AS VARCHAR) FROM trials GROUP BY 1",
}
_TRIAL_ROWS = ("SELECT * FROM (SELECT split_part(data_path, '/', 2) AS folder, data_path, trial_id, vehicle_id, kind, "
               "content_sha256, n_rows, file_sha256 FROM trials) AS t")
#: Up to this many keys a check fetches rows by ``IN (…)`` lists of ``_IN_BATCH``; beyond, one scan.
_FEW_KEYS = 5000
_IN_BATCH = 500


def _rows_with(con, select: str, column: str, values, order: str) -> list[dict]:
    """The rows of ``select`` whose ``column`` is one of ``values`` (few: looked up in batches;
    many: one scan of the table, filtered here)."""
    values = sorted(values)
    if not values:
        return []
    if len(values) > _FEW_KEYS:
        wanted = set(values)
        return [r for r in fetch_dicts(con.execute(f"{select} ORDER BY {order}")) if r[column] in wanted]
    rows: list[dict] = []
    for i in range(0, len(values), _IN_BATCH):
        batch = values[i:i + _IN_BATCH]
        rows += fetch_dicts(con.execute(f"{select} WHERE {column} IN ({', '.join('?' * len(batch))}) "
                                        f"ORDER BY {order}", batch))
    return rows


#: Per published version, a fingerprint of what its served document is made of (the stored
#: document, status, publication), computed by the database.
PUBLISHED_FINGERPRINT_SQL = (
    "SELECT vehicle_id, sensor_id, version, md5(concat_ws('|', CAST(document AS VARCHAR), status, "
    "coalesce(CAST(publication_seq AS VARCHAR), '-'), coalesce(CAST(published_at AS VARCHAR), '-'))) "
    "FROM coefficient_versions WHERE status = 'published'")


def _snapshot(con, dialect: str) -> dict:
    """What the check compares, read from an open catalog connection (``dialect`` 'duckdb' or
    'postgres'), without the rows themselves: each trial folder's fingerprint, every version's
    key, each published version's and each vehicle's audit fingerprint, the active tokens and
    signing keys. The rows behind the files that must be compared are fetched by
    :func:`_fetch_rows`, once the files tell which changed."""
    return {
        "trial_fingerprints": {f: (int(n), fp) for f, n, fp in
                               con.execute(TRIAL_FINGERPRINT_SQL[dialect]).fetchall()},
        "trials": [],  # the rows of the vehicle folders not settled: _fetch_rows
        "folders_settled": {},  # vehicle folder → its stamp, of the folders not compared file by file
        "version_records": {_record_rel(v, n): (v, int(n)) for v, n in con.execute(
            "SELECT vehicle_id, version FROM coefficient_versions ORDER BY vehicle_id, version").fetchall()},
        "versions": {},  # (vehicle, version) → row, of the records read: _fetch_rows
        "published": {(v, sensor): (int(n), fp) for v, sensor, n, fp in con.execute(PUBLISHED_FINGERPRINT_SQL).fetchall()},
        "served": {},  # (vehicle, sensor) → served document, of the published files read: _fetch_rows
        "audit_fingerprints": {v: (int(n), fp) for v, n, fp in con.execute(AUDIT_FINGERPRINT_SQL).fetchall()},
        "audit": {},  # vehicle → its audit entries, of the audit files read: _fetch_rows
        "tokens": snapshot_of_rows(active_token_rows(con))["tokens"],
        "signing_keys": keys_in_service(fetch_dicts(con.execute("SELECT * FROM signing_keys ORDER BY added_at, "
                                                                "key_id")), utc_now()),  # issue 25
    }


def _fetch_rows(con, snap: dict, listed: dict[str, dict], before: Verified, published: dict,
               records: dict) -> None:
    """Into ``snap``, the catalog rows of the files to compare: the trial rows of every vehicle
    folder not settled (its listing or its rows' fingerprint not what a check found in
    agreement), the version rows of the records read, the audit entries of the audit files
    read, the served documents of the published files read (the others are :data:`UNCHANGED`)."""
    fingerprints = snap["trial_fingerprints"]
    for folder, files in listed.items():
        if folder in fingerprints and folder in before.folders:
            seen = folder_stamp(files, fingerprints[folder][1])
            if before.folders[folder] == seen:
                snap["folders_settled"][folder] = seen
    unsettled = (listed.keys() | fingerprints.keys()) - snap["folders_settled"].keys()
    snap["trials"] = _rows_with(con, _TRIAL_ROWS, "folder", unsettled, "trial_id")
    versions = {key for rel, key in snap["version_records"].items() if records.get(rel) is not UNCHANGED}
    shown = {key for key in snap["published"] if published.get(key) is not UNCHANGED}
    wanted = {v for v, _ in versions} | {v for v, _ in shown}
    for row in _rows_with(con, "SELECT * FROM coefficient_versions", "vehicle_id", wanted, "vehicle_id, version"):
        key = (row["vehicle_id"], int(row["version"]))
        if key in versions:
            snap["versions"][key] = row
        if row["status"] == "published" and (row["vehicle_id"], row["sensor_id"]) in shown:
            snap["served"][(row["vehicle_id"], row["sensor_id"])] = served_document(row)
    audited = [v for v in snap["audit_fingerprints"] if records.get(_audit_rel(v)) is not UNCHANGED]
    for row in _rows_with(con, "SELECT * FROM audit_log", "vehicle_id", audited, "vehicle_id, id"):
        snap["audit"].setdefault(row["vehicle_id"], []).append(audit_entry(row))


def _record_rel(vehicle_id: str, version) -> str:
    return f"versions/{vehicle_id}/{record_name(version)}"


def _audit_rel(vehicle_id: str) -> str:
    return f"versions/{vehicle_id}/{AUDIT_FILE}"


def _published_files(home: Path) -> dict[tuple[str, str], Path]:
    """``{(vehicle, sensor): path}`` of every published document file: ``published/<id>.json``
    (the unnamed sensor) and ``published/<id>/<sensor>.json``."""
    found = {(p.stem, DEFAULT_SENSOR): p for p in (home / "published").glob("*.json")}
    for p in (home / "published").glob("*/*.json"):
        if not p.name.startswith(".") and p.stem != DEFAULT_SENSOR:
            found[(p.parent.name, p.stem)] = p
    return found


def _published_rel(vehicle_id: str, sensor_id: str) -> str:
    return f"published/{vehicle_id}.json" if sensor_id == DEFAULT_SENSOR else f"published/{vehicle_id}/{sensor_id}.json"


def _read_json(path: Path):
    try:
        return json.loads(path.read_bytes())
    except FileNotFoundError:
        return None
    except ValueError:
        return ValueError


def check_store(home=None, *, full: bool = False) -> CheckReport:
    """Compare the catalog of the store at ``home`` with its files; see the module docstring.

    A file found in agreement by an earlier check and unchanged since (its size, its
    modification time and what of the catalog it agreed with) is not read again, nor the
    catalog rows it would be compared with (:mod:`storage.check_cache`); ``full`` reads every
    file."""
    home = resolve_home(home)
    if not home.is_dir():
        raise StoreError(f"there is no store at {home}: check --home or MAGCAL_HOME")
    report = CheckReport(str(home))
    files = TrialFiles(home)
    listed = files.list_vehicle_folders()  # before the catalog is read: a later ingest is not an orphan
    before = Verified() if full else load_verified(home)
    verified = Verified()
    catalog = open_catalog(home)
    if catalog.dialect == "postgres":
        snap, published, records, tokens = _postgres_snapshot(catalog, home, report, listed, before, verified)
    else:
        snap, published, records, tokens = _duckdb_snapshot(catalog, home, report, listed, before, verified)
    _check_trial_files(files, catalog, listed, snap, report, before, verified)
    if snap is None:
        return report
    _check_documents(snap, published, records, tokens, report, verified)
    save_verified(home, verified, before)  # what changed since: a check that changed nothing writes nothing
    # The caller (services.cli.store) checks these against the home's key files (cryptography).
    report.signing_keys = snap["signing_keys"]
    return report


#: A version record or audit file not read again: it agreed with the catalog, unchanged since.
UNCHANGED = object()


def _read_unless_unchanged(path: str | Path, rel: str, seen: str, before: Verified, verified: Verified):
    """A JSON file's content, or :data:`UNCHANGED` when ``seen`` is the stamp a check found it
    in agreement with; ``seen`` is remembered (the comparison drops it if the file disagrees)."""
    verified.records[rel] = seen
    return UNCHANGED if before.records.get(rel) == seen else _read_json(Path(path))


def _fingerprint_stamp(st: os.stat_result, fingerprint: tuple[int, str] | None) -> str:
    """The stamp of a file compared with catalog rows: its size and time, the rows' fingerprint."""
    return stamp(st.st_size, st.st_mtime_ns, fingerprint[1] if fingerprint else "none")


def _read_files(home: Path, snap: dict, before: Verified, verified: Verified,
                report: CheckReport) -> tuple[dict, dict, object]:
    """The published documents, version records (and audit files) and token snapshot of ``home``;
    a file unchanged since a check found it in agreement is :data:`UNCHANGED`, not read (an
    audit file's and a published document's stamp carry the catalog's fingerprint in ``snap``)."""
    published = {key: _read_unless_unchanged(path, _published_rel(*key),
                                             _fingerprint_stamp(path.stat(), snap["published"].get(key)),
                                             before, verified)
                 for key, path in _published_files(home).items()}
    records: dict = {}
    try:
        vehicles = [e for e in os.scandir(home / "versions") if e.is_dir()]
    except FileNotFoundError:
        vehicles = []
    for vehicle in vehicles:
        for entry in os.scandir(vehicle.path):
            if not entry.name.endswith(".json") or entry.name.startswith("."):
                continue
            st = entry.stat()
            if entry.name == AUDIT_FILE:  # rewritten at every publication: stamped with the rows it holds
                seen = _fingerprint_stamp(st, snap["audit_fingerprints"].get(vehicle.name))
            else:  # a version record: written once
                seen = stamp(st.st_size, st.st_mtime_ns)
            rel = f"versions/{vehicle.name}/{entry.name}"
            records[rel] = _read_unless_unchanged(entry.path, rel, seen, before, verified)
    read = sum(1 for value in (*published.values(), *records.values()) if value is not UNCHANGED)
    report.checked["files read"] = report.checked.get("files read", 0) + read
    return published, records, _read_json(home / "auth" / "tokens.json")


def _postgres_snapshot(catalog, home: Path, report: CheckReport, listed: dict, before: Verified,
                       verified: Verified):
    """What a PostgreSQL catalog holds (one REPEATABLE READ snapshot) and the files beside it."""
    if not catalog.exists():
        report.add("catalog_missing", catalog.describe(), "the database holds no magcal catalog; run `magcal store "
                   "repair` to rebuild its rows from the files (or check MAGCAL_CATALOG_URL)")
        return None, {}, {}, None
    with catalog.shared() as con:
        refuse_newer_schema(pg_schema_version(con), pg_migrations())  # as every other command does
        snap = _snapshot(con, "postgres")
        published, records, tokens = _read_files(home, snap, before, verified, report)
        _fetch_rows(con, snap, listed, before, published, records)
    return snap, published, records, tokens


def _duckdb_snapshot(catalog: Catalog, home: Path, report: CheckReport, listed: dict, before: Verified,
                     verified: Verified):
    """What the DuckDB catalog file holds (under its shared lock) and the files beside it."""
    snap = published = records = tokens = None
    with catalog._flock(fcntl.LOCK_SH):
        state, why = _catalog_state(catalog)
        if state == "missing":
            report.add("catalog_missing", CATALOG_FILE, "there is no catalog; run `magcal store repair` to rebuild "
                       "it from the files")
        elif state == "damaged":
            report.add("catalog_damaged", CATALOG_FILE, f"DuckDB cannot read it ({why}); run `magcal store repair`")
        else:
            con = duckdb.connect(str(catalog.path), read_only=True, config=CONFIG)
            try:
                refuse_newer_schema(schema_version(con), migrations())  # as every other command does
                snap = _snapshot(con, "duckdb")
                published, records, tokens = _read_files(home, snap, before, verified, report)
                _fetch_rows(con, snap, listed, before, published, records)
            except duckdb.Error as e:  # opens, but its tables cannot be read whole: truncated
                report.add("catalog_damaged", CATALOG_FILE, f"DuckDB cannot read it ({str(e).splitlines()[0]}); run "
                           "`magcal store repair`")
                snap = None
            finally:
                con.close()
    return snap, published, records, tokens


def _check_documents(snap: dict, published: dict, records: dict, tokens, report: CheckReport,
                     verified: Verified) -> None:
    """Published documents, version records, audit files and token snapshot against the catalog."""
    for (vehicle_id, sensor_id), (version, _) in sorted(snap["published"].items()):
        rel = _published_rel(vehicle_id, sensor_id)
        found = published.pop((vehicle_id, sensor_id), None)
        if found is UNCHANGED:
            continue
        if found is None:
            report.add("published_missing", rel, f"version {version} is published but its document file "
                       "is missing (opening the store rewrites it)")
        elif found != snap["served"][(vehicle_id, sensor_id)]:
            got = found.get("version") if isinstance(found, dict) else "unreadable"
            report.add("published_mismatch", rel, f"holds version {got}, not version {version} as the "
                       "catalog has it published")
            verified.records.pop(rel, None)
    for vehicle_id, sensor_id in sorted(published):
        report.add("published_without_version", _published_rel(vehicle_id, sensor_id),
                   "the catalog has no published version of this vehicle" + ("" if sensor_id == DEFAULT_SENSOR
                                                                            else f" and sensor {sensor_id}"))
        verified.records.pop(_published_rel(vehicle_id, sensor_id), None)
    for rel, (vehicle_id, version) in snap["version_records"].items():
        found = records.pop(rel, None)
        if found is UNCHANGED:
            continue
        want = version_record(snap["versions"][(vehicle_id, version)])
        if found is None:
            report.add("version_record_missing", rel, "no record of this version (opening the store writes it)")
        elif not isinstance(found, dict) or {k: v for k, v in found.items() if k != "status_when_written"} != \
                {k: v for k, v in want.items() if k != "status_when_written"}:
            report.add("version_record_mismatch", rel, "the record differs from the catalog's version")
            verified.records.pop(rel, None)
    for vehicle_id, (n_entries, _) in sorted(snap["audit_fingerprints"].items()):
        rel = _audit_rel(vehicle_id)
        found = records.pop(rel, None)
        if found is UNCHANGED:
            continue
        if not isinstance(found, dict) or found.get("entries") != snap["audit"].get(vehicle_id):
            report.add("audit_record_mismatch", rel, f"does not hold the catalog's {n_entries} audit entries")
            verified.records.pop(rel, None)
    for rel in sorted(records):
        report.add("version_record_without_row", rel, "the catalog has no such version")
        verified.records.pop(rel, None)
    if isinstance(tokens, dict) and (tokens.get("tokens") or {}) != snap["tokens"] or tokens is None and snap["tokens"]:
        report.add("token_snapshot_mismatch", "auth/tokens.json", f"does not hold the catalog's "
                   f"{len(snap['tokens'])} active tokens (opening the store rewrites it)")
    report.checked.update({"trial rows": sum(n for n, _ in snap["trial_fingerprints"].values()), "versions": len(snap["version_records"]),
                           "audit entries": sum(n for n, _ in snap["audit_fingerprints"].values()),
                           "active tokens": len(snap["tokens"])})


def _catalogued_since(catalog, data_path: str) -> bool:
    """True when the catalog has a row for ``data_path`` now (committed after the snapshot)."""
    with catalog.shared() as con:
        return con.execute("SELECT count(*) FROM trials WHERE data_path = ?", [data_path]).fetchone()[0] > 0


def _check_trial_files(files: TrialFiles, catalog, listed: dict[str, dict], snap: dict | None,
                       report: CheckReport, before: Verified, verified: Verified) -> None:
    """Every trial file listed (by vehicle folder: data path → (size, mtime_ns), None: its
    folder has no file) against its catalog row: there, readable, its SHA-256 and footer facts
    the row's. A settled folder is not compared file by file; in the others, a file whose stamp
    is the one a check found in agreement is not read."""
    settled = snap["folders_settled"] if snap is not None else {}
    rows_by_folder: dict[str, dict] = {}
    for row in snap["trials"] if snap is not None else []:
        rows_by_folder.setdefault(row["folder"], {})[row["data_path"]] = row
    report.checked["trial files"] = sum(len(f) for f in listed.values())
    verified.folders.update(settled)  # their trial stamps stay as they are
    read = 0
    for folder in sorted((listed.keys() | rows_by_folder.keys()) - settled.keys()):
        in_folder = listed.get(folder, {})
        findings_before = len(report.findings)
        agreed, read_here, whole = _check_trial_folder(files, catalog, in_folder, rows_by_folder.get(folder, {}),
                                                       snap, report, before.trial_stamps(folder))
        read += read_here
        verified.trials[folder] = agreed
        fingerprint = snap["trial_fingerprints"].get(folder) if snap is not None else None
        if whole and fingerprint is not None and len(report.findings) == findings_before:
            verified.folders[folder] = folder_stamp(in_folder, fingerprint[1])
    report.checked["files read"] = report.checked.get("files read", 0) + read


def _check_trial_folder(files: TrialFiles, catalog, listed: dict, rows: dict, snap: dict | None,
                        report: CheckReport, remembered: dict[str, str]) -> tuple[dict[str, str], int, bool]:
    """One vehicle folder's trial files against its rows: (the stamps of the files found in
    agreement, how many files were read, whether every file was compared — False when a live
    ingest's folder was left for later)."""
    agreed: dict[str, str] = {}
    read, whole = 0, True
    rows = dict(rows)
    for data_path in sorted(listed):
        row = rows.pop(data_path, None)
        stat = listed[data_path]
        if row is None and files.in_flight(data_path):
            whole = False
            continue  # a live ingest's folder: not data yet
        if stat is None:
            if row is not None:
                rows[data_path] = row  # reported below as a row without its file
            else:
                report.add("trial_file_missing", data_path, f"a trial folder without {DATA_FILE} and without a row")
            continue
        seen = stamp(stat[0], stat[1], row["file_sha256"]) if row is not None and row["file_sha256"] else None
        if seen is not None and remembered.get(data_path) == seen:
            agreed[data_path] = seen
            continue
        read += 1
        file_rel = _file_rel(files, data_path)
        try:
            with files.open_input(data_path) as f:
                facts = read_trial_file_facts(f)
        except Exception as e:  # noqa: BLE001 — any reader error means the same: the file is damaged
            report.add("trial_file_unreadable", file_rel, f"cannot be read as Parquet ({e}); restore it "
                       "from a backup")
            continue
        if snap is None:
            if facts is None:
                report.add("trial_file_without_facts", file_rel, "written before trial files carried "
                           "their catalog facts: repair recovers only what the path and the data tell")
            continue
        if row is None:
            if _catalogued_since(catalog, data_path):  # committed while this check read
                whole = False
            else:
                report.add("trial_file_without_row", file_rel, "the catalog has no row for this trial "
                           "file (`magcal store repair` adds it from the file)")
            continue
        agrees = True
        if row.get("file_sha256") is not None and files.sha256(data_path) != row["file_sha256"]:
            report.add("trial_hash_mismatch", file_rel, "its SHA-256 is not the one recorded at ingest: "
                       "the file changed or is damaged; restore it from a backup")
            agrees = False
        if facts is not None:
            differ = [k for k in ("trial_id", "vehicle_id", "kind", "content_sha256", "n_rows")
                      if facts.get(k) != row.get(k)]
            if differ:
                report.add("trial_facts_mismatch", file_rel,
                           f"the file's footer and the catalog row differ in {', '.join(differ)}")
                agrees = False
        if agrees and seen is not None:
            agreed[data_path] = seen
    for data_path, row in sorted(rows.items()):
        if files.exists(data_path):  # committed while this check listed the folders: in flight
            whole = False
            continue
        report.add("trial_row_without_file", _file_rel(files, data_path), f"trial {row['trial_id']} of "
                   f"{row['vehicle_id']} is catalogued but its file is missing; restore it from a backup")
    return agreed, read, whole


# --------------------------------------------------------------------------------------------
# Repair


#: Beside the catalog: the disagreements the last repair could not mend (issue 25 item 7). A
#: repair that finds exactly these again rebuilds nothing and parks no other copy of the catalog:
#: one parked copy per damage, not one per run.
UNMENDED_FILE = CATALOG_FILE + ".unmended.json"


def findings_fingerprint(report: CheckReport) -> str:
    """One damage's identity: the SHA-256 of its disagreements' lines, sorted."""
    return hashlib.sha256("\n".join(sorted(f.line() for f in report.findings)).encode()).hexdigest()


@dataclass
class RepairReport:
    home: str
    catalog_was: str                     # 'missing', 'damaged', 'readable'
    moved_aside: str | None = None       # where the old catalog went
    restored: dict[str, int] = field(default_factory=dict)
    could_not: list[str] = field(default_factory=list)
    repaired: bool = True
    unmended: list[str] = field(default_factory=list)  # disagreements left after the repair (check's lines)

    def to_dict(self) -> dict:
        return dict(vars(self))

    def lines(self) -> list[str]:
        if not self.repaired and self.unmended:
            return [f"nothing repaired: the catalog of {self.home} disagrees with its files exactly as after the "
                    "last repair, which could not mend it (rebuilding again would not; the catalog it replaced is "
                    f"kept at {self.moved_aside or '-'}):"] + [f"  {line}" for line in self.unmended]
        if not self.repaired:
            return [f"nothing to repair: the catalog of {self.home} agrees with its files"]
        out = [f"catalog of {self.home} was {self.catalog_was}; rebuilt"
               + (f" (the old one is kept at {self.moved_aside})" if self.moved_aside else "")]
        out += [f"  {n} {what}" for what, n in self.restored.items()]
        out += [f"could not: {line}" for line in self.could_not]
        out += [f"still disagrees: {line}" for line in self.unmended]
        return out


def _utc(micros: int) -> _dt.datetime:
    return _dt.datetime(1970, 1, 1) + _dt.timedelta(microseconds=int(micros))


def _parse_time(text: str | None) -> _dt.datetime | None:
    if not text:
        return None
    return _dt.datetime.fromisoformat(text.replace("Z", "+00:00")).astimezone(_dt.timezone.utc).replace(tzinfo=None)


def _record_time(record: dict, name: str) -> _dt.datetime | None:
    """``name`` of a record: exact from ``<name>_us`` when there, else from the ISO text."""
    if isinstance(record.get(f"{name}_us"), int):
        return _utc(record[f"{name}_us"])
    return _parse_time(record.get(name))


def _mtime(path: Path) -> _dt.datetime:
    return _dt.datetime.fromtimestamp(path.stat().st_mtime, _dt.timezone.utc).replace(tzinfo=None)


def _file_mtime(files: TrialFiles, data_path: str) -> _dt.datetime:
    mtime = files.fs.get_file_info(files.key(data_path)).mtime  # aware UTC, or None on some object stores
    return utc_naive(mtime) if mtime is not None else _dt.datetime.now(_dt.timezone.utc).replace(tzinfo=None)


def utc_naive(moment: _dt.datetime) -> _dt.datetime:
    return moment.astimezone(_dt.timezone.utc).replace(tzinfo=None) if moment.tzinfo else moment


def repair_store(home=None) -> RepairReport:
    """Rebuild the catalog of the store at ``home`` from the files (and whatever the old catalog
    still holds), move the old one aside and put the new one in place; see the module docstring.
    Does nothing when the catalog is readable and :func:`check_store` finds no disagreement."""
    home = resolve_home(home)
    if not home.is_dir():
        raise StoreError(f"there is no store at {home}: check --home or MAGCAL_HOME")
    if open_catalog(home).dialect == "postgres":
        return _repair_postgres(home, open_catalog(home))
    catalog = Catalog(home)
    with catalog._flock(fcntl.LOCK_SH):
        state, _ = _catalog_state(catalog)
    if state == "readable":
        check = check_store(home, full=True)
        if check.ok:
            return RepairReport(str(home), state, repaired=False)
        last = _read_json(home / UNMENDED_FILE)
        if isinstance(last, dict) and last.get("fingerprint") == findings_fingerprint(check):
            return RepairReport(str(home), state, moved_aside=last.get("moved_aside"), repaired=False,
                                unmended=[f.line() for f in check.findings])
    report = RepairReport(str(home), state)
    (home / "tmp").mkdir(exist_ok=True)
    new_path = home / "tmp" / temp_name("repair")  # same file system as the catalog: the swap is a rename
    with catalog._flock(fcntl.LOCK_EX):  # no other process reaches the catalog meanwhile
        for leftover in (home / "tmp").glob("repair-*"):  # of a repair killed before its swap
            if left_by_dead_writer(leftover.with_name(leftover.name.removesuffix(".wal"))):
                leftover.unlink(missing_ok=True)
        state, why = _catalog_state(catalog)
        salvaged = _read_old_tables(catalog.path, report) if state == "readable" else {}
        if state == "readable" and len(salvaged) < len(SALVAGED_TABLES):
            state = "damaged"
        report.catalog_was = state
        only_there = ("calibration runs (steps, back-stepping passes, gates), drift checks, revoked tokens and "
                      "token labels live only in the catalog")
        if state == "missing":
            report.could_not.append(f"{only_there}, which is missing: they are not recovered")
        elif not salvaged:
            report.could_not.append(f"{only_there}, which DuckDB cannot read ({why}): they are not recovered")
        elif state == "damaged":
            lost = ", ".join(t for t in SALVAGED_TABLES if t not in salvaged)
            report.could_not.append(f"{only_there}: recovered from its readable tables only; unreadable: {lost}")
        try:
            con = duckdb.connect(str(new_path), config=CONFIG)
            try:
                migrate(con)
                with transaction(con, analytics=False):  # the copy is published by Store.open below
                    _salvage(con, salvaged, report)
                    _restore_trials(con, home, report)
                    _restore_versions(con, home, report)
                    _restore_tokens(con, home, report)
                    _restore_vehicles(con)
                con.execute("CHECKPOINT")
            finally:
                con.close()
            fsync_path(new_path)
            _faults.hook("repair_before_swap", home)
            if state != "missing":
                stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
                aside = home / f"{CATALOG_FILE}.{state}-{stamp}"
                os.rename(catalog.path, aside)
                wal = catalog.path.with_name(CATALOG_FILE + ".wal")
                if wal.exists():
                    os.rename(wal, aside.with_name(aside.name + ".wal"))
                report.moved_aside = aside.name
            os.rename(new_path, catalog.path)
            fsync_path(home)
            analytics_path(home).unlink(missing_ok=True)  # the old catalog's copy: Store.open below publishes anew
        finally:
            new_path.unlink(missing_ok=True)
            new_path.with_name(new_path.name + ".wal").unlink(missing_ok=True)
    try:
        Store.open(home)  # writes the version records, audit files, published documents and snapshot anew
    except CatalogMissingError:  # nothing could be catalogued from the files that are there
        report.could_not.append("no trial, version or token could be recovered from the files: the store is "
                                "not usable; restore it from a backup")
        return report
    _note_unmended(home, check_store(home, full=True), report)
    return report


def _note_unmended(home: Path, after: CheckReport, report: RepairReport) -> None:
    """Record what the repair left disagreeing (:data:`UNMENDED_FILE`), or that it left nothing."""
    path = home / UNMENDED_FILE
    if after.ok:
        path.unlink(missing_ok=True)
        return
    report.unmended = [f.line() for f in after.findings]
    atomic_write_bytes(path, json.dumps({"fingerprint": findings_fingerprint(after), "moved_aside": report.moved_aside,
                                         "disagreements": report.unmended}, indent=1).encode())


def _repair_postgres(home: Path, catalog) -> RepairReport:
    """Add to a PostgreSQL catalog the rows its files hold and it lacks — trials from their
    footers, versions and audit from their records, active tokens from the snapshot — in one
    transaction under the writers' lock (all or nothing; no row is deleted, the database is never
    dropped or replaced). A damaged database is its DBA's to restore (pg_dump / point-in-time
    recovery): repair mends the catalog's agreement with the files, not PostgreSQL itself."""
    exists = catalog.exists()
    if exists and check_store(home, full=True).ok:
        return RepairReport(str(home), "readable", repaired=False)
    report = RepairReport(str(home), "readable" if exists else "missing")
    if not exists:
        report.could_not.append("calibration runs (steps, back-stepping passes, gates), drift checks, revoked tokens "
                                "and token labels live only in the catalog, which holds none: they are not recovered "
                                "(restore the database from its backup if it had them)")
    with catalog.exclusive() as con:
        migrate_catalog(catalog, con)
        with transaction(con):
            _restore_trials(con, home, report)
            _restore_versions(con, home, report)
            _restore_tokens(con, home, report)
            _restore_vehicles(con)
            _faults.hook("repair_before_swap", home)
    Store.open(home)  # writes the version records, audit files, published documents and snapshot anew
    return report


def _read_old_tables(old_path: Path, report: RepairReport) -> dict:
    """Every table of the old catalog that can be read whole, as Arrow tables (a truncated file may
    open and still fail on some tables; each is tried on its own)."""
    out = {}
    try:
        con = duckdb.connect(str(old_path), read_only=True, config=CONFIG)
    except duckdb.Error:
        return out
    try:
        for table in SALVAGED_TABLES:
            try:
                order = f" ORDER BY {_SEQUENCED[table]}" if table in _SEQUENCED else ""
                out[table] = con.sql(f"SELECT * FROM {table}{order}").to_arrow_table()
            except duckdb.Error:
                continue
    finally:
        con.close()
    return out


def _salvage(con, salvaged: dict, report: RepairReport) -> None:
    """Insert the old catalog's rows (by column name: its schema may be older than this one)."""
    for table, data in salvaged.items():
        new_cols = [r[0] for r in con.execute(
            "SELECT column_name FROM information_schema.columns WHERE table_schema = 'main' AND table_name = ? "
            "ORDER BY ordinal_position", [table]).fetchall()]
        cols = [c for c in new_cols if c in data.schema.names and c != _SEQUENCED.get(table)]
        names = ", ".join(f'"{c}"' for c in cols)
        con.register("old_rows", data)
        try:
            con.execute(f"INSERT INTO main.{table} ({names}) SELECT {names} FROM old_rows")
        finally:
            con.unregister("old_rows")
        report.restored[f"{table} rows from the old catalog"] = data.num_rows
    if "coefficient_versions" in salvaged and "sensor_id" not in salvaged["coefficient_versions"].schema.names:
        # An old catalog from before migration 012: each version's sensor is its document's.
        con.execute("UPDATE coefficient_versions SET sensor_id = coalesce(nullif(json_extract_string(document, "
                    "'$.sensor_id'), ''), 'default')")
        con.execute("UPDATE audit_log SET sensor_id = v.sensor_id FROM coefficient_versions v "
                    "WHERE v.vehicle_id = audit_log.vehicle_id AND v.version = audit_log.version")


def _restore_trials(con, home: Path, report: RepairReport) -> None:
    files = TrialFiles(home)
    known = {r[0] for r in con.execute("SELECT data_path FROM trials").fetchall()}
    known_ids = {r[0] for r in con.execute("SELECT trial_id FROM trials").fetchall()}
    added = partial = 0
    for data_path in files.list_data_paths():
        rel = data_path
        file_rel = _file_rel(files, data_path)
        if rel in known or not files.exists(data_path):
            continue
        folder = files.folder_key(data_path)
        vehicle_id = folder.split("/")[0].partition("=")[2]
        trial_id = folder.split("/")[-1].partition("=")[2]
        if not VEHICLE_ID_PATTERN.fullmatch(vehicle_id) or not TRIAL_ID_PATTERN.fullmatch(trial_id):
            report.could_not.append(f"{rel}: not a folder name the store writes; left as it is")
            continue
        if trial_id in known_ids:  # an object store's second copy (a writer killed before its commit)
            report.could_not.append(f"{file_rel}: trial {trial_id} is already catalogued with another file; "
                                    "this copy is not catalogued (you may delete it)")
            continue
        try:
            with files.open_input(data_path) as f:
                facts = read_trial_file_facts(f)
            file_sha256 = files.sha256(data_path)
            row = _row_from_facts(facts, rel, file_sha256) if facts else _row_from_data(files, data_path, vehicle_id,
                                                                                     trial_id, file_sha256)
        except Exception as e:  # noqa: BLE001 — an unreadable file is reported, not catalogued
            report.could_not.append(f"{file_rel}: cannot be read ({e}); not catalogued — restore it from a "
                                    "backup")
            continue
        if row["trial_id"] != trial_id or row["vehicle_id"] != vehicle_id:
            report.could_not.append(f"{rel}: its footer names trial {row['trial_id']} of {row['vehicle_id']}, not "
                                    "the folder's; not catalogued (move it back where it belongs)")
            continue
        if facts is None:
            partial += 1
            report.could_not.append(f"{rel}: written before trial files carried their facts: kind, units, source name, "
                                    "ingest time and source hash are unknown (recorded as kind 'mission', "
                                    f"units '{DEFAULT_UNITS}'); correct them if you know them")
        con.execute(f"INSERT INTO trials ({', '.join(row)}) VALUES ({', '.join('?' for _ in row)})",
                    list(row.values()))
        known_ids.add(trial_id)
        added += 1
    report.restored["trials from their files"] = added
    if partial:
        report.restored["of them from the path and data only"] = partial


def _row_from_facts(facts: dict, rel: str, file_sha256: str) -> dict:
    return {"trial_id": facts["trial_id"], "vehicle_id": facts["vehicle_id"], "kind": facts["kind"],
            "start_time": _utc(facts["start_us"]), "end_time": _utc(facts["end_us"]), "n_rows": int(facts["n_rows"]),
            "site_lat_deg": facts.get("site_lat_deg"), "site_lon_deg": facts.get("site_lon_deg"),
            "units": facts["units"], "content_sha256": facts["content_sha256"], "source_name": facts["source_name"],
            "ingested_at": _utc(facts["ingested_at_us"]) if "ingested_at_us" in facts
            else _parse_time(facts.get("ingested_at")), "data_path": rel,
            "columns_present": list(facts.get("columns_present") or []),
            "metadata": json.dumps(facts.get("metadata") or {}, sort_keys=True), "file_sha256": file_sha256}


def _row_from_data(files: TrialFiles, data_path: str, vehicle_id: str, trial_id: str, file_sha256: str) -> dict:
    rel = data_path
    table = files.read_table(data_path)
    times = table.column("time").cast("int64")
    present = [n for n in table.schema.names if table.column(n).null_count < table.num_rows]

    def mean(name):
        if name not in table.schema.names:
            return None
        value = pc.mean(table.column(name)).as_py()
        return None if value is None else float(value)

    return {"trial_id": trial_id, "vehicle_id": vehicle_id, "kind": "mission",
            "start_time": _utc(pc.min(times).as_py()), "end_time": _utc(pc.max(times).as_py()),
            "n_rows": table.num_rows, "site_lat_deg": mean("lat_deg"), "site_lon_deg": mean("lon_deg"),
            "units": DEFAULT_UNITS, "content_sha256": file_sha256, "source_name": "unknown (restored by repair)",
            "ingested_at": _file_mtime(files, data_path), "data_path": rel, "columns_present": present,
            "metadata": json.dumps({"restored_by_repair": {"unknown": ["kind", "units", "source_name", "ingested_at",
                                                                      "content_sha256"]}}),
            "file_sha256": file_sha256}


def _restore_versions(con, home: Path, report: RepairReport) -> None:
    """Versions from their records (and a published document without one), audit from the audit
    files, statuses from the audit replayed and the published documents."""
    have = {(v, n) for v, n in con.execute("SELECT vehicle_id, version FROM coefficient_versions").fetchall()}
    audited = {r[0] for r in con.execute("SELECT DISTINCT vehicle_id FROM audit_log").fetchall()}
    touched: set[str] = set()
    n_versions = n_audit = 0
    for vehicle_dir in sorted(p for p in (home / "versions").glob("*") if p.is_dir()):
        vehicle_id = vehicle_dir.name
        if not VEHICLE_ID_PATTERN.fullmatch(vehicle_id):
            continue
        for path in sorted(vehicle_dir.glob("v*.json")):
            record = _read_json(path)
            if not isinstance(record, dict) or record.get("vehicle_id") != vehicle_id:
                report.could_not.append(f"{path.relative_to(home)}: not a readable version record; skipped")
                continue
            key = (vehicle_id, int(record["version"]))
            if key in have:
                continue
            created = _record_time(record, "created_at") or _mtime(path)
            written = record.get("status_when_written")
            status = ("superseded" if written in ("published", "superseded")
                      else "candidate" if written == "candidate" else "rejected")
            con.execute(f"INSERT INTO coefficient_versions ({_VERSION_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        [vehicle_id, key[1], status, json.dumps(record["document"], sort_keys=True),
                         record.get("run_id"), record.get("input_key"), json.dumps(record.get("reasons") or []),
                         created, created, document_sensor_id(record["document"])])
            have.add(key)
            touched.add(vehicle_id)
            n_versions += 1
        audit = _read_json(vehicle_dir / "audit.json")
        if vehicle_id not in audited and isinstance(audit, dict):
            for e in audit.get("entries") or []:
                con.execute("INSERT INTO audit_log (acted_at, actor, action, vehicle_id, version, previous_version, "
                            "reason, sensor_id, publication_seq) VALUES (?, ?, ?, ?, ?, ?, ?, coalesce((SELECT "
                            "sensor_id FROM coefficient_versions WHERE vehicle_id = ? AND version = ?), ?), ?)",
                            [_record_time(e, "acted_at"), e["actor"], e["action"], vehicle_id, e["version"],
                             e.get("previous_version"), e.get("reason"), vehicle_id, e["version"],
                             e.get("sensor_id") or DEFAULT_SENSOR, e.get("publication_seq")])
                n_audit += 1
            touched.add(vehicle_id)
    # A published document whose version has no record (a store made before records existed).
    for (vehicle_id, sensor_id), path in sorted(_published_files(home).items()):
        doc = _read_json(path)
        rel = path.relative_to(home).as_posix()
        if sensor_id == DEFAULT_SENSOR and isinstance(doc, dict):  # the layout before sensors: any sensor's
            sensor_id = document_sensor_id(doc)
        if not isinstance(doc, dict) or doc.get("vehicle_id") != vehicle_id or not isinstance(doc.get("version"), int) \
                or document_sensor_id(doc) != sensor_id:
            report.could_not.append(f"{rel}: not a readable published document; skipped")
            continue
        if (vehicle_id, doc["version"]) not in have:
            created = _parse_time(doc.get("created_at")) or _mtime(path)
            con.execute(f"INSERT INTO coefficient_versions ({_VERSION_COLUMNS}) "
                        "VALUES (?, ?, 'published', ?, ?, NULL, '[]', ?, ?, ?)",
                        [vehicle_id, doc["version"], json.dumps(doc, sort_keys=True), doc.get("run_id"), created,
                         created, sensor_id])
            have.add((vehicle_id, doc["version"]))
            touched.add(vehicle_id)
            n_versions += 1
            report.could_not.append(f"{vehicle_id} version {doc['version']}: restored from its published document "
                                    "only (no version record): its input key and reasons are unknown")
    for vehicle_id in sorted(touched):
        _settle_statuses(con, home, vehicle_id, report)
    report.restored["versions from their records and published documents"] = n_versions
    report.restored["audit entries from the audit files"] = n_audit


def _settle_statuses(con, home: Path, vehicle_id: str, report: RepairReport) -> None:
    """Per sensor of the vehicle, exactly one published version for a sensor that had one: its
    published document's version (what vehicles were served), else the last audited one; every
    other once-published version superseded; status_changed_at from the audit."""
    sensors = [r[0] for r in con.execute("SELECT DISTINCT sensor_id FROM coefficient_versions WHERE vehicle_id = ? "
                                         "ORDER BY sensor_id", [vehicle_id]).fetchall()]
    for sensor_id in sensors:
        _settle_sensor_statuses(con, home, vehicle_id, sensor_id, report)


def _settle_sensor_statuses(con, home: Path, vehicle_id: str, sensor_id: str, report: RepairReport) -> None:
    audit = con.execute("SELECT version, previous_version, acted_at FROM audit_log WHERE vehicle_id = ? "
                        "AND sensor_id = ? ORDER BY id", [vehicle_id, sensor_id]).fetchall()
    doc = _read_json(home / _published_rel(vehicle_id, sensor_id))
    if doc is None and sensor_id != DEFAULT_SENSOR:  # a store made before sensors kept it at <vehicle>.json
        old = _read_json(home / _published_rel(vehicle_id, DEFAULT_SENSOR))
        doc = old if isinstance(old, dict) and document_sensor_id(old) == sensor_id else None
    if isinstance(doc, dict) and document_sensor_id(doc) != sensor_id:  # another sensor's, in the old layout
        doc = None
    current = doc.get("version") if isinstance(doc, dict) else None
    who = vehicle_id if sensor_id == DEFAULT_SENSOR else f"{vehicle_id} sensor {sensor_id}"
    if current is None and audit:
        current = audit[-1][0]
    elif audit and audit[-1][0] != current:
        report.could_not.append(f"{who}: the audit ends on version {audit[-1][0]} but the published document "
                                f"is version {current}; the published document is kept as the published version")
    ever = {a[0] for a in audit} | {a[1] for a in audit if a[1] is not None}
    for version, status, created in con.execute("SELECT version, status, created_at FROM coefficient_versions "
                                                "WHERE vehicle_id = ? AND sensor_id = ?",
                                                [vehicle_id, sensor_id]).fetchall():
        if version == current:
            new = "published"
        elif status in ("published", "superseded") or version in ever:
            new = "superseded"
        elif status == "candidate":  # awaiting an engineer's decision (issue 17): still awaiting it
            new = "candidate"
        else:
            new = "rejected"
        changed = max([a[2] for a in audit if version in (a[0], a[1])], default=created)
        con.execute("UPDATE coefficient_versions SET status = ?, status_changed_at = ? WHERE vehicle_id = ? "
                    "AND version = ?", [new, changed, vehicle_id, version])
        last = con.execute("SELECT publication_seq, acted_at FROM audit_log WHERE vehicle_id = ? AND version = ? "
                           "AND publication_seq IS NOT NULL ORDER BY publication_seq DESC LIMIT 1",
                           [vehicle_id, version]).fetchone()
        if last is not None:  # its latest publication, as the audit recorded it (issue 25)
            con.execute("UPDATE coefficient_versions SET publication_seq = ?, published_at = ? WHERE vehicle_id = ? "
                        "AND version = ?", [last[0], last[1], vehicle_id, version])
        if new == "published":
            _restore_publication(con, vehicle_id, version, doc if current == (doc or {}).get("version") else None,
                                 changed)


def _restore_publication(con, vehicle_id: str, version: int, doc: dict | None, changed) -> None:
    """The restored published version's publication (issue 25): never a lower sequence than the
    vehicles were served (its document's) or than the audit recorded, so vehicles take the next."""
    publication = (doc or {}).get("publication") if isinstance((doc or {}).get("publication"), dict) else {}
    served = publication.get("sequence") if isinstance(publication.get("sequence"), int) else 0
    audited, events = con.execute("SELECT coalesce(max(publication_seq), 0), count(*) FROM audit_log "
                                  "WHERE vehicle_id = ?", [vehicle_id]).fetchone()
    seq = max(served, int(audited), int(events), 1)
    have = con.execute("SELECT publication_seq FROM coefficient_versions WHERE vehicle_id = ? AND version = ?",
                       [vehicle_id, version]).fetchone()[0]
    if have == seq:  # set from the audit just before, with its exact time
        return
    # The audit's time is exact (µs); the document's is rounded to ms: it serves only without audit.
    at = changed if events else (_parse_time(publication.get("published_at")) or changed)
    con.execute("UPDATE coefficient_versions SET publication_seq = ?, published_at = ? WHERE vehicle_id = ? "
                "AND version = ?", [seq, at, vehicle_id, version])


def _restore_tokens(con, home: Path, report: RepairReport) -> None:
    path = home / "auth" / "tokens.json"
    snapshot = _read_json(path)
    if not isinstance(snapshot, dict):
        return
    have = {r[0] for r in con.execute("SELECT secret_sha256 FROM tokens").fetchall()}
    n = 0
    for digest, t in sorted((snapshot.get("tokens") or {}).items()):
        if digest in have:
            continue
        con.execute("INSERT INTO tokens (token_id, role, vehicle_id, secret_sha256, created_at, revoked_at, label, "
                    "sensor_id) VALUES (?, ?, ?, ?, ?, NULL, ?, ?)",
                    [t["token_id"], t["role"], t.get("vehicle_id"), digest, _mtime(path),
                     "restored by magcal store repair", t.get("sensor_id")])
        n += 1
    report.restored["active tokens from the token snapshot"] = n


def _restore_vehicles(con) -> None:
    con.execute("INSERT INTO vehicles SELECT vehicle_id, min(first_at) FROM ("
                "SELECT vehicle_id, ingested_at AS first_at FROM trials UNION ALL "
                "SELECT vehicle_id, created_at FROM coefficient_versions UNION ALL "
                "SELECT vehicle_id, created_at FROM calibration_runs) AS found GROUP BY vehicle_id ON CONFLICT DO NOTHING")


__all__ = ["Finding", "CheckReport", "RepairReport", "check_store", "repair_store", "SALVAGED_TABLES"]
