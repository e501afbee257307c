"""Benchmark: ingest of a trial log (CSV and Parquet) against pyarrow's bare read of the same file.

Writes a simulated trial of ``--rows`` samples (default 3.6 million, about 0.5 GB of CSV) as CSV
and as Parquet in a temporary folder, then measures, each in a fresh subprocess so that the
figures do not share caches or memory:

- the floor: ``pyarrow.csv.read_csv`` / ``pyarrow.parquet.read_table`` of the whole file;
- ``Store.trials.ingest_file`` of the same file into an empty store (read, check, write zstd Parquet,
  catalogue);
- for Parquet also a file that is not in the stored form (snappy, float seconds), which has to
  be re-encoded;
- CSV as real tools write it (issue 15): ``pyarrow.csv.write_csv`` of a table with nanosecond
  UTC times and an extra column (``2021-06-01 14:00:00.000000000Z``, ``water_temp_c``), DuckDB's
  ``COPY … TO`` (``2021-06-01 14:00:00+00``), and the pyarrow file gzip- and zstd-compressed
  (``.csv.gz``, ``.csv.zst``; the bare read decompresses them too).

Peak memory is the child's peak resident set during the measured call: the high-water mark is
reset just before the call (``echo 5 > /proc/self/clear_refs``) and read after it (``VmHWM`` in
``/proc/self/status``; this is what ``resource.getrusage(...).ru_maxrss`` reports, without the
part inherited from the parent across fork). It is shown with the resident set just before the
call (interpreter, pyarrow, duckdb), so the difference is what the call added.

Run ``python bench/bench_ingest.py`` (``--quick`` for a smoke run of 100 000 rows, or ``--rows N``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: Rows of the measured trial: the issue's 1 h spin + 10 h run at 100 Hz, and the smoke size.
FULL_ROWS, QUICK_ROWS = 3_600_000, 100_000


def write_trial(path_csv: Path, path_parquet: Path, path_parquet_other: Path, rows: int, seed: int = 0) -> None:
    """A simulated spin-and-run trial at 100 Hz with realistic precision per column."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    from storage.schema import TRIAL_SCHEMA

    rng = np.random.default_rng(seed)
    t = 1_622_541_600.0 + np.arange(rows) * 0.01
    yaw = np.mod(np.arange(rows) * 0.05, 360.0)
    psi = np.radians(yaw)
    columns = {
        "time": np.round(t, 2),
        "mag_x": np.round(-1865 + 2500 * np.cos(psi) + rng.normal(0, 5, rows), 1),
        "mag_y": np.round(1385 - 2500 * np.sin(psi) + rng.normal(0, 5, rows), 1),
        "mag_z": np.round(-903 + 4000 + rng.normal(0, 5, rows), 1),
        "roll_deg": np.round(55 * np.sin(np.arange(rows) * 0.001), 2),
        "pitch_deg": np.round(10 * np.sin(np.arange(rows) * 0.0007), 2),
        "lat_deg": np.round(36.57 + np.arange(rows) * 1e-8, 7),
        "lon_deg": np.round(49.74 + np.arange(rows) * 1e-8, 7),
        "depth_m": np.round(np.abs(rng.normal(2, 1, rows)), 2),
        "gps_valid": (np.arange(rows) % 1000) < 50,
        "gps_course_deg": np.round(yaw, 1),
        "gps_speed_mps": np.round(np.abs(rng.normal(1.5, 0.1, rows)), 2),
        "yaw_deg": np.round(yaw, 1),
    }
    table = pa.table(columns)
    pcsv.write_csv(table, path_csv)
    stored = table.set_column(0, "time", pa.array(np.rint(t * 1e6).astype("int64")).cast(TRIAL_SCHEMA.field("time").type))
    pq.write_table(stored.cast(TRIAL_SCHEMA), path_parquet, compression="zstd")
    pq.write_table(table, path_parquet_other, compression="snappy")


def write_real_tool_inputs(path_csv: Path, folder: Path) -> dict[str, Path]:
    """The same trial as real tools write it: pyarrow's write_csv of a table with ns UTC times and
    an extra column, DuckDB's COPY of that table, and the pyarrow file as .csv.gz and .csv.zst."""
    import duckdb
    import numpy as np
    import pyarrow as pa
    import pyarrow.csv as pcsv

    table = pcsv.read_csv(path_csv)
    times_ns = np.rint(table.column("time").to_numpy() * 1e6).astype("int64") * 1000
    table = table.set_column(0, "time", pa.array(times_ns, pa.timestamp("ns", tz="UTC")))
    table = table.append_column("water_temp_c", pa.array(np.round(12 + np.arange(table.num_rows) % 500 * 0.01, 2)))
    paths = {"csv (pyarrow write_csv)": folder / "pyarrow.csv", "csv (duckdb COPY)": folder / "duckdb.csv",
             "csv.gz": folder / "pyarrow.csv.gz", "csv.zst": folder / "pyarrow.csv.zst"}
    pcsv.write_csv(table, paths["csv (pyarrow write_csv)"])
    con = duckdb.connect()
    con.execute("SET TimeZone = 'UTC'")
    con.register("src", table)
    con.execute(f"COPY (SELECT * FROM src) TO '{paths['csv (duckdb COPY)']}' (HEADER, DELIMITER ',')")
    con.close()
    for name, codec in (("csv.gz", "gzip"), ("csv.zst", "zstd")):
        with pa.CompressedOutputStream(str(paths[name]), codec) as out:
            pcsv.write_csv(table, out)
    return paths


