"""The fleet stack of docker-compose.yml, started as plain processes on loopback.

PostgreSQL as Prefect's database, ``prefect server start``, ``magcal worker`` and ``magcal
serve`` — the commands of the compose services — run together; a simulated vehicle's logs are
uploaded through the API, the worker's deployment calibrates the vehicle with no person
involved, and the vehicle fetches its signed coefficients. This is what the compose stack does,
minus the containers (no Docker engine runs here).
"""

from __future__ import annotations

import json
import os
import pathlib
import time

import httpx
import numpy as np
import pytest

from tests.deploy.processes import (free_port, pg_bin, postgres_server, start_logged, stop, venv_script,
                                    wait_http)
from tests.real_components import require_component

# Its waits (PostgreSQL, the Prefect server, the deployment, the calibration) add up to ~10 min
# on a loaded machine: more than the suite's 300 s per test (pyproject.toml).
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

VEHICLE = "AUV-STACK"


@pytest.fixture(scope="module")
def simulated_logs(tmp_path_factory):
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv

    folder = tmp_path_factory.mktemp("logs")
    sims = simulate_fleet_vehicle(VEHICLE, seed=21)
    files = {}
    for kind, sim in (("calibration", sims.calibration), ("out_and_back", sims.out_and_back),
                      ("validation", sims.validation)):
        files[kind] = folder / f"{kind}.csv"
        write_trial_csv(files[kind], sim.trial)
    return sims, files


def _magcal_json(env, *args) -> dict:
    import subprocess

    out = subprocess.run([venv_script("magcal"), *args, "--json"], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


ROOT = pathlib.Path(__file__).resolve().parents[2]


def magcal_catalog_database(prefect_database_url: str) -> str:
    """Create the ``magcal`` database beside Prefect's (scripts/postgres-init does so in compose)."""
    import psycopg

    url = prefect_database_url.replace("postgresql+asyncpg://", "postgresql://", 1)
    with psycopg.connect(url, autocommit=True) as con:
        con.execute((ROOT / "scripts" / "postgres-init" / "10-magcal-catalog.sql").read_text())
    return url.rsplit("/", 1)[0] + "/magcal"


def test_stack_calibrates_an_uploaded_vehicle_end_to_end(tmp_path, simulated_logs):
    require_component("PostgreSQL's server (initdb, pg_ctl)", pg_bin("initdb") and pg_bin("pg_ctl"),
                      "apt-get install postgresql (scripts/test.sh does so as root)")
    sims, files = simulated_logs
    base_env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    base_env.update(PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1")
    procs = []
    with postgres_server(tmp_path / "pg") as database_url:
        try:
            prefect_port = free_port()
            server_env = dict(base_env, PREFECT_HOME=str(tmp_path / "prefect-server-home"),
                              PREFECT_API_DATABASE_CONNECTION_URL=database_url)
            procs.append(start_logged([venv_script("prefect"), "server", "start", "--host", "127.0.0.1",
                                       "--port", str(prefect_port)], tmp_path / "prefect.log", server_env))
            api_url = f"http://127.0.0.1:{prefect_port}/api"
            wait_http(f"{api_url}/health", 150, procs[-1], tmp_path / "prefect.log")

            home = tmp_path / "store"
            catalog_url = magcal_catalog_database(database_url)  # as in docker-compose.yml: its own database
            env = dict(base_env, MAGCAL_HOME=str(home), PREFECT_API_URL=api_url, MAGCAL_CATALOG_URL=catalog_url,
                       PREFECT_HOME=str(tmp_path / "client-home"), PREFECT_RUNNER_POLL_FREQUENCY="2")
            procs.append(start_logged([venv_script("magcal"), "worker"], tmp_path / "worker.log", env))
            api_port = free_port()
            procs.append(start_logged([venv_script("magcal"), "serve", "--host", "127.0.0.1", "--port", str(api_port)],
                                      tmp_path / "api.log", env))
            base = f"http://127.0.0.1:{api_port}"
            wait_http(f"{base}/readyz", 60, procs[-1], tmp_path / "api.log")

            # The worker has registered its deployment on the Prefect server (which lives in Postgres).
            deadline = time.monotonic() + 120
            while not httpx.post(f"{api_url}/deployments/filter", json={}, timeout=5).json():
                assert procs[1].poll() is None, (tmp_path / "worker.log").read_text()[-3000:]
                assert time.monotonic() < deadline, "the worker registered no deployment"
                time.sleep(1)

            engineer = _magcal_json(env, "token", "create", "--role", "engineer", "--label", "stack-test")
            vehicle = _magcal_json(env, "token", "create", "--role", "vehicle", "--vehicle", VEHICLE,
                                   "--allow-unknown-vehicle")
            eng = {"Authorization": f"Bearer {engineer['secret']}"}
            veh = {"Authorization": f"Bearer {vehicle['secret']}"}

            for kind, path in files.items():
                r = httpx.post(f"{base}/v1/vehicles/{VEHICLE}/trials", params={"kind": kind}, content=path.read_bytes(),
                               headers={**eng, "Content-Type": "text/csv"}, timeout=60)
                assert r.status_code == 201, r.text

            # No person involved from here: the worker calibrates, the vehicle polls.
            deadline = time.monotonic() + 240
            while True:
                r = httpx.get(f"{base}/v1/vehicles/{VEHICLE}/coefficients/latest", headers=veh, timeout=10)
                if r.status_code == 200:
                    break
                assert r.status_code == 404, r.text
                assert all(p.poll() is None for p in procs), (tmp_path / "worker.log").read_text()[-3000:]
                assert time.monotonic() < deadline, (tmp_path / "worker.log").read_text()[-4000:]
                time.sleep(2)
            doc = r.json()
            assert doc["vehicle_id"] == VEHICLE and doc["status"] == "published" and doc["version"] == 1
            assert "signature" in doc
            truth = sims.calibration.truth
            assert np.allclose(doc["scale"], truth.scale, rtol=5e-3)

            # The run went through the worker's deployment on the Postgres-backed server.
            deadline = time.monotonic() + 60
            while True:
                runs = httpx.post(f"{api_url}/flow_runs/filter", json={}, timeout=10).json()
                if any(run["deployment_id"] and run["state_type"] == "COMPLETED" for run in runs):
                    break
                assert time.monotonic() < deadline, [(r["name"], r["deployment_id"], r["state_type"]) for r in runs]
                time.sleep(1)
            etag = r.headers["ETag"]
            again = httpx.get(f"{base}/v1/vehicles/{VEHICLE}/coefficients/latest",
                              headers={**veh, "If-None-Match": etag}, timeout=10)
            assert again.status_code == 304 and again.content == b""
            assert not (home / "catalog.duckdb").exists()  # the catalog is in PostgreSQL
        finally:
            for proc in reversed(procs):
                stop(proc, __import__("signal").SIGINT)
