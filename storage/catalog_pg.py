"""The catalog in PostgreSQL (``MAGCAL_CATALOG_URL=postgresql://…``), for a fleet on several hosts.

Same seam as :class:`storage.catalog.Catalog` (see :mod:`storage.catalog_backend`): ``exclusive()``
yields a connection for writers, ``shared()`` one for readers, and :mod:`storage.store` runs the
same SQL text on both. The differences stay here:

- **Writers** hold a PostgreSQL advisory lock (``pg_advisory_lock``, keyed by the catalog's schema)
  for as long as ``exclusive()`` lasts — the database's own lock, held by the server for a
  session, released when the session ends (also when a process or its host dies: the server
  drops the connection). No file lock, so the hosts sharing the catalog need no ``flock``
  over a network file system. Each store write is still one database transaction; coefficient
  versions are numbered inside it and the ``(vehicle_id, version)`` primary key refuses a
  duplicate even if a writer bypassed the lock: versions stay gap-free across hosts.
- **Readers** take no lock: a ``REPEATABLE READ READ ONLY`` transaction gives them one consistent
  snapshot for all their statements (MVCC), so they never wait for writers and never block them.
- **SQL**: the store's queries use DuckDB's ``?`` and ``$name`` placeholders; :func:`translate`
  turns them into psycopg's (client-side binding, ``psycopg.ClientCursor``, so a ``? IS NULL``
  needs no declared type, as in DuckDB). The three DuckDB functions the store uses
  (``list_contains``, ``json_exists``) exist in the PostgreSQL catalog as SQL functions created
  by its migrations; JSON columns are ``TEXT`` holding the same JSON text.
- **Migrations** are ``storage/migrations/postgres/NNN_name.sql``, numbered in the same sequence as
  DuckDB's (``004`` creates what DuckDB's ``001``–``003`` do, ``005`` is PostgreSQL's alone, a later
  DuckDB ``NNN`` has a PostgreSQL ``NNN`` doing the same: ``010``, ``011``), applied by
  :func:`storage.pg_schema.migrate` under the writers' lock, each in its own transaction, recorded
  in ``schema_version``.
- **Analytics** stay in DuckDB: :meth:`PostgresCatalog.analytics` copies the catalog tables a
  query names into an in-memory DuckDB as Arrow tables (see storage/README.md).

This module is the one that imports the driver (psycopg, ~0.35 s): :func:`storage.catalog_backend.open_catalog`
imports it only for a PostgreSQL URL, so a DuckDB store's commands never load psycopg. What needs no
driver (the tables, the URL test, the migrations) is in :mod:`storage.pg_schema`.

May import: psycopg, psycopg_pool, duckdb, storage.errors, storage.catalog, storage.catalog_pool,
storage.pg_schema, storage.redact, the standard library.
"""

from __future__ import annotations

import re
import time
import zlib
from contextlib import contextmanager

import duckdb
import psycopg
import psycopg_pool
from psycopg.types.numeric import FloatLoader

from storage.catalog import CONFIG
from storage.catalog_pool import catalog_pool, pool_size_from_env, return_connection
from storage.errors import ConflictError, StoreError
from storage.pg_schema import CATALOG_TABLES, schema_version, table_as_arrow
from storage.redact import redact_driver_text, redacted_url

CONNECT_TIMEOUT_S = 10
CONNECT_RETRIES = 6


class CatalogUnreachableError(StoreError):
    """The PostgreSQL catalog named by MAGCAL_CATALOG_URL does not answer (or refuses the login)."""

    code = "catalog_unreachable"


_TOKEN = re.compile(r"""('(?:[^']|'')*')|("(?:[^"]|"")*")|(--[^\n]*)|(\?)|(\$[A-Za-z_]\w*)|(%)""")


