"""The two catalog backends the storage tests run on: the DuckDB file and a real PostgreSQL.

``tests/storage/conftest.py`` runs every catalog-using test of this folder once per backend
(ids ``[duckdb]`` and ``[postgres]``). For ``postgres`` one throw-away PostgreSQL cluster is
started for the session (``tests/deploy/processes.py``), each test gets a schema of its own and
``MAGCAL_CATALOG_URL`` names it, so ``Store.open`` in the test *and* in the subprocesses it starts
use that catalog. Without PostgreSQL's binaries the postgres variants skip with the reason —
under ``CI=true`` they fail (tests/real_components.py).
"""

from __future__ import annotations

import secrets

#: Test modules that never touch a catalog, or test the DuckDB file itself (its layout, repair
#: of a lost or damaged file, its migrations): they run on the DuckDB backend only.
DUCKDB_ONLY_MODULES = {
    "test_paths.py", "test_units.py", "test_mavlink.py", "test_atomic_durability.py",
    "test_store_check_repair.py", "test_store_crash_repair.py", "test_store_missing_catalog.py",
    "test_migrations.py", "test_sensor_migration.py", "test_redact.py",
    "test_analytics_copy.py",  # the analytics copy of the DuckDB file (PostgreSQL's readers need none)
}
#: Single tests, in modules otherwise run on both, that are about the DuckDB file — or open two
#: stores in one test (one catalog URL is one store's catalog, so they would share it) — and why.
DUCKDB_ONLY_TESTS = {
    "test_multi_chunk_csv_matches_single_chunk": "opens two stores expecting two catalogs (one URL is one catalog)",
    "test_read_only_duckdb_and_snapshot": "about the DuckDB catalog file itself (no file with a PostgreSQL catalog)",
    "test_a_foreign_reader_holding_the_catalog_gives_a_clear_error":
        "about the DuckDB catalog file itself (no file with a PostgreSQL catalog)",
    "test_a_rebuilt_catalog_keeps_the_token_sensor": "`magcal store repair` rebuilds the DuckDB catalog file",
    "test_a_duckdb_session_is_one_connection": "about the DuckDB file's connections (PostgreSQL's come from a pool)",
    "test_another_process_waits_for_a_duckdb_session": "about the DuckDB file's lock (PostgreSQL needs none to read)",
}
#: Test modules about the PostgreSQL catalog itself.
POSTGRES_ONLY_MODULES = {"test_postgres_catalog.py", "test_postgres_replicas.py", "test_postgres_check_repair.py",
                         "test_signing_keys_postgres.py"}
BACKENDS = ("duckdb", "postgres")


def backends_for(module_name: str, test_name: str = "") -> tuple[str, ...]:
    """The backends a test runs on: a test about one backend is not generated for the other
    (no skip to read as a pass; DUCKDB_ONLY_TESTS says why each is DuckDB's alone)."""
    if module_name in POSTGRES_ONLY_MODULES:
        return ("postgres",)
    if module_name in DUCKDB_ONLY_MODULES or test_name in DUCKDB_ONLY_TESTS:
        return ("duckdb",)
    return BACKENDS


def plain_url(server_url: str) -> str:
    """tests/deploy/processes.postgres_server yields an asyncpg URL (for Prefect); the store wants psycopg's."""
    return server_url.replace("postgresql+asyncpg://", "postgresql://", 1)


def new_schema_url(server_url: str) -> str:
    """A fresh, empty schema on the server and the catalog URL that selects it."""
    import psycopg

    url = plain_url(server_url)
    schema = "t_" + secrets.token_hex(6)
    with psycopg.connect(url, autocommit=True) as con:
        con.execute(f"CREATE SCHEMA {schema}")
    return f"{url}?options=-csearch_path%3D{schema}"
