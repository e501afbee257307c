"""Benchmark: the marginal cost per sample of `magcal calibrate`, against a floor, in one run.

Two stores, each with the same 10-minute 100 Hz spin test and an out-and-back run of 1 h or
10 h at 100 Hz (0.36 M and 3.6 M samples), ingested as Parquet through the store's own API.
In the same run, alternating the sizes:

- command: ``magcal calibrate --vehicle AUV-M`` as a user runs it, in its own process, on a
  Prefect server the benchmark starts once (``PREFECT_API_URL``), so that the temporary
  server's 10-16 s start-up, the same for both sizes, does not blur the difference;
- floor: in its own process, pyarrow reading the run's Parquet file plus one vectorised
  heading pass over it (field, levelling, heading: eq. 18, 23, 8) — the least any calibration
  of those samples must do.

The marginal cost is what the extra samples cost: ``(command(10 h) − command(1 h)) /
(floor(10 h) − floor(1 h))``, each the median of its repeats. Goal (issue 28): ≤ 10×, 5× as
the aim. Each repeat uses a new ``--tolerance-nt`` (20, 20.0001, …): identical numerics, new
input keys, so no repeat is answered by the version of the one before.

    python -m bench marginal
    python -m bench.bench_marginal --quick     # smoke: 0.4 h and 0.8 h at 10 Hz, once each
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VEHICLE = "AUV-M"

_FLOOR = r"""
import sys, time, json
import numpy as np, pyarrow.parquet as pq
from calibration.frames import heading_mag_rad
t = time.perf_counter()
table = pq.read_table(sys.argv[1])
mag = np.column_stack([table.column(c).to_numpy() for c in ("mag_x", "mag_y", "mag_z")])
roll = np.radians(table.column("roll_deg").to_numpy())
pitch = np.radians(table.column("pitch_deg").to_numpy())
bias, scale = np.array([-1800.0, 1400.0, -5100.0]), np.array([0.2, 0.1, 0.26])
psi = heading_mag_rad((mag - bias) / scale, roll, pitch)
print(json.dumps({"seconds": time.perf_counter() - t, "rows": int(psi.size)}))
"""


def _env(home: str, api_url: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    env.update(MAGCAL_HOME=home, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1")
    if api_url:
        env["PREFECT_API_URL"] = api_url
    return env


def _magcal() -> list[str]:
    script = Path(sys.executable).with_name("magcal")
    return [str(script)] if script.exists() else [sys.executable, "-m", "services.cli"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_prefect(prefect_home: str) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    env = dict(os.environ, PREFECT_HOME=prefect_home, PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1")
    proc = subprocess.Popen([sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1", "--port",
                             str(port)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}/api"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"prefect server start exited with {proc.returncode}")
        try:
            with urllib.request.urlopen(url + "/health", timeout=2) as r:
                if r.status == 200:
                    return proc, url
        except OSError:
            time.sleep(0.5)
    proc.terminate()
    raise RuntimeError("the Prefect server did not answer /api/health within 180 s")


def _store(base: Path, name: str, spin, run_h: float, rate_hz: float) -> tuple[str, Path]:
    from calibration.simulate import TrialSettings, axis_aligned_truth, simulate_out_and_back
    from storage.store import Store

    from bench.bench_pipeline import _table

    settings = TrialSettings(seed=11, rate_hz=rate_hz, site_anomaly_ned_nT=(150.0, -100.0, 300.0))
    run = simulate_out_and_back(axis_aligned_truth(), settings, duration_s=run_h * 3600.0,
                                t0_s=spin.time_s[-1] + 3600)
    home = base / name
    store = Store.open(home)
    store.trials.ingest_table(_table(spin), vehicle_id=VEHICLE, kind="calibration")  # the simulator's counts
    record = store.trials.ingest_table(_table(run.trial), vehicle_id=VEHICLE, kind="out_and_back")
    return str(home), store.trials.path(record.trial_id)


def _calibrate_s(home: str, api_url: str, tolerance: float) -> float:
    t = time.perf_counter()
    proc = subprocess.run(_magcal() + ["calibrate", "--vehicle", VEHICLE, "--tolerance-nt", repr(tolerance)],
                          env=_env(home, api_url), capture_output=True, text=True, cwd=REPO)
    seconds = time.perf_counter() - t
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"magcal calibrate failed ({proc.returncode}): {proc.stderr.strip()[-1500:]}")
    return seconds


def _floor_s(path: Path) -> float:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", _FLOOR, str(path)], env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"the floor failed: {proc.stderr.strip()[-1500:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])["seconds"]


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    quick = "--quick" in argv
    (small_h, large_h), rate_hz, repeats = ((0.4, 0.8), 10.0, 1) if quick else ((1.0, 10.0), 100.0, 3)
    from calibration.simulate import TrialSettings, axis_aligned_truth, simulate_spin_test

    base = Path(tempfile.mkdtemp(prefix="magcal-bench-marginal-"))
    server = None
    try:
        spin = simulate_spin_test(axis_aligned_truth(), TrialSettings(seed=11, rate_hz=rate_hz), duration_s=600.0).trial
        sizes = {"small": _store(base, "small", spin, small_h, rate_hz), "large": _store(base, "large", spin, large_h,
                                                                                       rate_hz)}
        server, api_url = _start_prefect(str(base / "prefect"))
        # One calibration each before the timing: Prefect registers the flow and its tasks on a
        # new server once, which neither size should pay inside the figures.
        for home, _ in sizes.values():
            _calibrate_s(home, api_url, 19.9)
        command = {k: [] for k in sizes}
        floor = {k: [] for k in sizes}
        for i in range(repeats):
            for name, (home, path) in sizes.items():  # alternating: a load change hits both sizes
                command[name].append(_calibrate_s(home, api_url, 20.0 + i * 1e-4))
                floor[name].append(_floor_s(path))
    finally:
        if server is not None:
            server.terminate()
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                server.kill()
        shutil.rmtree(base, ignore_errors=True)
    med = {k: {"command_s": statistics.median(command[k]), "floor_s": statistics.median(floor[k])} for k in command}
    d_command = med["large"]["command_s"] - med["small"]["command_s"]
    d_floor = med["large"]["floor_s"] - med["small"]["floor_s"]
    ratio = d_command / d_floor if d_floor > 0 else None
    figures = {
        "rate_hz": rate_hz, "out_and_back_hours": [small_h, large_h], "spin_samples": int(spin.n_samples),
        "repeats": repeats, "command_runs_s": command, "floor_runs_s": floor, "medians": med,
        "marginal_command_s": round(d_command, 3), "marginal_floor_s": round(d_floor, 3),
        "marginal_ratio": None if ratio is None else round(ratio, 2), "target_ratio": 10.0, "aim_ratio": 5.0,
    }
    print(f"{'':<8}{'command [s]':>12}{'floor [s]':>11}")
    for k, h in zip(("small", "large"), (small_h, large_h)):
        print(f"{h:>5.1f} h {med[k]['command_s']:>12.2f}{med[k]['floor_s']:>11.3f}")
    if d_floor > 0:
        print(f"marginal: command {d_command:.2f} s against floor {d_floor:.3f} s → {ratio:.1f}× (goal ≤ 10×, aim 5×)")
    else:  # the smoke size: the floor's difference is within its noise
        print(f"marginal: command {d_command:.2f} s; the floor's difference ({d_floor:.3f} s) is within its noise "
              "at this size: no ratio")
    return figures


if __name__ == "__main__":
    print(json.dumps(main(), indent=1))
