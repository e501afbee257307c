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
is the command's wall time minus them; its CPU time is reported beside it, since on a shared
machine the wall time is mostly waiting for a core. The CPU column counts every process the
command needs, read from /proc and getrusage (user + system):

- **ephemeral**: the command and every process it started and waited for — Prefect's
  temporary server among them (getrusage of the children); a process of its tree still
  running after it exited would be added from /proc and counted in ``*_left_running``;
- **up**: the command that hands itself over, plus what *all* of up's processes — its
  Prefect server, its worker, its command server and the fork that ran the command — spent
  while it ran: the CPU of up's process tree (/proc/<pid>/stat, each live process's own time
  plus that of the children it reaped) after the command minus before. up's idle rate (its
  tree's CPU per second with nothing to do, measured apart) is reported beside it, so the
  share that is up's background work is visible.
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


_TICKS_PER_S = os.sysconf("SC_CLK_TCK")


def _proc_stat() -> dict[int, tuple[int, float]]:
    """pid → (parent pid, CPU [s]: user + system of the process and of the children it reaped),
    for every process /proc shows (those that end while it is read are left out)."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        # After the command name: state, ppid, …; utime, stime, cutime, cstime are fields 14-17 of proc(5).
        out[int(entry)] = (int(fields[1]), sum(int(v) for v in fields[11:15]) / _TICKS_PER_S)
    return out


def tree_cpu_s(root_pid: int) -> float:
    """CPU [s] of a process and all its live descendants, each with the children it reaped:
    every CPU-second the tree spent is counted once (by the process, or by the parent that
    reaped it)."""
    stat = _proc_stat()
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in stat.items():
        children.setdefault(ppid, []).append(pid)
    total, todo = 0.0, [root_pid]
    while todo:
        pid = todo.pop()
        if pid in stat:
            total += stat[pid][1]
            todo += children.get(pid, [])
    return total


def _descendants(root_pid: int) -> set[int]:
    stat = _proc_stat()
    found, todo = set(), [root_pid]
    while todo:
        pid = todo.pop()
        kids = [p for p, (ppid, _) in stat.items() if ppid == pid and p not in found]
        found.update(kids)
        todo += kids
    return found


#: The `magcal up` process while it runs (its tree's CPU is counted for each command), and
#: the CPU its tree spends per second with nothing to do [s/s].
UP_PID: list[int] = []
#: Processes of an ephemeral command's tree still running after the command exited.
LEFT_RUNNING: list[int] = []


#: Whether each finished command was run by up's command server.
HANDED: list[bool] = []


def _timed(args: list[str], home: str) -> float:
    log = Path(home) / "up" / "logs" / "commands.log"
    log_before = len(log.read_text()) if log.exists() else 0
    cpu = _children_cpu_s()
    up_before = tree_cpu_s(UP_PID[0]) if UP_PID else 0.0
    t = time.perf_counter()
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(_command() + args, env=_env(home), stdout=subprocess.DEVNULL, stderr=err, text=True)
        tree: set[int] = set()
        while proc.poll() is None:  # the command's processes, to find any it left running
            tree |= _descendants(proc.pid)
            if time.perf_counter() - t > 900:
                proc.kill()
            time.sleep(0.2)
        elapsed = time.perf_counter() - t
        err.seek(0)
        stderr = err.read()
    pid = _handed_over_pid(log, log_before)
    if pid is not None:
        _wait_for_end(log, pid)  # reaped by the command server: its CPU is in the server's own figures
    stat = _proc_stat()
    left = [p for p in tree if p in stat]
    LEFT_RUNNING.append(len(left))
    own = _children_cpu_s() - cpu + sum(stat[p][1] for p in left)
    CPU_S.append(own + ((tree_cpu_s(UP_PID[0]) - up_before) if UP_PID else 0.0))
    HANDED.append(pid is not None)
    if proc.returncode not in (0, 1):  # 1: a rejected calibration is still a calibration
        raise RuntimeError(f"magcal {' '.join(args)} exited {proc.returncode}: {stderr[-1500:]}")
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


def _wait_for_end(log: Path, pid: str) -> float:
    """Wait until `up`'s command server logs that the fork ``pid`` ended (it has reaped it);
    returns the fork's own CPU time as the log gives it [s]."""
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        for line in log.read_text().splitlines():
            if f"pid {pid} ended: " in line:
                return float(line.rsplit(", ", 1)[1].split()[0])
        time.sleep(0.2)
    raise RuntimeError(f"the command server's log {log} does not say when pid {pid} ended")


def _idle_rate_cpu_s_per_s(root_pid: int, seconds: float = 10.0) -> float:
    """CPU per second of a process tree left alone [s/s]."""
    before, t = tree_cpu_s(root_pid), time.perf_counter()
    time.sleep(seconds)
    return (tree_cpu_s(root_pid) - before) / (time.perf_counter() - t)


def _numerics_s(home: str) -> tuple[float, float]:
    """Load the trials and run the numerics the flow runs, in this process: (wall, CPU) [s],
    best of two."""
    from calibration.method import calibrate_both
    from fleet.run_inputs import calibration_settings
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
        UP_PID.append(up.pid)
        figures["up_idle_cpu_s_per_s"] = round(_idle_rate_cpu_s_per_s(up.pid), 3)
        with_up = [_timed(["calibrate", "--vehicle", "AUV-01", "--tolerance-nt", next(tolerance)], home)
                   for _ in range(n)]
        up_cpu = CPU_S[-n:]
        if not all(HANDED[-n:]):
            raise RuntimeError("with magcal up running, calibrate did not run in its command server")
        figures["up_runs_in_command_server"] = n
        print(f"   with up:   {', '.join(f'{s:.1f}' for s in with_up)} s")
    finally:
        UP_PID.clear()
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
        # Every process the command needs (module docstring): with up, up's whole tree meanwhile.
        figures[f"{name}_calibrate_cpu_s"] = [round(s, 2) for s in cpu]
        figures[f"{name}_fixed_cpu_s"] = round(sorted(cpu)[len(cpu) // 2] - figures["numerics_in_process_cpu_s"], 2)
    figures["processes_left_running_by_a_command"] = max(LEFT_RUNNING)
    figures["load_average_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(figures, indent=1))
    return figures


if __name__ == "__main__":
    main()
