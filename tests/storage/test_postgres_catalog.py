"""The catalog in PostgreSQL (MAGCAL_CATALOG_URL): no DuckDB file, versions kept unique by the
database, the same schema as DuckDB's, refusals in one line, first opens racing each other.

Runs on a real PostgreSQL started for the session (tests/storage/conftest.py); each test has its
own schema, named by MAGCAL_CATALOG_URL.
"""

from __future__ import annotations

import os
import subprocess
import sys

import duckdb
import psycopg
import pytest

from storage_helpers import document, trial_columns, write_csv
from storage.store import Store
from storage.catalog_pg import CatalogUnreachableError
from storage.errors import CatalogMissingError, ConflictError, StoreError


def _catalog_url() -> str:
    return os.environ["MAGCAL_CATALOG_URL"]


def test_with_a_catalog_url_no_duckdb_file_is_created(store, tmp_path, monkeypatch):
    store.trials.ingest_file(write_csv(tmp_path / "a.csv", trial_columns(200, seed=3)), vehicle_id="V-1", kind="calibration")
    store.versions.add("V-1", document(), status="published")
    store.tokens.create("engineer")
    assert store.sql("SELECT count(*) AS n FROM samples").column("n")[0].as_py() == 200
    assert store.catalog_dialect == "postgres" and store.catalog_path is None
    assert sorted(p.name for p in store.home.iterdir()) == ["auth", "published", "tmp", "trials", "versions"]
    # Unset: today's DuckDB file in the home, as before.
    monkeypatch.delenv("MAGCAL_CATALOG_URL")
    plain = Store.open(tmp_path / "duck")
    assert plain.catalog_dialect == "duckdb" and (tmp_path / "duck" / "catalog.duckdb").is_file()
    assert plain.versions.list("V-1") == []


def test_the_database_refuses_a_duplicate_version_and_a_second_published_one(store):
    store.versions.add("V-2", document(), status="published")
    store.versions.add("V-2", document(bias=(1, 2, 3)), status="rejected")
    with psycopg.connect(_catalog_url(), autocommit=True) as con:
        row = con.execute("SELECT document, created_at FROM coefficient_versions WHERE version = 1").fetchone()
        with pytest.raises(psycopg.errors.UniqueViolation):  # a writer that bypassed the store's lock
            con.execute("INSERT INTO coefficient_versions VALUES ('V-2', 2, 'rejected', %s, NULL, NULL, '[]', %s, %s)",
                        [row[0], row[1], row[1]])
        with pytest.raises(psycopg.errors.UniqueViolation):
            con.execute("UPDATE coefficient_versions SET status = 'published' WHERE vehicle_id = 'V-2' AND version = 2")
    assert [(v["version"], v["status"]) for v in store.versions.list("V-2")] == [(1, "published"), (2, "rejected")]
    # The store's own mapping of the database's refusal: a ConflictError, not a driver error.
    with pytest.raises(ConflictError, match="refused the change"), store._catalog.exclusive() as con:
        con.execute("INSERT INTO vehicles VALUES (?, ?)", ["V-2", "2026-01-01 00:00:00"])


