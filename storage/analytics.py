"""The analytics copy: the catalog for people's queries, in a file no writer ever waits for (issue 29).

DuckDB's file lock allows one writing process or many readers, never both, so an engineer's
notebook holding ``catalog.duckdb`` open would refuse every ingest. Engineers query
``<home>/analytics.duckdb`` instead (``magcal sql``, docs/queries.md). After every catalog
commit that changes what it holds (not a token change), the writer — still holding the
catalog's exclusive lock, on its own connection — writes a new copy aside and renames it into
place (:func:`publish_analytics_copy`):

- the catalog's tables, in schema ``raw``, except the tokens table and any column named like a
  secret (:data:`SECRET_TABLES`, :func:`copied_columns`): no token hash, no key leaves the catalog;
- ``raw.unit_factors`` (each trial units spelling → its exact factor to nT, from storage.units),
  ``raw.samples`` (a view over every catalogued trial's Parquet file, as the store's ``samples``);
- the named views of ``storage/queries/analytics_views.sql`` in ``main``.

Atomicity: the copy is written in a staging folder of ``<home>/tmp`` (named by
:func:`storage.atomic.temp_name`, so a crashed writer's half copy is removed when a store
next opens and is never visible), detached (DuckDB checkpoints it: one file, no WAL), fsynced
and renamed over the old copy. A reader holding the old copy open keeps its inode — one
consistent snapshot — and the writer never opens that file, so it never waits for a reader.
Writers publish in commit order: publication happens under the catalog's exclusive lock.

A publication that fails (a full disk) leaves the previous copy and logs a warning: the commit
it follows has happened and stays; the next commit publishes again. A writer killed while
publishing leaves its staging folder: the next :meth:`storage.store.Store.open` removes it and
publishes (as it does when there is no copy yet).

Readers: :func:`open_copy` (the file, read-only) and, for a PostgreSQL catalog — whose readers never
block its writers, so it has no copy — :func:`memory_copy`, the same tables and views in memory,
read through the driver when a query runs (:meth:`storage.store.Store.analytics`).

May import: duckdb, pyarrow, storage._faults, storage.atomic, storage.catalog, storage.units, the standard library.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import shutil
from importlib import resources
from pathlib import Path

import duckdb
import pyarrow as pa

from storage._faults import hook
from storage.atomic import fsync_path, temp_name
from storage.catalog import CONFIG, quote_identifier
from storage.units import stored_units

log = logging.getLogger("magcal.analytics")

#: The analytics copy, in the store's home.
ANALYTICS_FILE = "analytics.duckdb"
#: The schema holding the copied catalog tables (the named views are in ``main``).
RAW_SCHEMA = "raw"
#: Catalog tables never copied: they hold secrets (token hashes).
SECRET_TABLES = frozenset({"tokens"})
#: A column whose name matches is never copied, whatever table it is in (belt and braces).
SECRET_COLUMN = re.compile(r"secret|password|private_key", re.I)
#: The word naming a publication's staging folder in ``<home>/tmp`` (``analytics-<pid>-<random>@<host>``).
STAGING_WORD = "analytics"
#: Every this many publications the copy is built whole (see :func:`publish_analytics_copy`).
FULL_REBUILD_EVERY = 50
#: The name the staging copy is attached under in the writer's connection.
_ATTACHED = "magcal_analytics_staging"


def analytics_path(home: Path) -> Path:
    """Where the store at ``home`` keeps its analytics copy."""
    return Path(home) / ANALYTICS_FILE


def views_sql() -> str:
    """The text of ``storage/queries/analytics_views.sql`` (the named views)."""
    return resources.files("storage").joinpath("queries", "analytics_views.sql").read_text()


def sql_literal(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def copied_columns(con, database: str) -> dict[str, list[str]]:
    """The catalog's tables the copy holds and, for each, the columns it copies (in order)."""
    rows = con.execute("SELECT table_name, column_name FROM duckdb_columns() WHERE database_name = ? AND "
                       "schema_name = 'main' ORDER BY table_name, column_index", [database]).fetchall()
    tables: dict[str, list[str]] = {}
    for table, column in rows:
        if table in SECRET_TABLES or SECRET_COLUMN.search(column):
            continue
        tables.setdefault(table, []).append(column)
    return tables


