"""Benchmark: a fleet of a thousand — how the engineer's reads grow with the vehicles (issue 28 item 3).

    python -m bench fleet            # 10, 100, 1000 vehicles × 20 versions × 100 trials, both catalogs
    python -m bench fleet --quick    # 5 and 20 vehicles × 3 versions × 5 trials (a smoke run)

A store is built through the store's own API (:meth:`storage.repositories.trials.TrialRepository.ingest_many`
and :meth:`storage.repositories.versions.VersionRepository.add_many`, a few vehicles per call) on
each catalog backend — the DuckDB file, and PostgreSQL (a throw-away cluster started here, as
bench/bench_catalog.py does) — and grown in place from one size to the next: at each size the
store holds exactly that many vehicles, each with ``--versions`` coefficient versions (published
one after the other; every tenth vehicle's newest a candidate awaiting review) and ``--trials``
small trials (``--rows`` rows each: the catalog is measured, not Parquet). At each size, on a store
nothing has read yet:

- **cli** — ``services.cli.main(argv)`` in this process, the function ``magcal`` runs: the
  arguments parsed, the store opened (``Store.open``: migrations checked, a crashed writer's
  leftovers looked for), the query, the text formatted and written to a buffer (stdout
  captured). Not timed: the interpreter's start and the first imports (one untimed call first).
  ``fleet``, ``history --vehicle V``, ``trials --vehicle V``, ``report --fleet -o FILE`` and
  ``store check``.
- **library** — the store call behind each command on an open :class:`storage.Store` (no open,
  no formatting): ``fleet_summary()``, ``history(V)``, ``trials.list(V)``, ``list_vehicles()``,
  the fleet report's HTML (``fleet.report_pages.fleet_report_html_from_store``) and
  ``storage.repair.check_store`` (after a first check, which is not timed: a check reads only what
  changed since one found it in agreement) and, timed once, ``check_store(full=True)``, which reads
  every file; and ``Store.open`` itself.
- **api** — ``GET /v1/vehicles`` and ``GET /v1/vehicles/{V}/history`` (default pages) with an
  engineer token, from one keep-alive httpx client over loopback to the real app under uvicorn
  (``services.server``, one worker, as bench/bench_api.py starts it), a new server process per
  size: request to last byte.

Each figure is the median of ``--repeats`` calls [ms]; V is the middle vehicle. The growth
exponent of each between two sizes is the log-log slope ``log(t2/t1) / log(n2/n1)`` (1 = linear
in the vehicles, 0 = flat). The goal (issue 28): every figure under 1 s at 1,000 vehicles,
no exponent above 1.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

#: The goal at the largest size [ms] and the largest growth exponent.
GOAL_MS = 1000.0
GOAL_EXPONENT = 1.0
#: Vehicles per ingest_many / add_many call while building.
VEHICLES_PER_CALL = 10
#: Every this many vehicles, the newest version is a candidate (what an engineer reviews).
CANDIDATE_EVERY = 10
KINDS = ("calibration", "out_and_back", "validation", "mission")
#: The first trial's start (2021-06-01 10:00 UTC) and the time between a vehicle's trials [s].
T0_S, TRIAL_SPACING_S = 1_622_541_600.0, 6 * 3600.0


def vehicle_id(i: int) -> str:
    return f"AUV-{i:04d}"


def trial_table(vehicle: int, trial: int, rows: int):
    """A small trial of the log contract (docs/trial-log.md), unique to (vehicle, trial)."""
    import numpy as np
    import pyarrow as pa

    rng = np.random.default_rng(vehicle * 100_003 + trial)
    t0_us = int((T0_S + trial * TRIAL_SPACING_S + vehicle) * 1e6)
    return pa.table({
        "time": pa.array(t0_us + np.arange(rows, dtype=np.int64) * 100_000).cast(pa.timestamp("us", tz="UTC")),
        "mag_x": rng.normal(-373, 20, rows), "mag_y": rng.normal(277, 20, rows), "mag_z": rng.normal(-181, 20, rows),
        "roll_deg": rng.uniform(-55, 55, rows), "pitch_deg": rng.uniform(-10, 10, rows),
        "lat_deg": 36.57 + rng.normal(0, 1e-3, rows), "lon_deg": 49.74 + rng.normal(0, 1e-3, rows),
        "gps_course_deg": rng.uniform(0, 360, rows),
    })


def version_document(vehicle: int, version: int) -> dict:
    """A docs/coefficient-document.md-shaped document a vehicle could apply."""
    return {"model": "axis-aligned", "bias": [-1865.0 + vehicle, 1385.0 + version, -5171.0],
            "scale": [0.19947, 0.09181, 0.26142],
            "swing_rad": {"A": 0.14199, "B": -0.01101, "C": 0.01071, "D": 0.0061, "E": 0.05528},
            "gps_delay_s": 2.0,
            "quality": {"sphere_residual_nT": 52.1, "swing_residual_deg": 0.6,
                        "validation_heading_rms_deg": 0.9 + 0.01 * version, "gates_passed": True}}


def grow(store, first: int, last: int, n_versions: int, n_trials: int, rows: int) -> dict:
    """Add vehicles ``first`` … ``last - 1`` to ``store`` through its bulk API; what it took."""
    from storage.repositories.trials import TrialSource
    from storage.repositories.versions import NewVersion

    t = time.perf_counter()
    trials_s = versions_s = 0.0
    stored_trials = stored_versions = 0
    for start in range(first, last, VEHICLES_PER_CALL):
        batch = range(start, min(last, start + VEHICLES_PER_CALL))
        sources = [TrialSource(vehicle_id(v), KINDS[k % len(KINDS)], table=trial_table(v, k, rows),
                               source_name=f"{vehicle_id(v)}-{k:03d}.parquet")
                   for v in batch for k in range(n_trials)]
        t1 = time.perf_counter()
        stored_trials += sum(r.created for r in store.trials.ingest_many(sources))
        trials_s += time.perf_counter() - t1
        entries = []
        for v in batch:
            for n in range(1, n_versions + 1):
                candidate = n == n_versions and n > 1 and v % CANDIDATE_EVERY == 0
                entries.append(NewVersion(
                    vehicle_id(v), version_document(v, n), "candidate" if candidate else "published",
                    run_id=f"run-{v}-{n}", input_key=f"bench-{v}-{n}",
                    comparison={"outcome": "candidate", "champion_version": n - 1, "tolerance_deg": 0.5,
                                "summary": "validated worse than the version in service"} if candidate else None))
        t1 = time.perf_counter()
        stored_versions += len(store.versions.add_many(entries))
        versions_s += time.perf_counter() - t1
    return {"vehicles": last - first, "trials": stored_trials, "versions": stored_versions,
            "ingest_many_s": round(trials_s, 1), "add_many_s": round(versions_s, 1),
            "per_trial_ms": round(1e3 * trials_s / max(1, stored_trials), 2),
            "per_version_ms": round(1e3 * versions_s / max(1, stored_versions), 2),
            "wall_s": round(time.perf_counter() - t, 1)}


def timed_ms(call, repeats: int) -> float:
    """The median wall time of ``call()`` over ``repeats`` calls [ms]."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        call()
        times.append(time.perf_counter() - t)
    return round(1e3 * statistics.median(times), 2)


