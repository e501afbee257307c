"""Issue 17, the automatic processing of an ArduPilot log with two compasses: every compass's
trial is processed, each on its own sensor's trials, and a failure of one does not stop the
others (real inbox watcher, Prefect's runtime, a real DuckDB store).

A spin test logged by two compasses (COMPASS_DEV_ID 97539 and 131874; the second with 120/-80/40
mG more hard iron) lands in the inbox of a vehicle without GPS: each compass's trial is
processed and waits, naming its own sensor. With the vehicle's minimum level set to spin, the
processing of one log's trials (:func:`pipelines.flows.process_each_compass`, what
``magcal ingest --process`` and the inbox run in their own process) calibrates each compass from
its own spin test — two versions, one per sensor, whose biases differ by that hard iron — even
though the trial before them fails.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipelines.inbox import InboxWatcher, summary_counts
from storage.dataflash_writer import write_dataflash
from storage.sensors import trial_sensor_id
from storage.store import Store

VEHICLE = "ROV-42"
SENSORS = ("97539", "131874")
#: The second compass's extra hard iron [mG] (1 mG = 100 nT).
EXTRA_HARD_IRON_MG = (120.0, -80.0, 40.0)
MISSING_TRIAL = "t_00000000000000ff"


@pytest.fixture(scope="module")
def landed(tmp_path_factory):
    """The two-compass spin test dropped into the inbox and processed once: (home, inbox, results, lines)."""
    from calibration.simulate import simulate_fleet_vehicle
    from services.cli.simulate import sample_truth
    root = tmp_path_factory.mktemp("compasses")
    inbox, home = root / "inbox", root / "home"
    truth, make_settings = sample_truth("axis-aligned", VEHICLE)
    spin = simulate_fleet_vehicle(VEHICLE, truth=truth, settings=make_settings(4, 5.0), seed=4,
                                  rate_hz=5.0).calibration.trial
    folder = inbox / VEHICLE / "calibration"
    folder.mkdir(parents=True)
    write_dataflash(folder / "spin.BIN", spin, params={"COMPASS_DEV_ID": 97539, "COMPASS_DEV_ID2": 131874},
                    extra_compasses={1: EXTRA_HARD_IRON_MG})
    lines = []
    results = InboxWatcher(inbox, str(home), interval_s=0.05, echo=lines.append).run_once(settle_s=0.2)
    return home, inbox, results, lines


@pytest.fixture(scope="module")
def calibrated(landed, tmp_path_factory):
    """min-level spin, then one log's processing over a missing trial and both compasses."""
    from pipelines.flows import process_each_compass
    home, inbox, results, lines = landed
    [spin] = results
    trials = [spin["trial_id"], spin["other_compasses"][0]["trial_id"]]
    Store.open(home).versions.set_min_level(VEHICLE, "spin", actor="test", reason="tethered ROV, no GPS")
    done = process_each_compass([MISSING_TRIAL, *trials], home=str(home))
    return done[0], [d["processing"] for d in done[1:]], trials


def test_each_compass_of_a_landed_log_is_processed_and_reported(landed):
    home, inbox, results, lines = landed
    assert summary_counts(results) == {"handled": 1, "processed": 1, "failed": 0, "deferred": 0}, results
    [spin] = results
    [other] = spin["other_compasses"]
    # Each compass's trial was processed: each waits for its own sensor's out-and-back run.
    for entry, sensor in ((spin, "97539"), (other, "131874")):
        processing = entry["processing"]
        assert processing["action"] == "waiting" and processing["sensor_id"] == sensor, entry
        assert f"logged by magnetometer {sensor}" in processing["reason"] and "out_and_back" in processing["reason"]
    sidecar = json.loads((inbox / VEHICLE / "calibration" / "processed" / "spin.BIN.result.json").read_text())
    assert sidecar["other_compasses"][0]["processing"]["sensor_id"] == "131874"
    line = next(l for l in lines if "spin.BIN" in l)
    assert "compass 1, sensor 131874" in line and line.count("waiting") == 2, line


def test_each_compass_is_calibrated_from_its_own_spin_test(landed, calibrated):
    home = landed[0]
    failed, outcomes, trials = calibrated
    assert [o["trial_id"] for o in outcomes] == trials
    store = Store.open(home)
    documents = {}
    for outcome, sensor in zip(outcomes, SENSORS):
        assert outcome["action"] == "calibrated" and outcome["level"] == "spin" and outcome["sensor_id"] == sensor
        doc = store.versions.get(VEHICLE, outcome["calibration"]["version"])
        assert doc["sensor_id"] == sensor and doc["level"] == "spin" and doc["status"] == "published", doc
        assert trial_sensor_id(store.trials.get(doc["trials"]["calibration"])) == sensor
        documents[sensor] = doc
    assert sorted(v["sensor_id"] for v in store.versions.list(VEHICLE)) == sorted(SENSORS)
    # The second compass's version removed its own extra hard iron: 120/-80/40 mG = 12000/-8000/4000 nT.
    difference = np.subtract(documents["131874"]["bias"], documents["97539"]["bias"])
    np.testing.assert_allclose(difference, np.multiply(EXTRA_HARD_IRON_MG, 100.0), atol=150.0)


def test_a_trial_that_fails_does_not_stop_the_next(calibrated):
    failed, outcomes, trials = calibrated
    # The missing trial's processing failed, and says so in its outcome (its type and one line).
    assert failed["trial_id"] == MISSING_TRIAL and "processing" not in failed
    assert failed["error_type"] == "NotFoundError" and MISSING_TRIAL in failed["processing_error"]
    assert "\n" not in failed["processing_error"]
    assert [o["action"] for o in outcomes] == ["calibrated", "calibrated"]  # both compasses, after it