def unit_factor_rows(con, trials_table: str) -> list[tuple[str, float | None]]:
    """(units as stored, nT per unit) for each spelling the trials of ``trials_table`` use; None for counts."""
    spellings = con.execute(f"SELECT DISTINCT units FROM {trials_table}").fetchall()
    return [(text, stored_units(text).nT_per_unit) for (text,) in spellings]


def add_views(con, factors: list[tuple[str, float | None]], samples_view_sql: str) -> None:
    """Beside the tables of schema ``raw`` of ``con``'s current database: ``raw.unit_factors``
    (``factors``: :func:`unit_factor_rows`), ``raw.samples`` (``samples_view_sql``) and the named views."""
    con.execute(f"CREATE TABLE {RAW_SCHEMA}.unit_factors (units VARCHAR, nT_per_unit DOUBLE)")
    if factors:
        con.executemany(f"INSERT INTO {RAW_SCHEMA}.unit_factors VALUES (?, ?)", factors)
    con.execute(samples_view_sql)
    con.execute(views_sql())


def open_copy(path: Path) -> duckdb.DuckDBPyConnection:
    """A read-only connection on the analytics copy at ``path`` (the file as it is now: a later
    publication replaces the name, never this connection's snapshot)."""
    return duckdb.connect(str(path), read_only=True, config=CONFIG)


def memory_copy(tables: dict[str, pa.Table]) -> duckdb.DuckDBPyConnection:
    """An in-memory DuckDB holding ``tables`` (name → Arrow table, e.g. a PostgreSQL catalog's read
    through the driver) in schema ``raw``, but the secret ones: the copy :func:`add_views` completes."""
    con = duckdb.connect(config=CONFIG)
    con.execute(f"CREATE SCHEMA {RAW_SCHEMA}")
    for name, table in tables.items():
        if name in SECRET_TABLES:
            continue
        kept = [c for c in table.column_names if not SECRET_COLUMN.search(c)]
        con.register("magcal_copy_source", table.select(kept))
        con.execute(f"CREATE TABLE {RAW_SCHEMA}.{quote_identifier(name)} AS SELECT * FROM magcal_copy_source")
        con.unregister("magcal_copy_source")
    return con


def _reusable_info(con) -> tuple[int, str] | None:
    """(publications since the staged copy — the previous one — was built whole, the sha256 of
    its samples view's SQL), or None when it cannot be reused: unreadable, of other views, or
    due for a rebuild."""
    try:
        views, samples, incremental = con.execute(
            f"SELECT views_sha256, samples_sha256, incremental FROM {_ATTACHED}.{RAW_SCHEMA}.copy_info").fetchone()
    except (duckdb.Error, TypeError):  # no copy_info (or no row): an older or a foreign file
        return None
    if views != _sha256(views_sql()) or incremental + 1 >= FULL_REBUILD_EVERY:
        return None
    return incremental, samples


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _copy_tables(con, source: str, reuse: bool) -> None:
    """Copy the catalog's tables (:func:`copied_columns`) into the staged copy's ``raw``, over the
    previous copy's (``reuse``): copying the few MB again costs less than telling what changed."""
    database = con.execute("SELECT current_database()").fetchone()[0]
    wanted = copied_columns(con, database)
    present = {r[0] for r in con.execute("SELECT table_name FROM duckdb_tables() WHERE database_name = ? AND "
                                         "schema_name = ?", [_ATTACHED, RAW_SCHEMA]).fetchall()} if reuse else set()
    for table, columns in wanted.items():
        theirs = f"{_ATTACHED}.{RAW_SCHEMA}.{quote_identifier(table)}"
        if table in present:
            con.execute(f"DROP TABLE {theirs}")
        listed = ", ".join(quote_identifier(c) for c in columns)
        con.execute(f"CREATE TABLE {theirs} AS SELECT {listed} FROM {source}.main.{quote_identifier(table)}")
    for gone in present - set(wanted) - {"unit_factors", "copy_info"}:  # a table a migration dropped
        con.execute(f"DROP TABLE {_ATTACHED}.{RAW_SCHEMA}.{quote_identifier(gone)}")


