"""The DuckDB catalog file and the one way to reach it: short connections under a file lock.

DuckDB lets one process hold a database file open for writing, and while it does, other
processes cannot open it at all, not even read-only. The API server, the pipeline worker and
the CLI share one store, so no process keeps the catalog open: every access opens a connection,
does its work and closes it, under an ``fcntl.flock`` on ``<home>/catalog.lock``:

- writes take the lock exclusively and a read-write connection, inside one transaction;
- reads take it shared and a ``read_only=True`` connection, so readers run side by side.

``flock`` waits, so a caller never sees DuckDB's "Could not set lock" error; opening is also
retried on ``duckdb.IOException`` for a few seconds in case a program that does not take the
lock (a DuckDB CLI left open on the file) holds it, and then fails with a hint.
A connection costs ~25 ms to open; the lock serialises writers, which are short.

Commits are followed in one place: :func:`transaction` notes a commit on its connection and,
when a read-write connection closes (still under the exclusive lock, after a session's last
access too), ``Catalog.after_commit`` runs once — the store publishes its analytics copy there
(storage/analytics.py, issue 29); a token's or a lease's commit (``analytics=False``) is not noted.

Schema migrations are numbered SQL files in ``storage/migrations``; :func:`migrate` applies the
ones a file has not seen, each in its own transaction, and records them in ``schema_version``.
Larger queries are SQL files in ``storage/queries`` loaded by :func:`load_sql`.
"""

from __future__ import annotations

import fcntl
import os
import re
import threading
import time
from contextlib import contextmanager
from datetime import datetime, timezone
from functools import lru_cache
from importlib import resources
from pathlib import Path

import duckdb

from storage.errors import CatalogDamagedError, CatalogNewerError, ConflictError, StoreError

CATALOG_FILE = "catalog.duckdb"
LOCK_FILE = "catalog.lock"
CONNECT_RETRIES = 8
CONFIG = {"autoinstall_known_extensions": False}


@lru_cache(maxsize=None)
def load_sql(name: str) -> str:
    """The text of ``storage/queries/<name>.sql``."""
    return resources.files("storage").joinpath("queries", f"{name}.sql").read_text()


def migrations() -> list[tuple[int, str, str]]:
    """(number, name, sql) of every migration file, in order."""
    found = []
    for entry in resources.files("storage").joinpath("migrations").iterdir():
        m = re.fullmatch(r"(\d{3})_(\w+)\.sql", entry.name)
        if m:
            found.append((int(m.group(1)), m.group(2), entry.read_text()))
    return sorted(found)


def quote_identifier(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


class Catalog:
    """Access to ``<home>/catalog.duckdb``; see the module docstring for the locking rules."""

    dialect = "duckdb"

    def __init__(self, home: Path):
        self.home = home
        self.path = home / CATALOG_FILE
        self.lock_path = home / LOCK_FILE
        #: Called with the read-write connection, still under the exclusive lock, when it closes
        #: after a commit that changed what readers see (:func:`transaction`): the store publishes
        #: its analytics copy there (storage.analytics). None: nothing to do.
        self.after_commit = None

    def describe(self) -> str:
        """Where the catalog is, for messages."""
        return str(self.path)

    def exists(self) -> bool:
        return self.path.exists()

    @contextmanager
    def analytics(self, query: str = ""):
        """A connection for ad-hoc SQL over the catalog (here: the read-only one of :meth:`shared`)."""
        with self.shared() as con:
            yield con

    @contextmanager
    def _flock(self, mode: int):
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, mode)
            yield
        finally:
            os.close(fd)  # closing the descriptor releases the lock (also when the process dies)

    def _connect(self, read_only: bool) -> duckdb.DuckDBPyConnection:
        delay = 0.02
        for attempt in range(CONNECT_RETRIES):
            try:
                return duckdb.connect(str(self.path), read_only=read_only, config=CONFIG)
            except duckdb.Error as e:
                # Waiting does not mend a file: say what is wrong at once. Only a lock held by
                # another process is an IOException worth retrying; a corrupt page is a plain
                # duckdb.Error (issue 25 item 7), and no other error comes from opening a file.
                if is_damage(e) or not isinstance(e, duckdb.IOException):
                    raise damaged_catalog_error(self.path, e) from e
                last = e
                time.sleep(delay)
                delay = min(delay * 2, 1.0)
        raise StoreError(
            f"catalog {self.path} cannot be opened: {str(last).splitlines()[0]} — another program (a DuckDB "
            "CLI or notebook?) holds the file open; close it, and query the analytics copy instead (`magcal sql`, "
            "analytics.duckdb beside the catalog: it never blocks the store)"
        ) from last

    @contextmanager
    def exclusive(self):
        """A read-write connection while holding the exclusive lock (commit yourself, see
        :func:`transaction`); files written after the commit are still under the lock."""
        with self._locked_connection(fcntl.LOCK_EX, read_only=False) as con:
            yield con

    @contextmanager
    def shared(self):
        """A read-only connection while holding the shared lock."""
        with self._locked_connection(fcntl.LOCK_SH, read_only=True) as con:
            yield con

    @contextmanager
    def session(self):
        """One read-write connection, under the exclusive lock, for every access this thread
        makes to this catalog file until the block ends, through any Catalog object of the file
        (nested sessions are the outer one's). A task that reads and writes the catalog a dozen
        times then pays one connection (~25 ms, and a checkpoint on close) instead of a dozen.
        Other processes and threads wait for the lock as for any writer: keep the block to one
        short piece of work (one task of a flow), never around a wait for something else."""
        key = self._session_key()
        if key in _SESSIONS:
            yield
            return
        with self._locked_connection(fcntl.LOCK_EX, read_only=False) as con:
            _SESSIONS[key] = con
            try:
                yield
            finally:
                del _SESSIONS[key]

    def _session_key(self) -> tuple[str, int]:
        return str(self.path), threading.get_ident()

    @contextmanager
    def _locked_connection(self, lock: int, *, read_only: bool):
        in_session = _SESSIONS.get(self._session_key())
        if in_session is not None:  # the session's connection, already under the exclusive lock
            with _driver_errors(self.path):
                yield in_session
            return
        with self._flock(lock):
            con = self._connect(read_only=read_only)
            try:
                with _driver_errors(self.path):
                    yield con
            finally:
                try:
                    if id(con) in _CHANGED and self.after_commit is not None:
                        self.after_commit(con)  # the one place commits are followed (issue 29)
                finally:
                    _CHANGED.discard(id(con))
                    con.close()

    @contextmanager
    def shared_lock(self):
        """The shared lock alone (to copy the file, for example); in a session, its exclusive one."""
        if self._session_key() in _SESSIONS:
            yield
            return
        with self._flock(fcntl.LOCK_SH):
            yield


