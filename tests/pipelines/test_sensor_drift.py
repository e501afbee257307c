"""Issue 17: a version is made for one magnetometer (`sensor_id` in the document), and a mission
logged by another one (a swapped compass) is flagged by the drift check and not checked with
the old coefficients. Real Prefect runs, real store."""

from __future__ import annotations

from calibration.simulate import TrialSettings, axis_aligned_truth, simulate_mission, write_trial_csv
from pipelines.flows import calibrate
from pipelines.flows import process_trial
from storage.formats import ingest_path
from storage.store import Store


def test_the_document_names_its_sensor_and_a_swapped_compass_is_flagged(tmp_path, axis_aligned_set):
    sims, files = axis_aligned_set
    home = str(tmp_path / "home")
    store = Store.open(home)
    for kind, path in files.items():
        ingest_path(store, path, vehicle_id="AUV-31", kind=kind, sensor="hmc5883-a")
    outcome = calibrate("swing", "AUV-31", home=home)
    assert outcome["status"] == "published", outcome["reasons"]
    assert Store.open(home).versions.read_published("AUV-31")["sensor_id"] == "hmc5883-a"
    t0 = float(sims.validation.trial.time_s[-1]) + 2 * 86400
    results = {}
    for name, sensor, seed in (("same", "hmc5883-a", 31), ("swapped", "rm3100-b", 32)):
        mission = simulate_mission(axis_aligned_truth(vehicle_id="AUV-31"), TrialSettings(seed=seed), n_lanes=2,
                                   lane_length_m=600.0, dive_s=200.0, surface_s=60.0, t0_s=t0 + seed)
        write_trial_csv(tmp_path / f"{name}.csv", mission.trial)
        record = ingest_path(Store.open(home), tmp_path / f"{name}.csv", vehicle_id="AUV-31", kind="mission",
                             sensor=sensor)
        results[name] = process_trial(record.trial_id, home=home)["drift"]
    assert not results["same"]["flagged"] and results["same"]["metrics"]["heading_rms_deg"] < 1.0
    swapped = results["swapped"]
    assert swapped["flagged"] and swapped["metrics"] == {"sensor_swapped": True}
    reason = swapped["reasons"][0]  # structured reasons (code, message)
    assert reason["code"] == "sensor_swapped"
    assert "sensor swapped" in reason["message"] and "rm3100-b" in reason["message"]
    assert "hmc5883-a" in reason["message"]
    checks, total = Store.open(home).drift.list("AUV-31")
    assert total == 2 and sorted(c["flagged"] for c in checks) == [False, True]
