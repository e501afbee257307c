"""Benchmark: the fixed cost of one calibration, submitted to ``magcal up``'s worker or run in its
own process.

A small trial set (``magcal simulate`` at 2 Hz: a 600 s spin test, an out-and-back, a
validation survey; ~13 k samples) is ingested into a temporary store. Then, each run a new
process as a user starts it (PREFECT_API_URL unset), with a new ``--tolerance-nt`` (20,
20.0001, …: new input keys, so every run really calibrates, with identical numerics):

- **ephemeral**: ``magcal calibrate`` with no ``up``: Prefect starts its temporary server
  inside the command;
- **submitted**: ``magcal calibrate`` with ``magcal up`` running, as a user runs it: the command
  checks the request, creates the run and hands the flow to up's worker
  (:func:`pipelines.automation.calibrate_and_follow`), then follows the run in the store until
  it ends (up's start-up is timed apart, not counted);
- **own process**: ``magcal -v calibrate`` with ``magcal up`` running: ``-v`` keeps the flow in
  the command's process, on up's Prefect server.

The *fixed cost* of a run is its caller's wall time minus the calibration's own compute, as the
run recorded it: the sum of its steps' durations (sphere fit … coefficients), read from the store.
Its CPU time is reported beside it, since on a shared machine the wall time is mostly waiting for
a core. The CPU column counts every process a run needs (/proc and getrusage, user + system):
the caller and every process it started and waited for (Prefect's temporary server among them,
for ephemeral); with ``up``, the CPU *all* of up's processes — its Prefect server, its worker and
the processes the worker starts, the API, the watcher — spent meanwhile (up's process tree after
the run minus before). up's idle rate (its tree's CPU per second with nothing to do, measured
apart) is reported beside it. For a submitted run the wall time is also split: the caller's
start (imports, the request's checks, the new run, the submission) → the first step's start in
the worker → the last step → the caller's end.

    python -m bench up
    python -m bench.bench_up --quick     # one run of each
"""

from __future__ import annotations

import datetime as _dt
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


def _idle_rate_cpu_s_per_s(root_pid: int, seconds: float = 10.0) -> float:
    """CPU per second of a process tree left alone [s/s]."""
    before, t = tree_cpu_s(root_pid), time.perf_counter()
    time.sleep(seconds)
    return (tree_cpu_s(root_pid) - before) / (time.perf_counter() - t)


def _timed(args: list[str], home: str, up_pid: int | None, ok=(0, 1)) -> dict:
    """Run one caller to its end: its wall time, the CPU of every process it needed, its stdout
    and the processes of its tree still running after it."""
    cpu = _children_cpu_s()
    up_before = tree_cpu_s(up_pid) if up_pid else 0.0
    started_at = time.time()
    t = time.perf_counter()
    with tempfile.TemporaryFile("w+") as err, tempfile.TemporaryFile("w+") as out:
        proc = subprocess.Popen(args, env=_env(home), stdout=out, stderr=err, text=True)
        tree: set[int] = set()
        while proc.poll() is None:  # the caller's processes, to find any it left running
            tree |= _descendants(proc.pid)
            if time.perf_counter() - t > 900:
                proc.kill()
            time.sleep(0.2)
        wall = time.perf_counter() - t
        err.seek(0)
        out.seek(0)
        stderr, stdout = err.read(), out.read()
    stat = _proc_stat()
    left = [p for p in tree if p in stat]
    own = _children_cpu_s() - cpu + sum(stat[p][1] for p in left)
    if proc.returncode not in ok:  # 1 from `magcal calibrate`: a rejected calibration is still a calibration
        raise RuntimeError(f"{' '.join(args[-4:])} exited {proc.returncode}: {stderr[-1500:]}")
    return {"wall_s": wall, "cpu_s": own + ((tree_cpu_s(up_pid) - up_before) if up_pid else 0.0),
            "stdout": stdout, "stderr": stderr, "left_running": len(left), "started_at": started_at,
            "ended_at": started_at + wall}


def _run_steps(home: str, run_id: str) -> list[dict]:
    from storage.store import Store

    return Store.open(home).runs.get(run_id)["steps"]


def _steps_s(steps: list[dict]) -> float:
    """The calibration's own compute as its run recorded it [s]: the sum of its steps' durations."""
    return sum(float(s["duration_s"] or 0.0) for s in steps)


def _at(iso: str) -> float:
    return _dt.datetime.fromisoformat(iso.replace("Z", "+00:00")).timestamp()


def calibrate_in_process(home: str, tolerance: str, up_pid: int | None) -> dict:
    """``magcal calibrate`` running the flow in its own process: with no ``up`` (Prefect's
    temporary server inside the command), or with ``up`` and ``-v`` (on up's Prefect server:
    ``-v`` keeps a command in its own process, docs/running.md)."""
    verbose = ["-v"] if up_pid else []
    run = _timed(_command() + verbose + ["calibrate", "--vehicle", "AUV-01", "--tolerance-nt", tolerance, "--json"],
                 home, up_pid)
    if up_pid and "submitted calibrate to the worker" in run["stderr"]:
        raise RuntimeError("magcal -v calibrate was submitted: the own-process case did not run in its process")
    steps = _run_steps(home, json.loads(run["stdout"])["run_id"])
    return dict(run, steps_s=_steps_s(steps), fixed_s=run["wall_s"] - _steps_s(steps))