def translate(sql: str, params) -> tuple[str, object]:
    """DuckDB's placeholders (``?``, ``$name``) as psycopg's (``%s``, ``%(name)s``); a literal
    ``%`` doubled. Quoted text and comments are left alone (no placeholder inside them)."""
    if params is None:
        return sql, None

    def sub(m: re.Match) -> str:
        if m.group(1) or m.group(2) or m.group(3):
            return m.group(0).replace("%", "%%")
        if m.group(4):
            return "%s"
        if m.group(5):
            return f"%({m.group(5)[1:]})s"
        return "%%"

    return _TOKEN.sub(sub, sql), params


class PgConnection:
    """The part of a DuckDB connection's interface :mod:`storage.store` uses, over psycopg."""

    dialect = "postgres"

    def __init__(self, raw):
        self.raw = raw

    def execute(self, sql: str, params=None):
        if sql.strip().upper() == "ROLLBACK":
            try:
                self.raw.execute("ROLLBACK")
            except Exception:  # a broken connection has nothing left to roll back
                pass
            return None
        query, bound = translate(sql, params)
        cur = self.raw.cursor()
        cur.execute(query, bound)
        return cur

    def close(self) -> None:
        self.raw.close()


def _numeric_as_float(conn) -> None:
    """PostgreSQL's NUMERIC (what ``avg``/``sum`` of integers give) as float, like DuckDB's DOUBLE."""
    conn.adapters.register_loader("numeric", FloatLoader)


class PostgresCatalog:
    """The catalog in the PostgreSQL database (and schema) named by ``url``; see the module docstring."""

    dialect = "postgres"

    def __init__(self, home, url: str):
        self.home = home
        self.url = url
        self.path = None  # no file in the store
        self._schema: str | None = None
        self._reached = False  # a first session succeeded: later ones come from the pool

    # ---- what the store shows of it -------------------------------------------------------

    def describe(self) -> str:
        return redacted_url(self.url)

    def exists(self) -> bool:
        """True when the database holds a magcal catalog (a schema_version with a row)."""
        with self._connect() as con:
            return schema_version(con) > 0

    # ---- connections ------------------------------------------------------------------------

    def _connect(self) -> PgConnection:
        size = pool_size_from_env()
        if size > 0 and self._reached:
            return self._pooled(size)
        return self._connect_once()

    def _connect_once(self) -> PgConnection:
        """A new session, retried with back-off while the server is starting (the first of each
        process, so that an unreachable catalog is one clear error, and every one without a pool)."""
        delay, last = 0.1, None
        for _ in range(CONNECT_RETRIES):
            try:
                raw = psycopg.connect(self.url, autocommit=True, connect_timeout=CONNECT_TIMEOUT_S,
                                      cursor_factory=psycopg.ClientCursor)
                _numeric_as_float(raw)
                self._reached = True
                return _ClosingConnection(raw)
            except psycopg.OperationalError as e:
                last = e
                if "authentication" in str(e) or "does not exist" in str(e):
                    break  # waiting mends neither a password nor a missing database
                time.sleep(delay)
                delay = min(delay * 2, 2.0)
        first = redact_driver_text(str(last).strip().splitlines()[0], self.url) if str(last).strip() \
            else type(last).__name__
        raise CatalogUnreachableError(
            f"the PostgreSQL catalog {self.describe()} cannot be reached ({first}): check MAGCAL_CATALOG_URL "
            "and that the server runs and accepts this host") from last

    def _pooled(self, size: int) -> PgConnection:
        """A session from the process' bounded pool (storage.catalog_pool), handed back on exit."""
        try:
            pool = catalog_pool(self.url, size, _numeric_as_float, CONNECT_TIMEOUT_S)
            return _PooledConnection(pool, pool.getconn())
        except psycopg_pool.PoolTimeout as e:
            raise CatalogUnreachableError(
                f"the PostgreSQL catalog {self.describe()} gave no connection within {CONNECT_TIMEOUT_S} s (pool of "
                f"{size}, MAGCAL_CATALOG_POOL_SIZE): check MAGCAL_CATALOG_URL and that the server runs and accepts "
                "this host") from e

    def _lock_key(self, con: PgConnection) -> int:
        if self._schema is None:
            self._schema = con.execute("SELECT current_schema()").fetchone()[0] or "public"
        return zlib.crc32(f"magcal-catalog:{self._schema}".encode()) - 2 ** 31

    @contextmanager
    def exclusive(self):
        """A connection holding the writers' advisory lock (commit yourself, see
        :func:`storage.catalog.transaction`); files written after the commit are still under it."""
        with self._connect() as con, _driver_errors(self):
            key = self._lock_key(con)
            con.execute("SELECT pg_advisory_lock(%s)" % key)
            try:
                yield con
            finally:
                try:
                    con.raw.execute("ROLLBACK") if con.raw.info.transaction_status != 0 else None
                    con.raw.execute("SELECT pg_advisory_unlock(%s)" % key)
                except Exception:  # closing the session releases the lock (a pool then replaces it)
                    con.raw.close()

    @contextmanager
    def shared(self):
        """A read-only connection on one snapshot (no lock: MVCC)."""
        with self._connect() as con, _driver_errors(self):
            con.raw.execute("BEGIN TRANSACTION ISOLATION LEVEL REPEATABLE READ READ ONLY")
            try:
                yield con
            finally:
                try:
                    con.raw.execute("ROLLBACK")
                except Exception:
                    pass

    @contextmanager
    def shared_lock(self):
        """Nothing to hold: readers of a PostgreSQL catalog need no lock."""
        yield

    @contextmanager
    def session(self):
        """Nothing to hold (:meth:`storage.catalog.Catalog.session` saves DuckDB's connection
        cost): a PostgreSQL session comes from the pool at each access."""
        yield

    @contextmanager
    def analytics(self, query: str = ""):
        """An in-memory DuckDB connection holding, as Arrow tables, the catalog tables ``query``
        names (``trials`` always): DuckDB reads the Parquet trials and joins them."""
        names = {"trials"} | {t for t in CATALOG_TABLES if re.search(rf"\b{t}\b", query or "", re.I)}
        with self.shared() as con:
            tables = {name: table_as_arrow(con, name) for name in sorted(names)}
        duck = duckdb.connect(config=CONFIG)
        try:
            for name, table in tables.items():
                duck.register(name, table)
            yield duck
        finally:
            duck.close()


    @contextmanager
    def listen(self, channel: str):
        """A session of its own (never pooled) that LISTENs on ``channel``: psycopg's connection,
        for ``execute`` and ``notifies`` (:class:`storage.catalog_watch.CatalogChangeWatcher`)."""
        with psycopg.connect(self.url, autocommit=True, connect_timeout=CONNECT_TIMEOUT_S) as conn:
            conn.execute(f"LISTEN {channel}")
            yield conn


