"""Shared fixtures of the report tests: one real calibration, computed once per session."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def steel_hull():
    """A steel-hull vehicle's three simulated trials, calibrated (back-stepping takes passes)."""
    from calibration.method import calibrate
    from calibration.simulate import simulate_fleet_vehicle

    v = simulate_fleet_vehicle("AUV-02", preset="steel_hull", seed=1)
    trials = {"calibration": v.calibration.trial, "out_and_back": v.out_and_back.trial,
              "validation": v.validation.trial}
    result = calibrate(trials["calibration"], trials["out_and_back"], trials["validation"])
    return result, trials


@pytest.fixture(scope="session")
def steel_run(steel_hull):
    """The run record (as the store returns it) and its report HTML."""
    from reports.run_report import run_record_from_result, run_report_html

    result, trials = steel_hull
    run = run_record_from_result(result, trials, vehicle_id="AUV-02", run_id="run_0123456789abcdef")
    document = result.document(vehicle_id="AUV-02", trials=run["inputs"]["trials"])
    document.update(version=7, status="rejected")
    html = run_report_html(run, trials, document=document)
    return run, trials, html


@pytest.fixture(scope="session")
def refused_run():
    """A run whose sphere fit refused a yaw-only spin test, and its report HTML."""
    from calibration.errors import InsufficientExcitationError
    from calibration.method import run_sphere_step
    from calibration.simulate import TrialSettings, axis_aligned_truth, simulate_spin_test
    from reports.run_report import run_report_html

    spin = simulate_spin_test(axis_aligned_truth(vehicle_id="AUV-09"), TrialSettings(seed=3), yaw_only=True).trial
    with pytest.raises(InsufficientExcitationError) as info:
        run_sphere_step(spin)
    run = {"run_id": "run_refused", "vehicle_id": "AUV-09", "status": "rejected",
           "created_at": "2026-12-14T10:00:00Z", "parameters": {"settings": {"tolerance_nT": 20.0}},
           "inputs": {"trials": {"calibration": spin.trial_id}}, "steps": [], "metrics": {}, "gates": [],
           "error": f"InsufficientExcitationError: {info.value}", "version": None}
    return run, {"calibration": spin}, run_report_html(run, {"calibration": spin}), str(info.value)


@pytest.fixture(scope="session")
def both_run(steel_hull):
    """The steel-hull vehicle calibrated with both models, its run record and report HTML."""
    from calibration.method import calibrate_both
    from reports.run_report import run_record_from_result, run_report_html

    _, trials = steel_hull
    both = calibrate_both(trials["calibration"], trials["out_and_back"], trials["validation"])
    run = run_record_from_result(both, trials, vehicle_id="AUV-02", run_id="run_both")
    document = both.document(vehicle_id="AUV-02", trials=run["inputs"]["trials"])
    document.update(version=8, status="published")
    return both, run, trials, run_report_html(run, trials, document=document)
