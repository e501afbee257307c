"""The compose stack keeps the catalog in PostgreSQL: its own database, made by the init script.

The compose file is resolved by the Compose binary (tests/deploy/test_compose.py); the init
script is run on a real PostgreSQL and a store is opened on the database it made.
"""

from __future__ import annotations

import pytest

from tests.deploy.processes import pg_bin, postgres_server
from tests.deploy.test_compose import compose
from tests.real_components import require_component
from tests.deploy.test_stack import ROOT, magcal_catalog_database


def _config(tmp_path, **env) -> dict:
    import json

    key = tmp_path / "signing.pem"
    key.write_text("placeholder\n")
    out = compose("config", "--format", "json",
                  env={"POSTGRES_PASSWORD": "pw-1", "MAGCAL_SIGNING_KEY_PATH": str(key), **env})
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_worker_and_api_use_the_postgresql_catalog_by_default(tmp_path):
    config = _config(tmp_path)
    for name in ("worker", "api"):
        assert config["services"][name]["environment"]["MAGCAL_CATALOG_URL"] == \
            "postgresql://prefect:pw-1@postgres:5432/magcal", name
    mounts = {v["target"]: v["source"] for v in config["services"]["postgres"]["volumes"]}
    assert mounts["/docker-entrypoint-initdb.d"] == str(ROOT / "scripts" / "postgres-init")
    # An operator who wants the DuckDB file sets the variable empty.
    assert _config(tmp_path, MAGCAL_CATALOG_URL="")["services"]["api"]["environment"]["MAGCAL_CATALOG_URL"] == ""


def test_the_init_script_makes_the_catalogs_database(tmp_path):
    require_component("PostgreSQL's server (initdb, postgres)", pg_bin("initdb") and pg_bin("postgres"),
                      "apt-get install postgresql (scripts/test.sh does so as root)")
    from storage.store import Store

    with postgres_server(tmp_path / "pg") as url:
        catalog_url = magcal_catalog_database(url)
        assert catalog_url.endswith("/magcal")
        store = Store.open(tmp_path / "home", catalog_url=catalog_url)
        store.tokens.create("engineer")
        assert store.catalog_dialect == "postgres" and len(store.tokens.list()) == 1
        assert not (tmp_path / "home" / "catalog.duckdb").exists()
