"""Drift checks of a version with thruster-current compensation (issue 16), through Prefect's
real runtime: a mission that does not log the compensated channel is skipped with the reason,
not checked with the compensation silently left out."""

from __future__ import annotations

from dataclasses import replace

from calibration.simulate import TrialSettings, simulate_mission, thruster_truth, write_trial_csv
from pipelines.flows import drift_check
from storage.store import Store


def test_drift_check_of_a_compensated_version_on_a_mission_without_the_current(tmp_path):
    home = tmp_path / "home"
    store = Store.open(home)
    doc = {"model": "axis-aligned", "bias": [-1865.0, 1385.0, -5171.0], "scale": [0.19947, 0.09181, 0.26142],
           "swing_rad": {"A": 0.0, "B": 0.0, "C": 0.0, "D": 0.0, "E": 0.0}, "gps_delay_s": 2.0,
           "current_comp": {"current_a": {"raw_per_A": [10.97, -3.67, 31.37], "nominal_a": 5.3}},
           "quality": {}, "trials": {}}
    version = store.versions.add("AUV-03", doc, status="published")["version"]
    sim = simulate_mission(thruster_truth(vehicle_id="AUV-03"), TrialSettings(seed=3, rate_hz=2.0), n_lanes=2,
                           lane_length_m=400.0, dive_s=100.0, surface_s=40.0)
    path = tmp_path / "mission.csv"
    write_trial_csv(path, replace(sim.trial, currents={}))  # the mission log has no current column
    trial = store.trials.ingest_file(path, vehicle_id="AUV-03", kind="mission")
    out = drift_check("AUV-03", trial.trial_id, home=str(home))
    assert out["skipped"] and out["version"] == version
    assert "current_a" in out["reason"] and "does not log" in out["reason"]
    assert Store.open(home).drift.list("AUV-03")[1] == 0
