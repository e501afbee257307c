"""Issue 17 in the CLI: `magcal ingest LOG.BIN` makes one trial per compass with its
COMPASS_DEV_ID; `--sensor` names the magnetometer of a CSV log (installed script, subprocess)."""

from __future__ import annotations

import json

from test_cli_commands import magcal, one_line_error

from storage.store import Store
from storage.sensors import trial_sensor_id


def test_ingest_of_a_two_compass_log_and_of_a_csv_with_sensor(tmp_path, trial_files):
    from calibration.simulate import simulate_fleet_vehicle
    from services.cli.simulate import sample_truth
    from storage.dataflash_writer import write_dataflash
    truth, make_settings = sample_truth("axis-aligned", "AUV-05")
    survey = simulate_fleet_vehicle("AUV-05", truth=truth, settings=make_settings(3, 5.0), seed=3,
                                    rate_hz=5.0).validation.trial
    write_dataflash(tmp_path / "two.BIN", survey, params={"COMPASS_DEV_ID": 97539, "COMPASS_DEV_ID2": 131874},
                    extra_compasses={1: (50.0, 0.0, 0.0)})
    home = tmp_path / "home"
    proc = magcal("ingest", tmp_path / "two.BIN", "--vehicle", "AUV-05", "--kind", "validation", home=home, check=0)
    assert "compass 1 (sensor 131874) of the same log" in proc.stderr + proc.stdout
    store = Store.open(home)
    trials, total = store.trials.list("AUV-05")
    assert total == 2 and sorted(trial_sensor_id(t) for t in trials) == ["131874", "97539"]
    one = magcal("ingest", trial_files["files"]["calibration"], "--vehicle", "AUV-05", "--kind", "calibration",
                 "--sensor", "rm3100-b", "--json", home=home, check=0)
    assert json.loads(one.stdout)["trial"]["metadata"]["sensor_id"] == "rm3100-b"


def test_apply_and_coefficients_refuse_another_sensors_document(fresh, tmp_path):
    # The seeded AUV-01 documents name no sensor: they are the default sensor's.
    refused = magcal("apply", "--vehicle", "AUV-01", "--sensor", "rm3100-b", fresh.files["validation"], "-o",
                     tmp_path / "out.csv", home=fresh.home)
    line = one_line_error(refused)
    assert "made for magnetometer default, not rm3100-b" in line and not (tmp_path / "out.csv").exists()
    assert "not rm3100-b" in one_line_error(magcal("coefficients", "--vehicle", "AUV-01", "--sensor", "rm3100-b",
                                                   home=fresh.home))
    magcal("apply", "--vehicle", "AUV-01", "--sensor", "default", fresh.files["validation"], "-o",
           tmp_path / "out.csv", home=fresh.home, check=0)
    assert (tmp_path / "out.csv").exists()
