"""Catalog backends: publish and ingest throughput and latency with 1 and 4 writer processes on
the DuckDB file and on PostgreSQL (a throw-away cluster started here) with and without the
session pool (MAGCAL_CATALOG_POOL_SIZE), and ``Store.sql`` latency.

    python -m bench catalog            # 40 publishes + 10 ingests per writer
    python -m bench catalog --quick    # 4 + 2, without the no-pool variant

Each writer is its own process with its own vehicle (publishes) and its own small trials
(300 rows, ingests), all on one store home and one catalog; latency is per call, throughput
is calls over the wall time of all writers together.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

_WRITER = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1]); sys.path.insert(0, sys.argv[1] + '/tests/storage')
from storage_helpers import document, trial_columns, write_csv
from storage.store import Store
home, worker, n_publish, n_ingest, go = sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), sys.argv[6]
import pathlib
paths = [write_csv(pathlib.Path(home).parent / f'b{worker}-{i}.csv', trial_columns(300, seed=10_000 * worker + i))
         for i in range(n_ingest)]
store = Store.open(home)
pathlib.Path(go + f'-ready-{worker}').write_text('ready')
while not pathlib.Path(go).exists():
    time.sleep(0.002)
pub, ing = [], []
for i in range(n_publish):
    t = time.perf_counter(); store.versions.add(f'B-{worker}', document(bias=(i, 0, 0)), status='published')
    pub.append(time.perf_counter() - t)
for p in paths:
    t = time.perf_counter(); store.trials.ingest_file(p, vehicle_id=f'B-{worker}', kind='calibration')
    ing.append(time.perf_counter() - t)
print(json.dumps({'publish_s': pub, 'ingest_s': ing}))
"""


def _p95(values: list[float]) -> float:
    return sorted(values)[max(0, int(round(0.95 * len(values))) - 1)]


def _run(home: Path, env: dict, writers: int, n_publish: int, n_ingest: int) -> dict:
    from storage.store import Store

    Store.open(home, catalog_url=env.get("MAGCAL_CATALOG_URL"))
    go = home.parent / f"go-{writers}"
    procs = [subprocess.Popen([sys.executable, "-c", _WRITER, str(REPO), str(home), str(w), str(n_publish),
                               str(n_ingest), str(go)], env=env, stdout=subprocess.PIPE, text=True)
             for w in range(writers)]
    deadline = time.monotonic() + 120  # let them import, write their trials and open the store
    while not all(Path(f"{go}-ready-{w}").exists() for w in range(writers)):
        if time.monotonic() > deadline or any(p.poll() not in (None, 0) for p in procs):
            raise RuntimeError("a writer did not get ready")
        time.sleep(0.02)
    t0 = time.perf_counter()
    go.write_text("go")
    results = [json.loads(p.communicate(timeout=600)[0].strip().splitlines()[-1]) for p in procs]
    wall = time.perf_counter() - t0
    pub = [x for r in results for x in r["publish_s"]]
    ing = [x for r in results for x in r["ingest_s"]]
    return {"writers": writers, "wall_s": round(wall, 2),
            "publish_median_ms": round(1e3 * statistics.median(pub), 1), "publish_p95_ms": round(1e3 * _p95(pub), 1),
            "ingest_median_ms": round(1e3 * statistics.median(ing), 1), "ingest_p95_ms": round(1e3 * _p95(ing), 1),
            "calls_per_s": round((len(pub) + len(ing)) / wall, 1)}


def _sql_latency(home: Path, url: str | None) -> dict:
    from storage.store import Store

    store = Store.open(home, catalog_url=url)
    out = {}
    for name, query in (("samples_count", "SELECT count(*) FROM samples"),
                        ("join_versions", "SELECT t.vehicle_id, count(*) AS n, max(v.version) AS newest FROM samples s "
                                          "JOIN trials t USING (trial_id) JOIN coefficient_versions v "
                                          "ON v.vehicle_id = t.vehicle_id GROUP BY ALL")):
        times = []
        for _ in range(10):
            t = time.perf_counter()
            store.sql(query)
            times.append(time.perf_counter() - t)
        out[f"sql_{name}_median_ms"] = round(1e3 * statistics.median(times), 1)
    return out


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    quick = "--quick" in argv
    n_publish, n_ingest = (4, 2) if quick else (40, 10)
    sys.path.insert(0, str(REPO))
    from tests.deploy.processes import postgres_server

    figures = {}
    base = Path(tempfile.mkdtemp(prefix="bench-catalog-"))
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    env.pop("MAGCAL_CATALOG_URL", None)
    with postgres_server(base / "pg") as server:
        url = server.replace("postgresql+asyncpg://", "postgresql://", 1)
        # postgres: the bounded session pool (storage.catalog_pool, default 4); postgres-nopool: a session per call.
        backends = [("duckdb", env), ("postgres", dict(env, MAGCAL_CATALOG_URL=url)),
                    ("postgres-nopool", dict(env, MAGCAL_CATALOG_URL=url, MAGCAL_CATALOG_POOL_SIZE="0"))]
        for backend, backend_env in backends[:2] if quick else backends:  # --quick: a smoke run of each backend
            base_env = backend_env
            rows = []
            for writers in (1, 4):
                home = base / f"{backend}-{writers}" / "home"
                home.parent.mkdir(parents=True)
                if backend.startswith("postgres"):  # a fresh schema per run
                    import psycopg

                    schema = f"bench_{backend.replace('-', '_')}_{writers}"
                    with psycopg.connect(url, autocommit=True) as con:
                        con.execute(f"CREATE SCHEMA {schema}")
                    backend_env = dict(base_env, MAGCAL_CATALOG_URL=f"{url}?options=-csearch_path%3D{schema}")
                row = _run(home, backend_env, writers, n_publish, n_ingest)
                if writers == 4:
                    row.update(_sql_latency(home, backend_env.get("MAGCAL_CATALOG_URL")))
                rows.append(row)
                print(backend, json.dumps(row))
            figures[backend] = rows
    return figures


if __name__ == "__main__":
    print(json.dumps(main(), indent=1))
