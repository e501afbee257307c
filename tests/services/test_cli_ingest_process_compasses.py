"""Issue 17 on the command line: `magcal ingest LOG.BIN --process` of an ArduPilot log with two
compasses processes every compass's trial, each on its own sensor's trials, and prints one
processing line per compass (installed script, Prefect's ephemeral backend, a real DuckDB store).

A tethered ROV (minimum level spin) whose spin test logged compasses 97539 and 131874 (the
second with 120/-80/40 mG more hard iron): one spin-level version per sensor, their biases
differing by that hard iron.
"""

from __future__ import annotations

import numpy as np
from service_helpers import magcal

from storage.store import Store
from storage.dataflash_writer import write_dataflash

VEHICLE = "ROV-44"
EXTRA_HARD_IRON_MG = (120.0, -80.0, 40.0)


def test_ingest_process_calibrates_each_compass_of_the_log(tmp_path):
    from calibration.simulate import simulate_fleet_vehicle
    from services.cli.simulate import sample_truth
    truth, make_settings = sample_truth("axis-aligned", VEHICLE)
    spin = simulate_fleet_vehicle(VEHICLE, truth=truth, settings=make_settings(6, 5.0), seed=6,
                                  rate_hz=5.0).calibration.trial
    log = tmp_path / "spin.BIN"
    write_dataflash(log, spin, params={"COMPASS_DEV_ID": 97539, "COMPASS_DEV_ID2": 131874},
                    extra_compasses={1: EXTRA_HARD_IRON_MG})
    home = tmp_path / "home"
    magcal("ingest", log, "--vehicle", VEHICLE, "--kind", "calibration", home=home, check=0)
    magcal("min-level", "--vehicle", VEHICLE, "--set", "spin", "--reason", "tethered ROV", home=home, check=0)
    text = magcal("ingest", log, "--vehicle", VEHICLE, "--kind", "calibration", "--process", home=home,
                  check=0, timeout=400).stdout
    lines = text.splitlines()
    assert sum("processing: calibrated, version" in line and "published" in line for line in lines) == 2, text
    assert any(line.startswith("compass 1 (sensor 131874, trial t_") for line in lines), text
    store = Store.open(home)
    documents = {v["sensor_id"]: store.versions.get(VEHICLE, v["version"]) for v in store.versions.list(VEHICLE)}
    assert sorted(documents) == ["131874", "97539"] and {d["level"] for d in documents.values()} == {"spin"}
    difference = np.subtract(documents["131874"]["bias"], documents["97539"]["bias"])
    np.testing.assert_allclose(difference, np.multiply(EXTRA_HARD_IRON_MG, 100.0), atol=150.0)
