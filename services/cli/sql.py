"""``magcal sql``: engineers' queries on the analytics copy, never on the live catalog (issue 29).

- ``magcal sql "SELECT …"`` runs one query on the latest analytics copy (storage.analytics) and
  prints a table (``--json``: a list of rows; ``--csv``: CSV with a header);
- ``magcal sql`` alone opens an interactive DuckDB shell on the copy, read-only: the DuckDB CLI
  (``duckdb`` on PATH; the Python package has no shell), else a one-line refusal saying what to install;
- ``magcal sql --path`` prints the copy's path, for notebooks and BI tools
  (``duckdb.connect(path, read_only=True)``).

With a PostgreSQL catalog (MAGCAL_CATALOG_URL) a query runs on the same views, built in memory
from the catalog read through the driver (its readers never block its writers); there is no
file for ``--path`` or the shell, and they say so. The views are documented in docs/queries.md.
A query DuckDB refuses is one line naming DuckDB's complaint (code ``bad_query``).

May import: duckdb, storage (through the store), services.cli (common, exits, output), the standard library.
"""

from __future__ import annotations

import csv
import datetime
import io
import json
import os
import shutil
import sys

import duckdb

from services.cli.common import open_existing_store
from services.cli.exits import EXIT_OK, CliError
from services.cli.output import table as text_table

#: The DuckDB CLI's program name, looked up on PATH for the interactive shell.
DUCKDB_CLI = "duckdb"


class BadQueryError(CliError, ValueError):
    """DuckDB refused the query (its message, first line, is in ours)."""

    code = "bad_query"


class NoShellError(CliError, LookupError):
    """No interactive DuckDB shell is installed, or the catalog has no analytics file to open one on."""

    code = "no_shell"


class NoAnalyticsFileError(CliError, LookupError):
    """The catalog is in PostgreSQL: there is no analytics file to point a notebook at."""

    code = "no_analytics_file"


def run_query(store, query: str):
    """``query`` on ``store``'s analytics views (:meth:`storage.store.Store.analytics`): an Arrow table."""
    with store.analytics() as con:
        try:
            return con.sql(query).to_arrow_table() if query.strip() else None
        except duckdb.Error as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise BadQueryError(f"the query failed: {first} (the views are in docs/queries.md; "
                                "`magcal sql \"SHOW TABLES\"` lists them)") from e


def cell_text(value) -> str | None:
    """A value as a table or CSV cell shows it: times in ISO 8601, lists and structs as JSON."""
    if value is None or isinstance(value, (str, int, float)):
        return value
    if isinstance(value, (datetime.datetime, datetime.date)):
        return value.isoformat()
    return json.dumps(value, default=str)


def csv_text(table) -> str:
    """The rows of ``table`` as CSV with a header line (see :func:`cell_text`; null: an empty field)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(table.column_names)
    for row in table.to_pylist():
        writer.writerow(["" if v is None else cell_text(v) for v in row.values()])
    return buffer.getvalue().rstrip("\n")


def open_shell(store) -> int:
    """Replace this process with the DuckDB CLI on the analytics copy, read-only."""
    if store.analytics_path is None:
        raise NoShellError("the catalog is in PostgreSQL (MAGCAL_CATALOG_URL): there is no analytics file "
                           "to open a shell on; run `magcal sql \"SELECT …\"` (same views), or psql on the catalog")
    program = shutil.which(DUCKDB_CLI)
    if program is None:
        raise NoShellError("no interactive DuckDB shell here (the duckdb Python package has none): install the DuckDB "
                           "CLI (https://duckdb.org/docs/installation, a single `duckdb` binary on PATH), or run "
                           f"`magcal sql \"SELECT …\"`, or open {store.analytics_path} read-only from a notebook")
    path = store.analytics_path if store.analytics_path.exists() else store.publish_analytics()
    sys.stdout.flush()
    os.execv(program, [program, "-readonly", str(path)])
    return EXIT_OK  # not reached: execv replaces the process


def cmd_sql(args, out) -> int:
    store = open_existing_store(args.home_path)
    if args.path:
        if store.analytics_path is None:
            raise NoAnalyticsFileError(
                "the catalog is in PostgreSQL (MAGCAL_CATALOG_URL): there is no analytics file; run "
                "`magcal sql \"SELECT …\"` (same views), or point the BI tool at PostgreSQL with a read-only role")
        path = store.analytics_path if store.analytics_path.exists() else store.publish_analytics()
        out.result({"path": str(path)}, str(path))
        return EXIT_OK
    if args.query is None:
        return open_shell(store)
    table = run_query(store, args.query)
    if table is None:
        raise BadQueryError("the query is empty: give one SQL statement, e.g. `magcal sql \"SELECT * FROM published\"`")
    rows = table.to_pylist()
    if args.csv:
        out.result(rows, csv_text(table))
    else:
        shown = [{k: cell_text(v) for k, v in row.items()} for row in rows]
        out.result(rows, text_table(shown, table.column_names, cut=False))
    return EXIT_OK


__all__ = ["cmd_sql", "run_query", "csv_text", "BadQueryError", "NoShellError", "NoAnalyticsFileError"]
