"""Benchmark: full calibration (fit + back-stepping + swing + validation) at growing sizes.

A 1-hour, 100 Hz spin test (0.36 M samples) plus an out-and-back run of 1 h and 10 h at
100 Hz (0.36 M and 3.6 M samples): 0.72 M and 3.96 M samples in all, so the out-and-back run
grows ×10 but the samples the calibration processes ×5.5 — the scaling is stated on the total;
the validation is the out-and-back run itself (its surface segments), as the issue's "full
calibration" counts it. ``--quick`` (a smoke run): a 10-minute spin with runs of 0.5 h and 1 h. Each size runs in a fresh subprocess so that peak
memory is that run's alone: ``tracemalloc`` peak during a second, traced ``calibrate()``
(numpy reports its buffers to it; the timed run is untraced), and the process' ``ru_maxrss``
(including the simulated data themselves).

    python -m bench calibration          # 0.36 M and 3.6 M samples
    python -m bench.bench_calibration --quick
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

RATE_HZ = 100.0


def _one(duration_h: float, spin_s: float = 3600.0) -> dict:
    import resource
    import tracemalloc

    from calibration.method import calibrate
    from calibration.simulate import TrialSettings, axis_aligned_truth, simulate_out_and_back, simulate_spin_test

    settings = TrialSettings(seed=11, rate_hz=RATE_HZ, site_anomaly_ned_nT=(150.0, -100.0, 300.0))
    truth = axis_aligned_truth()
    t = time.perf_counter()
    spin = simulate_spin_test(truth, settings, duration_s=spin_s)
    run = simulate_out_and_back(truth, settings, duration_s=duration_h * 3600.0, t0_s=spin.trial.time_s[-1] + 3600)
    simulate_s = time.perf_counter() - t
    t = time.perf_counter()
    result = calibrate(spin.trial, run.trial)
    wall = time.perf_counter() - t
    # Memory in a second, traced run: tracing slows numpy's allocations, so not the timed one.
    tracemalloc.start()
    calibrate(spin.trial, run.trial)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "out_and_back_samples": run.trial.n_samples, "spin_samples": spin.trial.n_samples,
        "total_samples": run.trial.n_samples + spin.trial.n_samples,
        "simulate_s": round(simulate_s, 2), "calibrate_s": round(wall, 3),
        "calibrate_peak_MB": round(peak / 2**20, 1),
        "process_maxrss_MB": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "passes": len(result.backstep.result.passes) - 1, "final_step_nT": round(result.backstep.result.final_step_nT, 2),
        "gates_passed": result.passed,
    }


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "--one":
        print(json.dumps(_one(float(argv[1]), float(argv[2]) if len(argv) > 2 else 3600.0)))
        return {}
    quick = "--quick" in argv
    # The out-and-back run needs > 1222 s for its swing, turn and surfacing (simulate_out_and_back).
    hours, spin_s = ((0.5, 1.0), 600.0) if quick else ((1.0, 10.0), 3600.0)
    rows = []
    for h in hours:
        out = subprocess.run([sys.executable, "-m", "bench.bench_calibration", "--one", str(h), str(spin_s)],
                             capture_output=True, text=True)
        if out.returncode != 0:
            raise RuntimeError(f"the {h} h run failed: {out.stderr.strip()[-2000:]}")
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    print(f"{'spin':>9} {'out-and-back':>13} {'total':>9} {'calibrate s':>12} {'peak MB':>9} {'maxrss MB':>10} "
          f"{'passes':>7} {'step nT':>8}")
    for r in rows:
        print(f"{r['spin_samples']:>9} {r['out_and_back_samples']:>13} {r['total_samples']:>9} {r['calibrate_s']:>12.3f} "
              f"{r['calibrate_peak_MB']:>9.1f} {r['process_maxrss_MB']:>10.1f} {r['passes']:>7} {r['final_step_nT']:>8.2f}")
    small, large = rows[0], rows[-1]
    # Both sizes process the same spin test: the scaling is on the total samples calibrated.
    growth = {
        "total_samples_ratio": round(large["total_samples"] / small["total_samples"], 2),
        "out_and_back_samples_ratio": round(large["out_and_back_samples"] / small["out_and_back_samples"], 2),
        "time_ratio": round(large["calibrate_s"] / small["calibrate_s"], 2),
        "memory_ratio": round(large["calibrate_peak_MB"] / max(small["calibrate_peak_MB"], 1e-9), 2),
    }
    growth["time_per_total_sample_ratio"] = round(growth["time_ratio"] / growth["total_samples_ratio"], 2)
    growth["memory_per_total_sample_ratio"] = round(growth["memory_ratio"] / growth["total_samples_ratio"], 2)
    print(f"growth ×{growth['total_samples_ratio']} total samples (the out-and-back run ×"
          f"{growth['out_and_back_samples_ratio']}, the same spin test) → time ×{growth['time_ratio']}, peak memory ×"
          f"{growth['memory_ratio']} (per sample: time ×{growth['time_per_total_sample_ratio']}, memory ×"
          f"{growth['memory_per_total_sample_ratio']})")
    return {"rows": rows, "growth": growth, "quick": quick}


if __name__ == "__main__":
    main()