def publish_analytics_copy(con, home: Path, samples_view_sql: str) -> Path:
    """Write the analytics copy of the catalog ``con`` is connected to (read-write, under the
    exclusive lock, no transaction open) and rename it into place; return its path.
    ``samples_view_sql`` creates ``raw.samples`` (see :meth:`storage.store.Store._samples_view_sql`).

    Incremental: the previous copy is copied aside (a few MB: milliseconds), its tables replaced
    by the catalog's, and its views kept (binding them costs more than the data); ``raw.samples``
    is made again only when the list of trial files changed. Built whole when there is no usable
    previous copy, when the views changed (a new magcal), and every FULL_REBUILD_EVERY
    publications (so dropped tables' free blocks do not pile up in the file)."""
    home = Path(home)
    staging = home / "tmp" / temp_name(STAGING_WORD)
    staging.mkdir(parents=True)
    staged = staging / ANALYTICS_FILE
    previous = analytics_path(home)
    database = con.execute("SELECT current_database()").fetchone()[0]
    source = quote_identifier(database)
    attached = False
    try:
        reused = None
        if previous.exists():
            shutil.copyfile(previous, staged)
            try:
                con.execute(f"ATTACH {sql_literal(str(staged))} AS {_ATTACHED}")
                attached = True
                reused = _reusable_info(con)
            except duckdb.Error:  # not a DuckDB file we can read: built whole
                pass
            if reused is None:  # start again from an empty file
                if attached:
                    con.execute(f"DETACH {_ATTACHED}")
                    attached = False
                staged.unlink()
                staged.with_name(staged.name + ".wal").unlink(missing_ok=True)
        if not attached:
            con.execute(f"ATTACH {sql_literal(str(staged))} AS {_ATTACHED}")
            attached = True
        # One transaction: each DDL statement committed alone would cost a WAL sync (~4 ms each).
        con.execute("BEGIN TRANSACTION")
        if reused is None:
            con.execute(f"CREATE SCHEMA {_ATTACHED}.{RAW_SCHEMA}")
        _copy_tables(con, source, reuse=reused is not None)
        factors = unit_factor_rows(con, f"{source}.main.trials")
        # The views are bound where they live: their unqualified names are the copy's, not the catalog's.
        con.execute(f"USE {_ATTACHED}")
        try:
            if reused is None:
                add_views(con, factors, samples_view_sql)
                con.execute(f"CREATE TABLE {RAW_SCHEMA}.copy_info (views_sha256 VARCHAR, samples_sha256 VARCHAR, "
                            "incremental INTEGER)")
                con.execute(f"INSERT INTO {RAW_SCHEMA}.copy_info VALUES (?, ?, 0)",
                            [_sha256(views_sql()), _sha256(samples_view_sql)])
            else:
                con.execute(f"DELETE FROM {RAW_SCHEMA}.unit_factors")
                if factors:
                    con.executemany(f"INSERT INTO {RAW_SCHEMA}.unit_factors VALUES (?, ?)", factors)
                if reused[1] != _sha256(samples_view_sql):  # the list of trial files changed
                    con.execute(samples_view_sql)  # (binding it reads the files' paths: ~40 ms at 1,000 trials)
                con.execute(f"UPDATE {RAW_SCHEMA}.copy_info SET incremental = incremental + 1, samples_sha256 = ?",
                            [_sha256(samples_view_sql)])
        finally:
            con.execute(f"USE {source}")
        con.execute("COMMIT")
        con.execute(f"DETACH {_ATTACHED}")
        attached = False
        fsync_path(staged)
        hook("analytics_before_rename", home)  # tests: a publication killed here leaves the old copy whole
        os.replace(staged, previous)
        fsync_path(home)
        return previous
    finally:
        if attached:
            try:
                con.execute("ROLLBACK")
            except duckdb.Error:
                pass
            try:
                con.execute(f"USE {source}")
                con.execute(f"DETACH {_ATTACHED}")
            except duckdb.Error:
                pass
        shutil.rmtree(staging, ignore_errors=True)


def publish_or_warn(con, home: Path, samples_view_sql: str) -> Path | None:
    """:func:`publish_analytics_copy`, a failure logged instead of raised: the commit it follows stands."""
    try:
        return publish_analytics_copy(con, home, samples_view_sql)
    except (OSError, duckdb.Error) as e:
        log.warning("the analytics copy %s was not refreshed (%s: %s); it stays at the previous commit until the "
                    "next one", analytics_path(home), type(e).__name__, str(e).splitlines()[0] if str(e) else "")
        return None


__all__ = ["ANALYTICS_FILE", "RAW_SCHEMA", "SECRET_TABLES", "analytics_path", "publish_analytics_copy",
           "publish_or_warn", "views_sql", "copied_columns", "add_views", "open_copy", "memory_copy",
           "unit_factor_rows"]