def calibrate_submitted(home: str, tolerance: str, up_pid: int) -> dict:
    """``magcal calibrate`` with up running: submitted to up's worker and followed in the store;
    and where its wall time went (the caller's start to the first step, the steps, the last step
    to the caller's end)."""
    run = _timed(_command() + ["calibrate", "--vehicle", "AUV-01", "--tolerance-nt", tolerance, "--json"],
                 home, up_pid)
    if "submitted calibrate to the worker" not in run["stderr"]:
        raise RuntimeError(f"magcal calibrate with up running was not submitted: {run['stderr'][-1500:]}")
    steps = _run_steps(home, json.loads(run["stdout"])["run_id"])
    first = _at(steps[0]["recorded_at"]) - float(steps[0]["duration_s"] or 0.0)
    last = _at(steps[-1]["recorded_at"])
    split = {"caller_start_to_first_step_s": first - run["started_at"], "steps_span_s": last - first,
             "last_step_to_caller_end_s": run["ended_at"] - last}
    lines = [line for line in run["stderr"].splitlines() if line.startswith("magcal: ")]
    return dict(run, steps_s=_steps_s(steps), fixed_s=run["wall_s"] - _steps_s(steps), split=split,
                lines=len(lines))


def _start_up(home: str, work: str) -> tuple[subprocess.Popen, float, object]:
    log = open(Path(work) / "up.log", "wb")
    t = time.perf_counter()
    up = subprocess.Popen(_command() + ["up", "--port", str(_free_port()), "--no-prefect-ui"], env=_env(home),
                          stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    service = Path(home) / "up" / "service.json"
    while not service.exists():
        if up.poll() is not None or time.perf_counter() - t > 600:
            raise RuntimeError(f"magcal up did not start: {(Path(work) / 'up.log').read_text()[-1500:]}")
        time.sleep(0.5)
    return up, time.perf_counter() - t, log


def _stop_up(up: subprocess.Popen, log) -> None:
    up.send_signal(signal.SIGTERM)
    try:
        up.wait(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(up.pid, signal.SIGKILL)
    log.close()


def _walls(done: list[dict]) -> str:
    return ", ".join(f"{r['wall_s']:.1f}" for r in done)


def _median(values: list[float]) -> float:
    return sorted(values)[len(values) // 2]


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
    figures: dict = {"rate_hz": RATE_HZ, "runs_each": n, "cores": os.cpu_count()}
    figures["floor_trials_command_s"] = round(min(_timed(_command() + ["trials"], home, None)["wall_s"]
                                                  for _ in range(3)), 2)
    runs = {"ephemeral": [calibrate_in_process(home, next(tolerance), None) for _ in range(n)]}
    print(f"   ephemeral:    {_walls(runs['ephemeral'])} s")
    up, up_start_s, log = _start_up(home, work)
    try:
        figures["up_start_s"] = round(up_start_s, 1)
        figures["up_idle_cpu_s_per_s"] = round(_idle_rate_cpu_s_per_s(up.pid), 3)
        # The first submitted run after up starts is timed too: nothing of the worker is warm before it.
        runs["submitted"] = [calibrate_submitted(home, next(tolerance), up.pid) for _ in range(n)]
        print(f"   submitted:    {_walls(runs['submitted'])} s")
        runs["own_process"] = [calibrate_in_process(home, next(tolerance), up.pid) for _ in range(n)]
        print(f"   own process:  {_walls(runs['own_process'])} s")
    finally:
        _stop_up(up, log)
    for name, done in runs.items():
        figures[f"{name}_wall_s"] = [round(r["wall_s"], 2) for r in done]
        figures[f"{name}_steps_s"] = [round(r["steps_s"], 2) for r in done]
        figures[f"{name}_fixed_cost_s"] = round(_median([r["fixed_s"] for r in done]), 2)
        # Every process the run needs (module docstring): with up, up's whole tree meanwhile.
        figures[f"{name}_cpu_s"] = [round(r["cpu_s"], 2) for r in done]
        figures[f"{name}_fixed_cpu_s"] = round(_median([r["cpu_s"] - r["steps_s"] for r in done]), 2)
    for part in runs["submitted"][0]["split"]:
        figures[f"submitted_{part}"] = round(_median([r["split"][part] for r in runs["submitted"]]), 2)
    figures["submitted_progress_lines"] = runs["submitted"][0]["lines"]
    for name, done in runs.items():  # a caller's processes still running after it exited (none expected)
        figures[f"{name}_processes_left_running"] = max(r["left_running"] for r in done)
    figures["load_average_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(figures, indent=1))
    return figures


if __name__ == "__main__":
    main()
