"""Fixtures for the storage tests: an empty store in tmp_path (helpers: storage_helpers.py)."""

from __future__ import annotations

import os

import pytest

from storage_helpers import REPO, Store, assert_nothing_stored, trial_columns, write_csv, write_lines  # noqa: F401


def pytest_generate_tests(metafunc):
    # Every catalog-using test runs on the DuckDB file and on PostgreSQL (catalog_backends.py).
    if "catalog_backend" in metafunc.fixturenames:
        from catalog_backends import backends_for

        metafunc.parametrize("catalog_backend", backends_for(metafunc.module.__name__.rsplit(".", 1)[-1] + ".py",
                                                             metafunc.function.__name__), indirect=True)


@pytest.fixture(scope="session")
def postgres_server_url(tmp_path_factory):
    """One real PostgreSQL cluster for the session (started only when a postgres test runs)."""
    from catalog_backends import plain_url
    from tests.deploy.processes import pg_bin, postgres_server
    from tests.real_components import require_component

    require_component("PostgreSQL's server (initdb, postgres)", pg_bin("initdb") and pg_bin("postgres"),
                      "apt-get install postgresql (scripts/test.sh does so as root)")
    with postgres_server(tmp_path_factory.mktemp("pg")) as url:
        yield plain_url(url)


@pytest.fixture(autouse=True)
def catalog_backend(request, monkeypatch) -> str:
    """``duckdb`` or ``postgres``; for postgres MAGCAL_CATALOG_URL names a fresh schema."""
    backend = getattr(request, "param", "duckdb")
    if backend == "postgres":
        from catalog_backends import new_schema_url

        monkeypatch.setenv("MAGCAL_CATALOG_URL", new_schema_url(request.getfixturevalue("postgres_server_url")))
    else:
        monkeypatch.delenv("MAGCAL_CATALOG_URL", raising=False)
    return backend


@pytest.fixture
def store(tmp_path, catalog_backend) -> Store:
    return Store.open(tmp_path / "home")


@pytest.fixture
def subprocess_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("MAGCAL_TEST_HOOK", None)
    return env