class _ClosingConnection(PgConnection):
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        try:
            self.close()
        except Exception:
            pass
        return False


class _PooledConnection(_ClosingConnection):
    def __init__(self, pool, raw):
        super().__init__(raw)
        self._pool = pool

    def close(self) -> None:

        return_connection(self._pool, self.raw)


@contextmanager
def _driver_errors(catalog: PostgresCatalog):
    try:
        yield
    except StoreError:
        raise
    except psycopg.errors.IntegrityError as e:
        raise ConflictError(f"the catalog refused the change: {_first_line(e, catalog)}") from e
    except psycopg.OperationalError as e:
        raise CatalogUnreachableError(f"the PostgreSQL catalog {catalog.describe()} failed: "
                                      f"{_first_line(e, catalog)} — check the server") from e
    except psycopg.Error as e:
        raise StoreError(f"catalog {catalog.describe()}: {type(e).__name__}: {_first_line(e, catalog)}") from e


def _first_line(error: Exception, catalog: PostgresCatalog) -> str:
    """The driver's first line of ``error``, without any piece of the catalog URL's password."""
    lines = str(error).strip().splitlines()
    return redact_driver_text(lines[0] if lines else type(error).__name__, catalog.url)


__all__ = ["PostgresCatalog", "CatalogUnreachableError", "PgConnection", "translate"]
