"""Issue 17, one coefficient set per magnetometer: a trial's sensor id — given at ingest, or an
ArduPilot log's COMPASS_DEV_ID — and the refusal of a calibration mixing two sensors. Real
DuckDB store, real DataFlash files."""

from __future__ import annotations

import pytest

from storage.store import Store
from storage.formats import ingest_path
from storage.sensors import (DEFAULT_SENSOR, InvalidSensorIdError, MixedSensorsError, ardupilot_sensor_id,
                             sensor_of_trials, trial_sensor_id)


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    """A simulated validation survey in mG (the `magcal simulate` set's)."""
    from calibration.simulate import simulate_fleet_vehicle
    from services.cli.simulate import sample_truth
    truth, make_settings = sample_truth("axis-aligned", "AUV-01")
    sims = simulate_fleet_vehicle("AUV-01", truth=truth, settings=make_settings(1, 5.0), seed=1, rate_hz=5.0)
    return sims.validation.trial


@pytest.fixture(scope="module")
def trial_csvs(tmp_path_factory):
    """AUV-01's simulated spin test, out-and-back and validation as CSV (counts)."""
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv
    folder = tmp_path_factory.mktemp("sensor-csv")
    files = {}
    for kind, sim in zip(("calibration", "out_and_back", "validation"), simulate_fleet_vehicle("AUV-01", seed=2)):
        files[kind] = folder / f"{kind}.csv"
        write_trial_csv(files[kind], sim.trial)
    return files


def test_ardupilot_sensor_ids_come_from_the_dev_id_of_each_instance():
    params = {"COMPASS_DEV_ID": 97539, "COMPASS_DEV_ID2": 0, "COMPASS_DEV_ID3": 590114.0}
    assert [ardupilot_sensor_id(params, i) for i in range(3)] == ["97539", "instance-1", "590114"]
    assert ardupilot_sensor_id({}, 0) == "instance-0"


def test_a_dataflash_log_is_stored_with_its_compass_dev_id(tmp_path, survey):
    from storage.dataflash_writer import write_dataflash
    write_dataflash(tmp_path / "a.BIN", survey, params={"COMPASS_DEV_ID": 97539})
    write_dataflash(tmp_path / "b.BIN", survey, params={"COMPASS_DEV_ID": 0}, boot_s=31.0)
    store = Store.open(tmp_path / "home")
    a = ingest_path(store, tmp_path / "a.BIN", vehicle_id="AUV-01", kind="validation")
    b = ingest_path(store, tmp_path / "b.BIN", vehicle_id="AUV-01", kind="validation")
    assert trial_sensor_id(store.trials.get(a.trial_id)) == "97539"
    assert trial_sensor_id(store.trials.get(b.trial_id)) == "instance-0"


def test_sensor_given_at_ingest_and_the_default(tmp_path, trial_csvs):
    store = Store.open(tmp_path / "home")
    spin = ingest_path(store, trial_csvs["calibration"], vehicle_id="AUV-01", kind="calibration", sensor="mag-b")
    run = ingest_path(store, trial_csvs["out_and_back"], vehicle_id="AUV-01", kind="out_and_back")
    assert trial_sensor_id(store.trials.get(spin.trial_id)) == "mag-b"
    assert trial_sensor_id(store.trials.get(run.trial_id)) == DEFAULT_SENSOR
    # A trial without a sensor id is the vehicle's unnamed sensor: it joins the one sensor named.
    assert sensor_of_trials(store, {"calibration": spin.trial_id, "out_and_back": run.trial_id}) == "mag-b"
    other = ingest_path(store, trial_csvs["validation"], vehicle_id="AUV-01", kind="validation", sensor="mag-c")
    with pytest.raises(MixedSensorsError, match="different magnetometers .*calibration mag-b, out_and_back default, "
                                                "validation mag-c"):
        sensor_of_trials(store, {"calibration": spin.trial_id, "out_and_back": run.trial_id,
                                 "validation": other.trial_id})
    with pytest.raises(MixedSensorsError):  # refused where a calibration's trials are chosen, before any fit
        from fleet.run_inputs import resolve_trials
        resolve_trials(store, "AUV-01", spin.trial_id, run.trial_id, other.trial_id)
    with pytest.raises(InvalidSensorIdError, match="sensor id '../x' is not allowed"):
        ingest_path(store, trial_csvs["calibration"], vehicle_id="AUV-02", kind="calibration", sensor="../x")
    assert store.trials.list("AUV-02")[1] == 0  # refused before anything was stored


def test_an_ardupilot_log_with_two_compasses_gives_one_trial_per_compass(tmp_path, survey):
    import numpy as np

    from storage.dataflash_writer import write_dataflash
    from storage.formats import ingest_every_compass
    write_dataflash(tmp_path / "two.BIN", survey, params={"COMPASS_DEV_ID": 97539, "COMPASS_DEV_ID2": 131874},
                    extra_compasses={1: (120.0, -80.0, 40.0)})
    store = Store.open(tmp_path / "home")
    records = ingest_every_compass(store, tmp_path / "two.BIN", vehicle_id="AUV-01", kind="validation")
    assert [trial_sensor_id(store.trials.get(r.trial_id)) for r in records] == ["97539", "131874"]
    assert [r.metadata["compass_instance"] for r in records] == [0, 1]
    a, b = (store.trials.load(r.trial_id) for r in records)
    assert a.n_samples == b.n_samples == survey.n_samples
    # The second compass reads 120, -80, 40 mG more; loaded in nT (1 mG = 100 nT).
    np.testing.assert_allclose(np.median(b.mag - a.mag, axis=0), [12000.0, -8000.0, 4000.0], atol=100.0)
    again = ingest_every_compass(store, tmp_path / "two.BIN", vehicle_id="AUV-01", kind="validation")
    assert [r.trial_id for r in again] == [r.trial_id for r in records]  # idempotent
    assert store.trials.list("AUV-01")[1] == 2
