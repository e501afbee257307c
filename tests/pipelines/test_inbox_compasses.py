"""Issue 17, one trial per compass in the inbox: an ArduPilot DataFlash log with two compasses
(each its COMPASS_DEV_ID) dropped into the inbox makes two trials, each with its sensor id, the
file's result names both, and the automatic processing runs (real Prefect, real store)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipelines.inbox import InboxWatcher
from storage.dataflash_writer import write_dataflash
from storage.sensors import trial_sensor_id
from storage.store import Store


@pytest.fixture(scope="module")
def survey_mG():
    from calibration.simulate import simulate_fleet_vehicle
    from services.cli.simulate import sample_truth
    truth, make_settings = sample_truth("axis-aligned", "AUV-41")
    return simulate_fleet_vehicle("AUV-41", truth=truth, settings=make_settings(1, 5.0), seed=1,
                                  rate_hz=5.0).validation.trial


def test_a_two_compass_log_dropped_in_the_inbox_makes_one_trial_per_compass(tmp_path, survey_mG):
    inbox, home = tmp_path / "inbox", tmp_path / "home"
    folder = inbox / "AUV-41" / "validation"
    folder.mkdir(parents=True)
    write_dataflash(folder / "survey.BIN", survey_mG, params={"COMPASS_DEV_ID": 97539, "COMPASS_DEV_ID2": 131874},
                    extra_compasses={1: (120.0, -80.0, 40.0)})
    lines = []
    results = InboxWatcher(inbox, str(home), interval_s=0.05, echo=lines.append).run_once(settle_s=0.2)
    assert len(results) == 1 and results[0]["status"] == "processed", results
    outcome = results[0]
    assert outcome["sensor_id"] == "97539"
    assert [(o["compass_instance"], o["sensor_id"], o["new_trial"]) for o in outcome["other_compasses"]] == [
        (1, "131874", True)]
    store = Store.open(home)
    trials, total = store.trials.list("AUV-41")
    assert total == 2
    by_id = {t.trial_id: t for t in trials}
    first, second = by_id[outcome["trial_id"]], by_id[outcome["other_compasses"][0]["trial_id"]]
    assert (trial_sensor_id(first), trial_sensor_id(second)) == ("97539", "131874")
    a, b = store.trials.load(first.trial_id), store.trials.load(second.trial_id)
    np.testing.assert_allclose(np.median(b.mag - a.mag, axis=0), [12000.0, -8000.0, 4000.0], atol=100.0)  # nT
    sidecar = json.loads((folder / "processed" / "survey.BIN.result.json").read_text())
    assert sidecar["other_compasses"][0]["trial_id"] == second.trial_id
    assert outcome["processing"]["action"] == "waiting"  # a validation survey alone: nothing to calibrate yet
    assert any("compass 1, sensor 131874" in line for line in lines), lines