def _status_kb(field: str) -> int:
    for line in open("/proc/self/status"):
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"{field} not in /proc/self/status")


def _child(mode: str, path: str, home: str) -> dict:
    """Runs in a subprocess: one measurement, printed as JSON."""
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    from storage.store import Store

    store = Store.open(home) if mode.startswith("ingest") else None
    before = _status_kb("VmRSS")
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # reset VmHWM to the current resident set
    cpu0 = _cpu_s()
    t0 = time.perf_counter()
    if mode == "read_csv":
        rows = pcsv.read_csv(path).num_rows
    elif mode == "read_parquet":
        rows = pq.read_table(path).num_rows
    else:
        rows = store.trials.ingest_file(path, vehicle_id="BENCH-01", kind="calibration", units="counts").n_rows
    seconds = time.perf_counter() - t0
    cpu = _cpu_s() - cpu0
    peak = _status_kb("VmHWM")
    return {"mode": mode, "rows": rows, "seconds": seconds, "cpu_s": cpu, "peak_rss_mb": peak / 1024,
            "before_rss_mb": before / 1024}


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _measure(mode: str, path: Path, home: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, __file__, "--child", mode, str(path), str(home)], env=env, cwd=REPO,
                         capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{mode} failed: {out.stderr.strip()[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=None, help="samples in the trial [default 3.6 M]")
    parser.add_argument("--quick", action="store_true", help=f"a smoke run of {QUICK_ROWS:,} rows")
    parser.add_argument("--dir", default=None, help="working folder [default: a temporary one]")
    parser.add_argument("--child", nargs=3, metavar=("MODE", "PATH", "HOME"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        result = _child(*args.child)
        print(json.dumps(result))
        return result
    if args.rows is None:
        args.rows = QUICK_ROWS if args.quick else FULL_ROWS

    sys.path.insert(0, str(REPO))
    with tempfile.TemporaryDirectory(dir=args.dir, prefix="magcal-bench-") as tmp:
        tmp = Path(tmp)
        csv_path, pq_path, pq_other = tmp / "trial.csv", tmp / "trial.parquet", tmp / "trial-snappy.parquet"
        t0 = time.perf_counter()
        write_trial(csv_path, pq_path, pq_other, args.rows)
        print(f"wrote {args.rows:,} rows in {time.perf_counter() - t0:.1f} s: CSV {csv_path.stat().st_size / 1e6:.0f} MB, "
              f"Parquet {pq_path.stat().st_size / 1e6:.0f} MB (zstd), {pq_other.stat().st_size / 1e6:.0f} MB (snappy)")
        figures = {"rows": args.rows, "csv_mb": csv_path.stat().st_size / 1e6,
                   "parquet_mb": pq_path.stat().st_size / 1e6, "cases": {}}
        cases = [("csv", "read_csv", csv_path), ("parquet", "read_parquet", pq_path),
                 ("parquet (re-encode)", "read_parquet", pq_other)]
        cases += [(name, "read_csv", path) for name, path in write_real_tool_inputs(csv_path, tmp).items()]
        for i, (name, floor_mode, path) in enumerate(cases):
            floor = _measure(floor_mode, path, tmp / f"unused-{i}")
            ingest = _measure("ingest", path, tmp / f"home-{i}")
            figures["cases"][name] = {
                "floor_s": floor["seconds"], "ingest_s": ingest["seconds"],
                "ratio": ingest["seconds"] / floor["seconds"],
                "floor_cpu_s": floor["cpu_s"], "ingest_cpu_s": ingest["cpu_s"],
                "cpu_ratio": ingest["cpu_s"] / floor["cpu_s"],
                "floor_rows_per_s": args.rows / floor["seconds"], "ingest_rows_per_s": args.rows / ingest["seconds"],
                "floor_peak_rss_mb": floor["peak_rss_mb"], "ingest_peak_rss_mb": ingest["peak_rss_mb"],
                "floor_added_mb": floor["peak_rss_mb"] - floor["before_rss_mb"],
                "ingest_added_mb": ingest["peak_rss_mb"] - ingest["before_rss_mb"],
            }
        print(f"\n{'input':<25}{'pyarrow read':>14}{'ingest':>10}{'ratio':>7}{'cpu ratio':>10}{'ingest rows/s':>15}"
              f"{'read peak MB':>14}{'ingest peak MB':>16}")
        for name, c in figures["cases"].items():
            print(f"{name:<25}{c['floor_s']:>12.2f} s{c['ingest_s']:>8.2f} s{c['ratio']:>7.2f}{c['cpu_ratio']:>10.2f}"
                  f"{c['ingest_rows_per_s']:>15,.0f}{c['floor_peak_rss_mb']:>8.0f} (+{c['floor_added_mb']:.0f})"
                  f"{c['ingest_peak_rss_mb']:>9.0f} (+{c['ingest_added_mb']:.0f})")
        print("ratio: wall-clock time of the ingest / of the bare read; cpu ratio: the same for user+sys CPU time")
        print("peak MB: resident set high-water mark during the call (VmHWM); (+n): above the resident set before it")
    return figures


if __name__ == "__main__":
    main()