def _columns(con, query: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for table, column in con.execute(query).fetchall():
        out.setdefault(table, []).append(column)
    return out


def test_the_postgresql_schema_has_duckdbs_tables_and_columns_in_order(store, tmp_path, monkeypatch):
    # A DuckDB migration without its PostgreSQL counterpart (storage/migrations/postgres/) fails here.
    with psycopg.connect(_catalog_url(), autocommit=True) as con:
        pg = _columns(con, "SELECT table_name, column_name FROM information_schema.columns "
                           "WHERE table_schema = current_schema() ORDER BY table_name, ordinal_position")
    monkeypatch.delenv("MAGCAL_CATALOG_URL")
    duck_store = Store.open(tmp_path / "duck")
    con = duckdb.connect(str(duck_store.catalog_path), read_only=True)
    try:
        duck = _columns(con, "SELECT table_name, column_name FROM information_schema.columns "
                             "WHERE table_schema = 'main' ORDER BY table_name, ordinal_position")
    finally:
        con.close()
    pg.pop("catalog_changes")  # the replicas' change counter: PostgreSQL only
    assert pg == duck
    assert len(duck) == 14  # with issue 17's version_comparisons and vehicle_levels, issue 25's signing_keys


def test_a_catalog_url_of_another_kind_is_refused_in_one_line(tmp_path):
    with pytest.raises(StoreError, match="must be a postgresql://") as e:
        Store.open(tmp_path / "h", catalog_url="mysql://root@localhost/magcal")
    assert "\n" not in str(e.value)


def test_an_unreachable_catalog_is_one_line_from_the_cli(tmp_path, subprocess_env):
    url = "postgresql://magcal:secret-pw@127.0.0.1:1/magcal"
    with pytest.raises(CatalogUnreachableError) as e:
        Store.open(tmp_path / "h", catalog_url=url)
    assert e.value.code == "catalog_unreachable" and "secret-pw" not in str(e.value) and "\n" not in str(e.value)
    env = dict(subprocess_env, MAGCAL_CATALOG_URL=url, MAGCAL_HOME=str(tmp_path / "h"))
    done = subprocess.run([sys.executable, "-m", "services.cli", "history", "--vehicle", "V-1"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "cannot be reached" in lines[0] and "Traceback" not in done.stderr, done.stderr
    assert "secret-pw" not in done.stderr


def test_a_home_with_data_and_an_empty_postgresql_catalog_is_refused(store, tmp_path, monkeypatch):
    store.trials.ingest_file(write_csv(tmp_path / "a.csv", trial_columns(100, seed=4)), vehicle_id="V-3", kind="mission")
    from catalog_backends import new_schema_url

    url = _catalog_url()
    server = url.split("?", 1)[0]
    with pytest.raises(CatalogMissingError, match="holds no magcal catalog") as e:
        Store.open(store.home, catalog_url=new_schema_url(server))
    assert "\n" not in str(e.value)
    assert Store.open(store.home).trials.list()[1] == 1  # the right URL still opens it


def test_first_opens_at_once_migrate_the_catalog_once(tmp_path, subprocess_env):
    code = "import sys; from storage.store import Store; Store.open(sys.argv[1]); print('ok')"
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "home")], env=subprocess_env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(4)]
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0 and out.strip() == "ok", err
    with psycopg.connect(_catalog_url(), autocommit=True) as con:
        versions = [r[0] for r in con.execute("SELECT version FROM schema_version ORDER BY version").fetchall()]
    assert versions == [4, 5, 10, 11, 12, 13, 14]



@pytest.mark.slow
def test_calibrate_on_postgresql_ends_without_a_pool_traceback(tmp_path, subprocess_env):
    """Issue 25 item 7: on PostgreSQL ``calibrate`` ended with "Exception ignored in
    ConnectionPool.__del__" and a traceback: the pool was left to the interpreter's shutdown.
    A real ``magcal calibrate`` through Prefect's temporary server, its pool of 2 sessions."""
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv

    env = dict(subprocess_env, MAGCAL_CATALOG_POOL_SIZE="2", PREFECT_HOME=str(tmp_path / "prefect"))
    env.pop("PREFECT_API_URL", None)
    home = tmp_path / "home"
    for kind, sim in zip(("calibration", "out_and_back"), simulate_fleet_vehicle("AUV-P1", seed=8)):
        write_trial_csv(tmp_path / f"{kind}.csv", sim.trial)
        done = subprocess.run([sys.executable, "-m", "services.cli", "ingest", str(tmp_path / f"{kind}.csv"),
                               "--vehicle", "AUV-P1", "--kind", kind, "--home", str(home)], env=env,
                              capture_output=True, text=True, timeout=180)
        assert done.returncode == 0, done.stderr
    done = subprocess.run([sys.executable, "-m", "services.cli", "calibrate", "--vehicle", "AUV-P1", "--home",
                           str(home)], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "version 1 of AUV-P1 (level swing) stored as published" in done.stderr
    assert "Exception ignored" not in done.stderr and "ConnectionPool" not in done.stderr, done.stderr[-3000:]
