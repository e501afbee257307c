"""Which catalog a store uses: the DuckDB file in its home, or PostgreSQL named by a URL.

Both implementations offer the same seam, which :mod:`storage.store` uses and nothing else:

- ``exclusive()``: a connection for writers, serialised with every other writer of the catalog
  (DuckDB: ``flock`` on ``<home>/catalog.lock``; PostgreSQL: an advisory lock in the database);
- ``shared()``: a read-only connection on a consistent view;
- ``shared_lock()``: hold off writers without a connection (DuckDB; nothing for PostgreSQL);
- ``analytics(query)``: a DuckDB connection where the catalog tables and the Parquet trials meet;
- ``exists()``, ``describe()``, ``dialect`` (``"duckdb"`` or ``"postgres"``), ``path`` (None for PostgreSQL);
- ``migrate(con)``: the backend's numbered migrations (:func:`migrate_catalog`).

Connections answer ``execute(sql, params)`` with DuckDB's placeholders (``?``, ``$name``) and
return a cursor (``fetchone``, ``fetchall``, ``description``).
"""

from __future__ import annotations

import os
from pathlib import Path

from storage.catalog import Catalog
from storage.catalog import migrate as migrate_duckdb
from storage.errors import StoreError
from storage.pg_schema import is_postgres_url
from storage.pg_schema import migrate as migrate_postgres

#: The environment variable naming a PostgreSQL catalog; unset (or empty) = the DuckDB file.
CATALOG_URL_ENV = "MAGCAL_CATALOG_URL"


def catalog_url_from_env() -> str | None:
    return os.environ.get(CATALOG_URL_ENV, "").strip() or None


def open_catalog(home: Path, url: str | None = None):
    """The catalog of the store at ``home``: PostgreSQL when ``url`` (or ``MAGCAL_CATALOG_URL``)
    is a ``postgresql://`` URL, else ``<home>/catalog.duckdb``."""
    url = url if url is not None else catalog_url_from_env()
    if not url:
        return Catalog(home)
    if not is_postgres_url(url):
        raise StoreError(f"{CATALOG_URL_ENV} must be a postgresql://user@host:port/database URL (or unset for the "
                         f"DuckDB file in the store), got a {url.split(':', 1)[0]!r} URL")
    # The one import of the PostgreSQL driver (psycopg and its pool, ~0.35 s): a DuckDB store never loads it
    from storage.catalog_pg import PostgresCatalog
    return PostgresCatalog(home, url)


def refuse_postgres_catalog(what: str) -> None:
    """Refuse a DuckDB-file operation (``what``) while MAGCAL_CATALOG_URL names a PostgreSQL catalog."""
    if catalog_url_from_env():
        raise StoreError(f"{what} works on the DuckDB catalog file, but {CATALOG_URL_ENV} names a PostgreSQL "
                         "catalog: back it up and restore it with pg_dump / pg_restore (unset the variable for a "
                         "DuckDB store)")


def migrate_catalog(catalog, con) -> list[int]:
    """Apply the catalog's pending migrations (DuckDB's or PostgreSQL's numbered files)."""
    if catalog.dialect == "postgres":
        return migrate_postgres(con)
    return migrate_duckdb(con)


__all__ = ["CATALOG_URL_ENV", "open_catalog", "migrate_catalog", "catalog_url_from_env", "refuse_postgres_catalog"]
