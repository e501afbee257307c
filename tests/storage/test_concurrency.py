"""Several processes ingest and publish at once: no lock error, no lost or duplicated version."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from storage_helpers import trial_columns, write_csv
from storage.store import Store

WORKER = str(Path(__file__).with_name("_worker.py"))


def test_processes_ingest_and_publish_at_once(tmp_path, subprocess_env):
    home = tmp_path / "home"
    Store.open(home)
    shared = write_csv(tmp_path / "shared.csv", trial_columns(500, seed=99))
    go = tmp_path / "go"
    n_workers, n_ingest, n_publish = 4, 4, 3
    procs = [subprocess.Popen([sys.executable, WORKER, "load", str(home), str(w), str(n_ingest), str(n_publish),
                               str(shared), str(go)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=subprocess_env)
             for w in range(n_workers)]
    go.write_text("go")
    results = []
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
        assert "lock" not in err.lower(), err
        results.append(json.loads(out.strip().splitlines()[-1]))

    store = Store.open(home)
    fleet = store.versions.list("FLEET-1")
    numbers = [v["version"] for v in fleet]
    assert numbers == list(range(1, n_workers * n_ingest + 1))  # no gap, no duplicate
    assert sorted(n for r in results for n in r["versions"]) == numbers
    assert [v["status"] for v in fleet].count("published") == 1
    assert store.versions.read_published("FLEET-1")["version"] == store.versions.latest_published("FLEET-1")["version"]
    for w in range(n_workers):
        own = [v["version"] for v in store.versions.list(f"V-{w}")]
        assert own == list(range(1, n_publish + 1))
    trials, total = store.trials.list(limit=1000)
    assert total == n_workers * n_ingest + 1
    assert {t for r in results for t in r["trials"]} <= {t.trial_id for t in trials}
    assert sum(r["shared_created"] for r in results) == 1  # the same file from 4 processes: one trial
    assert len(list((home / "trials").rglob("*.parquet"))) == total
    assert list((home / "tmp").iterdir()) == []
    assert store.sql("SELECT count(*) AS n FROM samples").column("n")[0].as_py() == 300 * n_workers * n_ingest + 500


def test_threads_of_one_process_share_a_store(store):
    from concurrent.futures import ThreadPoolExecutor

    from storage_helpers import document

    def work(i):
        doc = store.versions.add("T-1", document(bias=(i, 0, 0)), status="published")
        store.versions.latest_published("T-1")
        store.fleet_summary()
        return doc["version"]

    with ThreadPoolExecutor(max_workers=6) as pool:
        numbers = sorted(pool.map(work, range(24)))
    assert numbers == list(range(1, 25))
    assert store.versions.read_published("T-1")["version"] == store.versions.latest_published("T-1")["version"]