def cli_call(argv: list[str]):
    """``magcal ARGV`` in this process (services.cli.main), its output captured; refuses a non-zero exit."""
    from services.cli import main as magcal

    def call():
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = magcal(argv)
        if code != 0:
            raise RuntimeError(f"magcal {' '.join(argv)} exited {code}: {(err.getvalue() or out.getvalue())[-500:]}")
        return out.getvalue()

    return call


def measure_cli(home: Path, vehicle: str, report: Path, repeats: int) -> dict:
    home_args = ["--home", str(home)]
    commands = {"fleet": ["fleet"], "history --vehicle": ["history", "--vehicle", vehicle],
                "trials --vehicle": ["trials", "--vehicle", vehicle], "report --fleet": ["report", "--fleet", "-o",
                                                                                           str(report)],
                "store check": ["store", "check"]}
    out = {}
    for name, argv in commands.items():
        call = cli_call(argv + home_args)
        call()  # the first call imports what the command needs (not the command's work)
        out[name] = timed_ms(call, repeats)
    return out


def measure_library(home: Path, vehicle: str, repeats: int) -> dict:
    from fleet.report_pages import fleet_report_html_from_store
    from storage.store import Store
    from storage.repair import check_store

    store = Store.open(home)
    calls = {"Store.open": lambda: Store.open(home), "fleet_summary()": store.fleet_summary,
             "history(V)": lambda: store.history(vehicle), "trials.list(V)": lambda: store.trials.list(vehicle),
             "list_vehicles()": store.list_vehicles, "fleet report html": lambda: fleet_report_html_from_store(store),
             "check_store()": lambda: check_store(home)}
    out = {}
    for name, call in calls.items():
        call()
        out[name] = timed_ms(call, repeats)
    # A check after the first reads only what changed (storage.check_cache); --full reads every file:
    # once (it is the check's whole cost, seconds to minutes at 1,000 vehicles).
    out["check_store(full=True), once"] = timed_ms(lambda: check_store(home, full=True), 1)
    return out


def measure_api(home: Path, vehicle: str, token: str, catalog_url: str | None, repeats: int) -> dict:
    import httpx

    from bench.bench_api import start_real, stop

    proc, port = start_real(home, 1, catalog_url)
    try:
        paths = {"GET /v1/vehicles": "/v1/vehicles", "GET /v1/vehicles/{id}/history": f"/v1/vehicles/{vehicle}/history"}
        out = {}
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers={"Authorization": f"Bearer {token}"},
                          timeout=60) as http:
            for name, path in paths.items():
                def call():
                    r = http.get(path)
                    r.raise_for_status()
                    return r
                call()
                out[name] = timed_ms(call, repeats)
        return out
    finally:
        stop(proc)