#: The open sessions (:meth:`Catalog.session`): (catalog file, thread) → the read-write
#: connection every access of that thread to that file uses meanwhile. Keyed by file, not by
#: Catalog object: a second object's own lock would wait for this one's for ever.
_SESSIONS: dict[tuple[str, int], duckdb.DuckDBPyConnection] = {}


#: The open DuckDB connections (by id) that committed a change readers must see since they opened.
_CHANGED: set[int] = set()


def note_change(con) -> None:
    """Record that ``con`` committed a change the analytics copy must show (see :func:`transaction`)."""
    if isinstance(con, duckdb.DuckDBPyConnection):
        _CHANGED.add(id(con))


@contextmanager
def transaction(con: duckdb.DuckDBPyConnection, *, analytics: bool = True):
    """One transaction on ``con``: committed when the block ends, rolled back when it raises.
    ``analytics=False`` for a commit the analytics copy does not show (a token, a run's lease):
    it publishes no new copy."""
    con.execute("BEGIN TRANSACTION")
    try:
        yield con
    except BaseException:
        try:
            con.execute("ROLLBACK")
        except duckdb.Error:
            pass
        raise
    con.execute("COMMIT")
    if analytics:
        note_change(con)


@contextmanager
def _driver_errors(path: Path):
    try:
        yield
    except StoreError:
        raise
    except duckdb.ConstraintException as e:
        raise ConflictError(f"the catalog refused the change: {str(e).splitlines()[0]}") from e
    except duckdb.Error as e:
        if is_damage(e):
            raise damaged_catalog_error(path, e) from e
        raise StoreError(f"catalog {path}: {type(e).__name__}: {str(e).splitlines()[0]} — if the file is "
                         "damaged, run `magcal store repair`; trial data in trials/ is untouched") from e


#: Phrases of DuckDB errors that mean the file itself is unreadable, not that someone holds it.
_DAMAGE_PHRASES = ("not a valid DuckDB database file", "Could not read enough bytes", "checksum",
                   "Corrupt", "corrupt", "INTERNAL Error", "database file size")


def is_damage(error: BaseException) -> bool:
    """True when a DuckDB error says the catalog file is damaged (0 bytes, bad header, truncated)."""
    text = str(error)
    return "Could not set lock" not in text and any(p in text for p in _DAMAGE_PHRASES)


def damaged_catalog_error(path: Path, error: BaseException) -> CatalogDamagedError:
    first = str(error).splitlines()[0] if str(error) else type(error).__name__
    return CatalogDamagedError(
        f"catalog {path} is damaged ({first}): run `magcal store repair --home {path.parent}` to move it aside "
        "and rebuild it from the trial files, version records and published documents (nothing is deleted)")


def schema_version(con) -> int:
    """The newest migration applied to the catalog (0 for a new file); works read-only."""
    exists = con.execute("SELECT count(*) FROM information_schema.tables WHERE table_name = 'schema_version'"
                         ).fetchone()[0]
    if not exists:
        return 0
    return con.execute("SELECT coalesce(max(version), 0) FROM schema_version").fetchone()[0]


def migrate(con, upto: int | None = None) -> list[int]:
    """Apply the migrations newer than the file's schema version (up to ``upto``); return them."""
    return apply_migrations(con, migrations(), schema_version, upto)


def refuse_newer_schema(current: int, available) -> None:
    """CatalogNewerError when schema version ``current`` is past every migration of ``available``
    (``(number, name, sql)``): a newer magcal wrote the catalog."""
    newest = max((n for n, _, _ in available), default=0)
    if current > newest:
        raise CatalogNewerError(f"the catalog has schema version {current}, newer than this magcal knows "
                                f"({newest}); upgrade magcal")


def apply_migrations(con, available, version_of, upto: int | None = None) -> list[int]:
    """Apply the numbered migrations of ``available`` (``(number, name, sql)``, in order) newer
    than ``version_of(con)``, each in its own transaction with its ``schema_version`` row; the
    one runner of both catalog backends. Refuses a catalog newer than this code."""
    con.execute("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER PRIMARY KEY, name VARCHAR NOT NULL, "
                "applied_at TIMESTAMP NOT NULL)")
    current = version_of(con)
    refuse_newer_schema(current, available)
    applied = []
    for number, name, sql in available:
        if number <= current or (upto is not None and number > upto):
            continue
        with transaction(con):
            con.execute(sql)
            con.execute("INSERT INTO schema_version VALUES (?, ?, ?)",
                        [number, name, datetime.now(timezone.utc).replace(tzinfo=None)])
        applied.append(number)
    return applied
