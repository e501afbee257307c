"""The benchmarks compare like with like (issue 27 item 3).

- bench up's CPU figure counts every process a command needs: a process tree's CPU from /proc
  includes a child while it runs and after it is reaped (bench/bench_up.py ``tree_cpu_s``);
- bench api claims a PostgreSQL-vs-DuckDB ratio only when the load generator was not the
  bottleneck (``backend_ratio``);
- bench models fits magyc on the same trials as the other rows (``magyc_readings``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np

from bench.bench_api import NOT_THE_BOTTLENECK, backend_ratio
from bench.bench_models import TRIALS_HEADER, magyc_readings
from bench.bench_up import tree_cpu_s
from calibration.simulate import simulate_fleet_vehicle

#: A child that spends ~0.4 s of CPU, says so, then waits to be told to end.
BURN_THEN_WAIT = ("import sys, time\nt = time.process_time()\nwhile time.process_time() - t < 0.4:\n    pass\n"
                  "print('burnt', flush=True)\nsys.stdin.read()\n")


def test_a_process_tree_counts_its_child_while_it_runs_and_after_it_is_reaped():
    before = tree_cpu_s(os.getpid())
    child = subprocess.Popen([sys.executable, "-c", BURN_THEN_WAIT], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             text=True)
    try:
        assert child.stdout.readline().strip() == "burnt"
        deadline = time.monotonic() + 10  # /proc's tick counts lag the child's own clock a little
        while (running := tree_cpu_s(os.getpid()) - before) < 0.35:
            assert time.monotonic() < deadline, running
            time.sleep(0.05)
    finally:
        child.communicate("")
    after_reaping = tree_cpu_s(os.getpid()) - before
    assert after_reaping >= running - 0.02  # reaped: now in this process's children's time, not lost
    assert tree_cpu_s(2 ** 22 + 1) == 0.0  # no such process


def test_the_backend_ratio_is_claimed_only_when_the_floor_is_above_both():
    ratio, why = backend_ratio(4000.0, {"duckdb": 3000.0, "postgres": 2400.0})
    assert ratio == 0.8 and why.startswith("postgres / duckdb = 0.80")
    # ~70 req/s against a floor of 75: the generator set the rate (the README's old figure).
    ratio, why = backend_ratio(75.0, {"duckdb": 70.0, "postgres": 68.0})
    assert ratio is None and why.startswith("not claimed") and "75 req/s" in why
    at_limit = NOT_THE_BOTTLENECK * 3000.0
    assert backend_ratio(at_limit, {"duckdb": 3000.0, "postgres": 2000.0})[0] is not None
    assert backend_ratio(at_limit - 1.0, {"duckdb": 2000.0, "postgres": 3000.0})[0] is None


def test_magyc_sees_the_spin_test_and_the_run_as_the_other_rows_do():
    v = simulate_fleet_vehicle("BENCH-steel", preset="steel_hull", seed=0)
    spin, run = v.calibration.trial, v.out_and_back.trial
    readings = magyc_readings(spin, run)
    assert readings.shape == (spin.n_samples + run.n_samples, 3)
    np.testing.assert_array_equal(readings[:spin.n_samples], spin.mag)
    np.testing.assert_array_equal(readings[spin.n_samples:], run.mag)
    assert "magyc TWOSTEP / sphere / ellipsoid on the readings of both together" in TRIALS_HEADER
