"""Benchmark: the orchestration overhead of the calibration flow against the same numerics called directly.

A 1-hour 100 Hz spin test and a 10-hour 100 Hz out-and-back run (3.6 M samples), ingested into
a temporary store as Parquet (``Store.trials.ingest_table``). Timed in the same process, each twice,
the best of the two reported:

- direct: ``Store.trials.load`` of both trials + ``calibration.method.calibrate_both`` with the
  same MAGCAL_MODELS as the flow (the paper's method, the full model, the choice; the
  validation on the out-and-back run itself, as in the flow without a validation trial) — the
  very numerics the flow's tasks run;
- flow: ``pipelines.flows.calibrate`` through Prefect (each task reads its trial from
  the store once per run, records its step, the version is stored, the artifacts made).

Prefect's backend is started before the timing (the ephemeral server, 10-16 s, excluded and
reported apart); a second flow run on the same inputs would be a no-op, so each flow run uses
a fresh tolerance (20 nT and 20.0001 nT: new input keys, identical numerics).

    python -m bench pipeline
    python -m bench.bench_pipeline --quick      # smoke: 10 min spin + 25 min out-and-back at 10 Hz, once each
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

RATE_HZ = 100.0


def _table(trial):
    import pyarrow as pa
    cols = trial.to_columns()
    arrays = {k: pa.array(v) for k, v in cols.items()}
    arrays["time"] = pa.array((cols["time"] * 1e6).astype("int64"), type=pa.timestamp("us", tz="UTC"))
    return pa.table(arrays)


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    quick = "--quick" in argv
    # The smoke size: the shortest out-and-back the simulator makes (> 1222 s), 10 Hz, one run each.
    spin_h, run_h, rate_hz, repeats = (600 / 3600, 1500 / 3600, 10.0, 1) if quick else (1.0, 10.0, RATE_HZ, 2)
    from pipelines import _env  # noqa: F401
    os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")

    from calibration.method import calibrate_both
    from calibration.simulate import TrialSettings, axis_aligned_truth, simulate_out_and_back, simulate_spin_test
    from config.settings import get_settings
    from storage.store import Store

    settings = TrialSettings(seed=11, rate_hz=rate_hz, site_anomaly_ned_nT=(150.0, -100.0, 300.0))
    truth = axis_aligned_truth()
    t = time.perf_counter()
    spin = simulate_spin_test(truth, settings, duration_s=spin_h * 3600.0)
    run = simulate_out_and_back(truth, settings, duration_s=run_h * 3600.0, t0_s=spin.trial.time_s[-1] + 3600)
    simulate_s = time.perf_counter() - t
    home = tempfile.mkdtemp(prefix="magcal-bench-")
    store = Store.open(home)
    t = time.perf_counter()
    cal_id = store.trials.ingest_table(_table(spin.trial), vehicle_id="AUV-B", kind="calibration").trial_id
    oab_id = store.trials.ingest_table(_table(run.trial), vehicle_id="AUV-B", kind="out_and_back").trial_id
    ingest_s = time.perf_counter() - t
    del spin, run

    calibration_settings = get_settings().calibration_settings()
    models = get_settings().models
    direct = []
    for _ in range(repeats):
        t = time.perf_counter()
        result = calibrate_both(store.trials.load(cal_id), store.trials.load(oab_id), None, calibration_settings,
                                models=models)
        direct.append(time.perf_counter() - t)
    direct_s = min(direct)

    from prefect import flow

    @flow(persist_result=False)
    def warm_up():
        return 1

    t = time.perf_counter()
    warm_up()  # starts the ephemeral backend (or connects to PREFECT_API_URL's server)
    startup_s = time.perf_counter() - t

    from pipelines.flows import calibrate
    flow_times, outcome = [], None
    for tolerance in (20.0, 20.0001)[:repeats]:
        t = time.perf_counter()
        outcome = calibrate("swing", "AUV-B", cal_id, oab_id, None, tolerance_nt=tolerance, home=home)
        flow_times.append(time.perf_counter() - t)
    flow_s = min(flow_times)
    ratio = flow_s / direct_s
    figures = {
        "out_and_back_samples": int(store.trials.get(oab_id).n_rows), "spin_samples": int(store.trials.get(cal_id).n_rows),
        "simulate_s": round(simulate_s, 2), "ingest_s": round(ingest_s, 2),
        "prefect_backend": os.environ.get("PREFECT_API_URL") or "ephemeral",
        "prefect_startup_s_excluded": round(startup_s, 2),
        "direct_s": round(direct_s, 3), "direct_runs_s": [round(x, 3) for x in direct],
        "flow_s": round(flow_s, 3), "flow_runs_s": [round(x, 3) for x in flow_times],
        "overhead_ratio": round(ratio, 3), "overhead_pct": round(100 * (ratio - 1), 1),
        "target_overhead_pct": 20.0, "status": outcome["status"], "models": models,
        "direct_chosen_model": result.chosen,
    }
    print(f"{figures['out_and_back_samples']} + {figures['spin_samples']} samples, models={models}: direct "
          f"(load + calibrate_both) "
          f"{direct_s:.2f} s, calibrate through Prefect {flow_s:.2f} s → ratio {ratio:.3f} "
          f"(overhead {100 * (ratio - 1):.1f} %, target < 20 %); Prefect start-up {startup_s:.1f} s excluded")
    import shutil
    shutil.rmtree(home, ignore_errors=True)
    return figures


if __name__ == "__main__":
    import json
    print(json.dumps(main(), indent=1))
