"""Benchmark: generating the run report of a long calibration run (issue 6).

Simulates a 1-hour spin test and a 10-hour out-and-back run at 100 Hz (3.6 M samples, the core
issue's size) plus the validation survey, calibrates them, and then times the run report alone
— figures (decimated before plotting) and HTML — which must take under 10 s. The simulation
and the calibration are timed too, for context, but are not the report's cost.

Run ``python bench/bench_report.py`` (``--quick`` for a 1-hour run at 10 Hz). ``main(argv)``
returns the figures as a dict.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

#: The issue's budget for the report of the 3.6 M-sample run [s].
BUDGET_S = 10.0


def _max_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 1-hour run at 10 Hz (a smoke run)")
    parser.add_argument("--hours", type=float, default=None, help="out-and-back duration [h] (default 10)")
    parser.add_argument("--rate-hz", type=float, default=None, help="sample rate [Hz] (default 100)")
    parser.add_argument("--output", type=Path, default=None, help="also write the report to this HTML file")
    args = parser.parse_args(argv)

    from calibration.method import calibrate
    from calibration.simulate import (TrialSettings, axis_aligned_truth, simulate_out_and_back, simulate_spin_test,
                                      simulate_validation_survey)
    from reports import write_report
    from reports.run_report import run_figures, run_record_from_result, run_report_html

    hours = args.hours if args.hours is not None else (1.0 if args.quick else 10.0)
    rate = args.rate_hz if args.rate_hz is not None else (10.0 if args.quick else 100.0)
    spin_s = 600.0 if args.quick else 3600.0

    t = time.perf_counter()
    truth = axis_aligned_truth(vehicle_id="AUV-BENCH")
    settings = TrialSettings(seed=0, rate_hz=rate)
    t0 = settings.start_epoch_s + 7 * 3600.0
    spin = simulate_spin_test(truth, settings, duration_s=spin_s, t0_s=t0).trial
    oab = simulate_out_and_back(truth, settings, duration_s=hours * 3600.0, t0_s=float(spin.time_s[-1]) + 3600.0).trial
    val = simulate_validation_survey(truth, settings, t0_s=float(oab.time_s[-1]) + 3600.0).trial
    simulate_s = time.perf_counter() - t

    t = time.perf_counter()
    result = calibrate(spin, oab, val)
    calibrate_s = time.perf_counter() - t

    trials = {"calibration": spin, "out_and_back": oab, "validation": val}
    run = run_record_from_result(result, trials, vehicle_id="AUV-BENCH", run_id="bench")
    document = result.document(vehicle_id="AUV-BENCH", trials=run["inputs"])
    rss_before = _max_rss_mb()
    t, c = time.perf_counter(), time.process_time()
    html = run_report_html(run, trials, document=document)
    report_s, report_cpu_s = time.perf_counter() - t, time.process_time() - c

    t = time.perf_counter()
    pngs = run_figures(run, trials)
    figures_s = time.perf_counter() - t
    if args.output:
        write_report(html, args.output)

    figures = {
        "spin_samples": spin.n_samples,
        "out_and_back_samples": oab.n_samples,
        "validation_samples": val.n_samples,
        "simulate_s": round(simulate_s, 2),
        "calibrate_s": round(calibrate_s, 2),
        "report_s": round(report_s, 2),
        "report_cpu_s": round(report_cpu_s, 2),  # this process' CPU time: robust on a shared machine
        "report_budget_s": BUDGET_S,
        "report_within_budget": report_s < BUDGET_S,
        "png_figures_s": round(figures_s, 2),
        "n_figures": len(pngs),
        "n_img_tags": html.count("<img "),
        "html_mb": round(len(html.encode()) / 1e6, 2),
        "max_rss_mb_before_report": round(rss_before, 0),
        "max_rss_mb_after_report": round(_max_rss_mb(), 0),
        "gates_passed": bool(result.passed),
    }
    for k, v in figures.items():
        print(f"   {k:28s} {v}")
    return figures


if __name__ == "__main__":
    main()