def exponents(sizes: list[int], figures: dict[int, dict]) -> dict:
    """Per figure, the log-log slope between consecutive sizes (``"10→100"``) and first to last."""
    out = {}
    pairs = list(zip(sizes, sizes[1:])) + ([(sizes[0], sizes[-1])] if len(sizes) > 2 else [])
    for name in figures[sizes[0]]:
        slopes = {}
        for a, b in pairs:
            ta, tb = figures[a][name], figures[b][name]
            slopes[f"{a}→{b}"] = round(math.log(tb / ta) / math.log(b / a), 2) if ta > 0 and tb > 0 else None
        out[name] = slopes
    return out


def run_backend(backend: str, base: Path, catalog_url: str | None, sizes: list[int], args) -> dict:
    """Build the store size by size on one catalog and measure at each size."""
    from storage.store import Store

    home = base / f"home-{backend}"
    saved = os.environ.pop("MAGCAL_CATALOG_URL", None)
    if catalog_url is not None:
        os.environ["MAGCAL_CATALOG_URL"] = catalog_url
    try:
        store = Store.open(home)
        _, token = store.tokens.create("engineer", label="bench fleet")
        built, figures, builds = 0, {}, {}
        for size in sizes:
            builds[size] = grow(store, built, size, args.versions, args.trials, args.rows)
            built = size
            print(f"{backend}: {size} vehicles built ({json.dumps(builds[size])})", flush=True)
            vehicle = vehicle_id(size // 2)
            row = {}
            row.update({f"cli {k}": v for k, v in measure_cli(home, vehicle, base / "fleet.html", args.repeats).items()})
            row.update({f"library {k}": v for k, v in measure_library(home, vehicle, args.repeats).items()})
            row.update({f"api {k}": v for k, v in measure_api(home, vehicle, token, catalog_url, args.repeats).items()})
            figures[size] = row
            print(f"{backend}: {size} vehicles: " + ", ".join(f"{k} {v:.1f} ms" for k, v in row.items()), flush=True)
        slopes = exponents(sizes, figures)
        largest = sizes[-1]
        over = {k: v for k, v in figures[largest].items() if v > GOAL_MS}
        steep = {k: s for k, s in slopes.items() if any(x is not None and x > GOAL_EXPONENT for x in s.values())}
        return {"built": builds, "figures_ms": figures, "exponents": slopes,
                "over_goal_at_largest": over, "steeper_than_linear": steep}
    finally:
        os.environ.pop("MAGCAL_CATALOG_URL", None)
        if saved is not None:
            os.environ["MAGCAL_CATALOG_URL"] = saved


def print_table(result: dict) -> None:
    """The README's table: each figure at each size and backend, and its exponent first to last."""
    sizes = result["sizes"]
    for backend, r in result["backends"].items():
        print(f"\n{backend}: median ms at {', '.join(map(str, sizes))} vehicles; growth exponent")
        for name in r["figures_ms"][sizes[0]]:
            values = "  ".join(f"{r['figures_ms'][n][name]:9.1f}" for n in sizes)
            slopes = "  ".join(f"{k} {v}" for k, v in r["exponents"][name].items())
            print(f"  {name:38s} {values}   {slopes}")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="5 and 20 vehicles, 3 versions, 5 trials (a smoke run)")
    p.add_argument("--sizes", type=int, nargs="+", help="vehicle counts, ascending [default 10 100 1000]")
    p.add_argument("--versions", type=int, help="coefficient versions per vehicle [default 20]")
    p.add_argument("--trials", type=int, help="trials per vehicle [default 100]")
    p.add_argument("--rows", type=int, help="rows per trial [default 200]")
    p.add_argument("--repeats", type=int, help="timed calls per figure (the median is reported) [default 5]")
    p.add_argument("--backends", nargs="+", choices=["duckdb", "postgres"], default=["duckdb", "postgres"],
                   help="catalog backends (postgres: a throw-away cluster started here) [default both]")
    args = p.parse_args(argv)
    quick = dict(sizes=[5, 20], versions=3, trials=5, rows=100, repeats=2)
    full = dict(sizes=[10, 100, 1000], versions=20, trials=100, rows=200, repeats=5)
    for key, value in (quick if args.quick else full).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    sizes = sorted(set(args.sizes))
    result = {"sizes": sizes, "versions_per_vehicle": args.versions, "trials_per_vehicle": args.trials,
              "rows_per_trial": args.rows, "repeats": args.repeats, "cpus": os.cpu_count(),
              "load_before": os.getloadavg(), "backends": {}}
    with tempfile.TemporaryDirectory(prefix="magcal-bench-fleet-") as tmp, contextlib.ExitStack() as stack:
        base = Path(tmp)
        for backend in args.backends:
            url = None
            if backend == "postgres":
                from tests.deploy.processes import postgres_server

                url = stack.enter_context(postgres_server(base / "pg")).replace("postgresql+asyncpg://",
                                                                                "postgresql://", 1)
            result["backends"][backend] = run_backend(backend, base, url, sizes, args)
    result["load_after"] = os.getloadavg()
    print_table(result)
    return result


if __name__ == "__main__":
    out = main()
    (REPO / "bench" / "out").mkdir(exist_ok=True)
    (REPO / "bench" / "out" / "fleet.json").write_text(json.dumps(out, indent=1, default=str))
