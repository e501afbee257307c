"""Benchmark: the fixed cost of ``magcal calibrate`` with and without ``magcal up`` running.

A small trial set (``magcal simulate`` at 2 Hz: a 600 s spin test, an out-and-back, a
validation survey; ~13 k samples) is ingested into a temporary store. Then, each as a real
``magcal calibrate --vehicle AUV-01`` subprocess with PREFECT_API_URL unset, as a user runs it:

- **ephemeral**: no ``up``: Prefect starts its temporary server inside the command;
- **up**: ``magcal up`` is running on the store (its start-up is timed apart, not counted);
  the command hands itself to up's command server (services/up_commands.py), which runs it in
  a fork of a process that has Prefect, the numerics and the store imported, on up's Prefect
  server.

Each run uses a new ``--tolerance-nt`` (20, 20.0001, …): new input keys, so every run really
calibrates, with identical numerics. The numerics themselves (load the trials, the paper's
method and the full model, as the flow runs them) are timed in this process; the *fixed cost*
is the command's wall time minus them; its CPU time (user + system, with its subprocesses,
and with `up` the command server's fork that ran it, from that server's log) is reported beside it, since on a shared machine the wall time is mostly waiting for a core.
``magcal trials`` (Python start-up and imports, no
Prefect) is timed as the floor of any command.

    python -m bench up
    python -m bench.bench_up --quick     # one run of each
"""

from __future__ import annotations

import json
import os
import resource
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RATE_HZ = 2.0


def _command() -> list[str]:
    script = Path(sys.executable).parent / "magcal"
    return [str(script)] if script.exists() else [sys.executable, "-m", "services.cli"]


def _env(home: str) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    env.update(MAGCAL_HOME=home, OPENBLAS_NUM_THREADS=env.get("OPENBLAS_NUM_THREADS", "1"))
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: CPU seconds (user + system) of each finished command, in the order run: on a shared
#: machine the wall time is mostly waiting for a core, the CPU time is not.
CPU_S: list[float] = []


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


#: Whether each finished command was run by up's command server.
HANDED: list[bool] = []


def _timed(args: list[str], home: str) -> float:
    log = Path(home) / "up" / "logs" / "commands.log"
    log_before = len(log.read_text()) if log.exists() else 0
    cpu = _children_cpu_s()
    t = time.perf_counter()
    proc = subprocess.run(_command() + args, env=_env(home), capture_output=True, text=True, timeout=900)
    elapsed = time.perf_counter() - t
    pid = _handed_over_pid(log, log_before)
    CPU_S.append(_children_cpu_s() - cpu + (0.0 if pid is None else _command_server_cpu_s(log, pid)))
    HANDED.append(pid is not None)
    if proc.returncode not in (0, 1):  # 1: a rejected calibration is still a calibration
        raise RuntimeError(f"magcal {' '.join(args)} exited {proc.returncode}: {proc.stderr[-1500:]}")
    return elapsed


def _handed_over_pid(log: Path, log_before: int) -> str | None:
    """The pid of the fork of up's command server that ran the command just timed (its log says
    ``pid N runs magcal ...`` when it starts one); None when the command ran in its own process."""
    if not log.exists():
        return None
    for line in log.read_text()[log_before:].splitlines():
        if " runs magcal " in line:
            return line.split("pid ")[1].split()[0]
    return None


def _command_server_cpu_s(log: Path, pid: str) -> float:
    """The CPU time of the fork of `up`'s command server that ran the command (it is not a
    child of this process): from the server's log, where it writes each command's at its end."""
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        for line in log.read_text().splitlines():
            if f"pid {pid} ended: " in line:
                return float(line.rsplit(", ", 1)[1].split()[0])
        time.sleep(0.2)
    raise RuntimeError(f"the command server's log {log} does not say when pid {pid} ended")


