"""The PostgreSQL catalog's schema, without the driver: its tables, the URL that names it, its
numbered migrations and a table read as Arrow.

:mod:`storage.store`, :mod:`storage.catalog_backend` and :mod:`storage.repair` use these with every
store; the driver itself (psycopg) is :mod:`storage.catalog_pg`'s, imported only for a PostgreSQL
catalog. The functions that take a connection take :class:`storage.catalog_pg.PgConnection` objects
(``execute`` returning a cursor), which only a PostgreSQL catalog hands out.

May import: pyarrow, storage.catalog, the standard library.
"""

from __future__ import annotations

import re
from importlib import resources
from urllib.parse import urlsplit

import pyarrow as pa

from storage.catalog import apply_migrations

#: Catalog tables (copied into DuckDB for :meth:`storage.catalog_pg.PostgresCatalog.analytics` when a query
#: names them).
CATALOG_TABLES = ("vehicles", "trials", "calibration_runs", "run_steps", "backstep_passes", "gate_results",
                  "coefficient_versions", "audit_log", "drift_checks", "tokens", "schema_version",
                  "version_comparisons", "vehicle_levels")


def is_postgres_url(url: str | None) -> bool:
    """True for a ``postgresql://`` (or ``postgres://``) URL."""
    return bool(url) and urlsplit(url).scheme in ("postgresql", "postgres")


def pg_migrations() -> list[tuple[int, str, str]]:
    """(number, name, sql) of every PostgreSQL migration file, in order."""
    found = []
    for entry in resources.files("storage").joinpath("migrations", "postgres").iterdir():
        m = re.fullmatch(r"(\d{3})_(\w+)\.sql", entry.name)
        if m:
            found.append((int(m.group(1)), m.group(2), entry.read_text()))
    return sorted(found)


#: PostgreSQL type oids → Arrow types (what the catalog's columns use).
_ARROW_TYPES = {16: pa.bool_(), 20: pa.int64(), 21: pa.int16(), 23: pa.int32(), 25: pa.string(),
                1043: pa.string(), 701: pa.float64(), 700: pa.float32(), 1114: pa.timestamp("us"),
                1184: pa.timestamp("us", tz="UTC"), 1700: pa.float64(), 1009: pa.list_(pa.string()),
                1015: pa.list_(pa.string())}


def table_as_arrow(con, table: str) -> pa.Table:
    """A catalog table read through the driver as an Arrow table with the columns' types."""
    cur = con.execute(f'SELECT * FROM "{table}"')
    rows = cur.fetchall()
    fields = [pa.field(d.name, _ARROW_TYPES.get(d.type_code, pa.string())) for d in cur.description]
    columns = list(zip(*rows)) if rows else [[] for _ in fields]
    arrays = []
    for field, values in zip(fields, columns):
        if pa.types.is_string(field.type):
            values = [None if v is None else str(v) for v in values]
        arrays.append(pa.array(list(values), type=field.type))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def schema_version(con) -> int:
    """The newest migration applied to the PostgreSQL catalog (0 for a new database or schema)."""
    if con.execute("SELECT to_regclass('schema_version')").fetchone()[0] is None:
        return 0
    return con.execute("SELECT coalesce(max(version), 0) FROM schema_version").fetchone()[0]


def migrate(con, upto: int | None = None) -> list[int]:
    """Apply the PostgreSQL migrations newer than the catalog's schema version; return them.
    Call it under :meth:`storage.catalog_pg.PostgresCatalog.exclusive` (two first opens at once then take turns)."""

    return apply_migrations(con, pg_migrations(), schema_version, upto)


__all__ = ["CATALOG_TABLES", "is_postgres_url", "pg_migrations", "table_as_arrow", "schema_version", "migrate"]
