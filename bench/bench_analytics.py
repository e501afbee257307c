"""The analytics copy (issue 29): what publishing it costs each catalog commit, at 10, 100 and
1,000 vehicles.

    python -m bench analytics           # 10, 100 and 1,000 vehicles
    python -m bench analytics --quick   # 10 and 100

Each fleet is built through the store's own API (in sessions of 50 vehicles, so the build itself
publishes once per session): per vehicle one calibration trial (300 rows), one run with four
steps and four gates, two coefficient versions (the first superseded by the second, published)
and one drift check. Then, per fleet:

- ``publish_median_ms`` / ``publish_p95_ms``: one publication alone (``Store._publish_analytics``
  on the writer's connection, under the exclusive lock), over 7 publications;
- ``commit_with_copy_ms`` / ``commit_without_copy_ms``: a drift check recorded (a one-row commit)
  with the copy published after it and with the hook off (median of 7): their difference is
  what a writer pays per commit;
- ``copy_mb`` / ``catalog_mb``: the copy's size and the catalog file's.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SESSION_VEHICLES = 50
REPEATS = 7


def _p95(values: list[float]) -> float:
    return sorted(values)[max(0, int(round(0.95 * len(values))) - 1)]


def _quality(seed: int) -> dict:
    """A coefficient document's quality section of the size a real run writes (four gates)."""
    gates = [{"name": name, "passed": True, "value": 0.5 + 0.01 * seed, "limit": 2.0, "code": f"gate_{name}",
              "message": f"{name} within its limit"}
             for name in ("sphere_residual", "heading_rms", "coverage", "level_field")]
    return {"validation": {"heading_rms_deg": 0.8 + 0.001 * seed, "max_error_deg": 2.1}, "gates": gates}


def build_fleet(home: Path, n_vehicles: int, work: Path) -> None:
    """A store at ``home`` holding ``n_vehicles`` vehicles' history, written through the store's API."""
    from calibration.record import StepRecord
    from storage.store import Store
    from storage_helpers import document, trial_columns, write_csv

    store = Store.open(home)
    for first in range(0, n_vehicles, SESSION_VEHICLES):
        with store.session():
            for i in range(first, min(n_vehicles, first + SESSION_VEHICLES)):
                vehicle = f"AUV-{i:04d}"
                csv = write_csv(work / f"{vehicle}.csv", trial_columns(300, seed=i))
                # trial_columns reads the earth's field in mG (ingest checks a unit against the IGRF)
                trial = store.trials.ingest_file(csv, vehicle_id=vehicle, kind="calibration", units="mG")
                csv.unlink()
                run_id = store.runs.create(vehicle, inputs={"trials": {"calibration": trial.trial_id}}, parameters={})
                for step in ("load", "spin", "backstep", "coefficients"):
                    store.runs.record_step(run_id, StepRecord(step, inputs={"trial": trial.trial_id},
                                                              outputs={"residual_rms_nT": 40.0 + i % 7},
                                                              duration_s=0.1))
                quality = _quality(i)
                store.runs.finish(run_id, "succeeded", metrics=quality["validation"], gates=quality["gates"])
                store.versions.add(vehicle, document(bias=(i, 0, 0), quality=quality), status="published")
                store.versions.add(vehicle, document(bias=(i, 1, 0), quality=quality), status="published",
                                   run_id=run_id)
                store.drift.record(vehicle, trial.trial_id, 2, {"heading_rms_deg": 0.9}, False, [])


def _publication_ms(store) -> list[float]:
    times = []
    for _ in range(REPEATS):
        with store._catalog.exclusive() as con:
            t = time.perf_counter()
            store._publish_analytics(con)
            times.append(1e3 * (time.perf_counter() - t))
    return times


def _commit_ms(store, trial_id: str, with_copy: bool) -> list[float]:
    hook = store._catalog.after_commit
    store._catalog.after_commit = hook if with_copy else None
    try:
        times = []
        for _ in range(REPEATS):
            t = time.perf_counter()
            store.drift.record("AUV-0000", trial_id, 2, {"heading_rms_deg": 0.9}, False, [])
            times.append(1e3 * (time.perf_counter() - t))
        return times
    finally:
        store._catalog.after_commit = hook


def measure(n_vehicles: int, base: Path) -> dict:
    from storage.store import Store

    home = base / f"fleet-{n_vehicles}" / "home"
    home.parent.mkdir(parents=True)
    t = time.perf_counter()
    build_fleet(home, n_vehicles, home.parent)
    build_s = time.perf_counter() - t
    store = Store.open(home)
    trial_id = store.trials.list("AUV-0000")[0][0].trial_id
    publish = _publication_ms(store)
    with_copy = _commit_ms(store, trial_id, with_copy=True)
    without = _commit_ms(store, trial_id, with_copy=False)
    return {"vehicles": n_vehicles, "build_s": round(build_s, 1),
            "publish_median_ms": round(statistics.median(publish), 1), "publish_p95_ms": round(_p95(publish), 1),
            "commit_with_copy_ms": round(statistics.median(with_copy), 1),
            "commit_without_copy_ms": round(statistics.median(without), 1),
            "copy_mb": round(store.analytics_path.stat().st_size / 1e6, 2),
            "catalog_mb": round(store.catalog_path.stat().st_size / 1e6, 2)}


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    sizes = (10, 100) if "--quick" in argv else (10, 100, 1000)
    sys.path.insert(0, str(REPO))
    sys.path.insert(0, str(REPO / "tests" / "storage"))
    base = Path(tempfile.mkdtemp(prefix="bench-analytics-"))
    rows = []
    for n in sizes:
        row = measure(n, base)
        rows.append(row)
        print(f"   {n:5d} vehicles: publication {row['publish_median_ms']:.0f} ms (p95 {row['publish_p95_ms']:.0f}); "
              f"a one-row commit {row['commit_with_copy_ms']:.0f} ms with the copy, "
              f"{row['commit_without_copy_ms']:.0f} ms without; copy {row['copy_mb']} MB "
              f"(catalog {row['catalog_mb']} MB; fleet built in {row['build_s']} s)")
    return {"fleets": rows}
