"""`magcal calibrate` through Prefect's ephemeral backend: the document printed, exit 0 when
published, exit 1 when rejected (and the vehicle keeps getting its last published version)."""

import json

import pytest

from service_helpers import magcal

pytestmark = pytest.mark.slow


def test_calibrate_publishes_then_a_poor_spin_is_rejected_with_exit_1(tmp_path):
    from calibration.simulate import TrialSettings, axis_aligned_truth, simulate_fleet_vehicle, simulate_spin_test
    from calibration.simulate import write_trial_csv

    home = tmp_path / "home"
    sims = simulate_fleet_vehicle("AUV-C1", seed=8)
    for kind, sim in zip(("calibration", "out_and_back"), sims):
        path = tmp_path / f"{kind}.csv"
        write_trial_csv(path, sim.trial)
        magcal("ingest", path, "--vehicle", "AUV-C1", "--kind", kind, "--home", home, check=0)
    good = magcal("calibrate", "--vehicle", "AUV-C1", "--json", "--home", home, check=0, timeout=300)
    published = json.loads(good.stdout)
    # The coefficient document (docs/coefficient-document.md) with the run's id.
    assert published["run_id"] and published["status"] == "published" and published["version"] == 1
    assert published["vehicle_id"] == "AUV-C1" and len(published["bias"]) == 3

    # A yaw-only spin test: the sphere fit refuses it, the run is rejected, exit 1.
    poor = simulate_spin_test(axis_aligned_truth(), TrialSettings(seed=9), yaw_only=True,
                              t0_s=float(sims.out_and_back.trial.time_s[-1]) + 3600)
    path = tmp_path / "poor-spin.csv"
    write_trial_csv(path, poor.trial)
    magcal("ingest", path, "--vehicle", "AUV-C1", "--kind", "calibration", "--home", home, check=0)
    bad = magcal("calibrate", "--vehicle", "AUV-C1", "--json", "--home", home, timeout=300)
    assert bad.returncode == 1, (bad.stdout[-2000:], bad.stderr[-2000:])
    rejected = json.loads(bad.stdout)
    assert rejected["status"] == "rejected" and any(r["code"] == "insufficient_excitation" and "z axis" in r["message"]
                                                 for r in rejected["reasons"])
    served = json.loads(magcal("coefficients", "--vehicle", "AUV-C1", "--json", "--home", home, check=0).stdout)
    assert served["version"] == 1 and served["status"] == "published"