def _numerics_s(home: str) -> tuple[float, float]:
    """Load the trials and run the numerics the flow runs, in this process: (wall, CPU) [s],
    best of two."""
    from calibration.method import calibrate_both
    from pipelines.runs import calibration_settings
    from config.settings import get_settings
    from storage.store import Store

    store = Store.open(home)
    chosen = store.trials.latest_set("AUV-01")
    best, best_cpu = float("inf"), float("inf")
    from calibration.reference import _igrf_ned_nT_at  # the IGRF cache, emptied: each run computes its fields once
    for _ in range(2):
        _igrf_ned_nT_at.cache_clear()
        t, cpu = time.perf_counter(), time.process_time()
        trials = {k: store.trials.load(v) for k, v in chosen.items()}
        calibrate_both(trials["calibration"], trials["out_and_back"], trials.get("validation"),
                       settings=calibration_settings(None), models=get_settings().models)
        best, best_cpu = min(best, time.perf_counter() - t), min(best_cpu, time.process_time() - cpu)
    return best, best_cpu


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    n = 1 if "--quick" in argv else 3
    work = tempfile.mkdtemp(prefix="magcal-bench-up-")
    home = str(Path(work) / "home")
    sample = str(Path(work) / "sample")
    subprocess.run(_command() + ["simulate", "-o", sample, "--rate-hz", f"{RATE_HZ:g}"], env=_env(home),
                   check=True, capture_output=True, timeout=600)
    for name, kind in (("spin.csv", "calibration"), ("run.csv", "out_and_back"), ("survey.csv", "validation")):
        subprocess.run(_command() + ["ingest", str(Path(sample) / name), "--vehicle", "AUV-01", "--kind", kind,
                                     "--units", "mG"], env=_env(home), check=True, capture_output=True, timeout=600)
    tolerance = iter(f"{20 + k * 1e-4:.4f}" for k in range(100))
    figures = {"rate_hz": RATE_HZ, "runs_each": n, "cores": os.cpu_count()}
    figures["floor_trials_command_s"] = round(min(_timed(["trials"], home) for _ in range(3)), 2)
    wall, cpu = _numerics_s(home)
    figures["numerics_in_process_s"], figures["numerics_in_process_cpu_s"] = round(wall, 2), round(cpu, 2)

    ephemeral = [_timed(["calibrate", "--vehicle", "AUV-01", "--tolerance-nt", next(tolerance)], home)
                 for _ in range(n)]
    ephemeral_cpu = CPU_S[-n:]
    print(f"   ephemeral: {', '.join(f'{s:.1f}' for s in ephemeral)} s")

    log = open(Path(work) / "up.log", "wb")
    t = time.perf_counter()
    up = subprocess.Popen(_command() + ["up", "--port", str(_free_port()), "--no-prefect-ui"], env=_env(home),
                          stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    service = Path(home) / "up" / "service.json"
    try:
        while not service.exists():
            if up.poll() is not None or time.perf_counter() - t > 600:
                raise RuntimeError(f"magcal up did not start: {(Path(work) / 'up.log').read_text()[-1500:]}")
            time.sleep(0.5)
        figures["up_start_s"] = round(time.perf_counter() - t, 1)
        with_up = [_timed(["calibrate", "--vehicle", "AUV-01", "--tolerance-nt", next(tolerance)], home)
                   for _ in range(n)]
        up_cpu = CPU_S[-n:]
        if not all(HANDED[-n:]):
            raise RuntimeError("with magcal up running, calibrate did not run in its command server")
        figures["up_runs_in_command_server"] = n
        print(f"   with up:   {', '.join(f'{s:.1f}' for s in with_up)} s")
    finally:
        up.send_signal(signal.SIGTERM)
        try:
            up.wait(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)
        log.close()
    numerics = figures["numerics_in_process_s"]
    for name, runs, cpu in (("ephemeral", ephemeral, ephemeral_cpu), ("up", with_up, up_cpu)):
        figures[f"{name}_calibrate_s"] = [round(s, 2) for s in runs]
        figures[f"{name}_calibrate_median_s"] = round(sorted(runs)[len(runs) // 2], 2)
        figures[f"{name}_fixed_cost_s"] = round(sorted(runs)[len(runs) // 2] - numerics, 2)
        # The command's own CPU (the ephemeral server is a subprocess of it, counted too).
        figures[f"{name}_calibrate_cpu_s"] = [round(s, 2) for s in cpu]
        figures[f"{name}_fixed_cpu_s"] = round(sorted(cpu)[len(cpu) // 2] - figures["numerics_in_process_cpu_s"], 2)
    figures["load_average_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(figures, indent=1))
    return figures


if __name__ == "__main__":
    main()
