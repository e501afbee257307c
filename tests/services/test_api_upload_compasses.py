"""Issue 17, one trial per compass through the API: `POST /v1/vehicles/{id}/trials` of an
ArduPilot DataFlash log with two compasses answers with every trial it made (one per compass,
each with its sensor id); the same log again creates nothing; a CSV upload is one trial."""

from __future__ import annotations

import sys
import types

import pytest

from storage.dataflash_writer import write_dataflash

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def two_compass_log(tmp_path_factory):
    from calibration.simulate import simulate_fleet_vehicle
    from services.cli.simulate import sample_truth
    truth, make_settings = sample_truth("axis-aligned", "AUV-01")
    survey = simulate_fleet_vehicle("AUV-01", truth=truth, settings=make_settings(2, 5.0), seed=2,
                                    rate_hz=5.0).validation.trial
    path = tmp_path_factory.mktemp("bin") / "survey.BIN"
    write_dataflash(path, survey, params={"COMPASS_DEV_ID": 97539, "COMPASS_DEV_ID2": 131874},
                    extra_compasses={1: (120.0, -80.0, 40.0)})
    return path


@pytest.fixture
def triggered(monkeypatch):
    """The trials the upload starts the automatic processing for (not started here)."""
    calls = []
    fake = types.ModuleType("pipelines.automation")
    fake.on_trials_ingested = lambda home, trial_ids: calls.extend(trial_ids)
    monkeypatch.setitem(sys.modules, "pipelines.automation", fake)
    return calls


def test_an_uploaded_two_compass_log_answers_with_one_trial_per_compass(fresh_client, fresh, two_compass_log,
                                                                         triggered):
    headers = {**fresh.auth("engineer"), "Content-Type": "application/octet-stream"}
    r = fresh_client.post("/v1/vehicles/AUV-01/trials", params={"kind": "validation", "source_name": "survey.BIN"},
                          content=two_compass_log.read_bytes(), headers=headers)
    assert r.status_code == 201, r.text
    body = r.json()
    assert [(t["metadata"]["compass_instance"], t["sensor_id"], t["created"]) for t in body["trials"]] == [
        (0, "97539", True), (1, "131874", True)]
    assert body["trial_id"] == body["trials"][0]["trial_id"] and body["sensor_id"] == "97539"
    assert len({t["trial_id"] for t in body["trials"]}) == 2
    for t in body["trials"]:  # each is a trial of the store, with its sensor id
        got = fresh_client.get(f"/v1/trials/{t['trial_id']}", headers=fresh.auth("engineer")).json()
        assert got["sensor_id"] == t["sensor_id"] and got["kind"] == "validation"
    assert triggered == [t["trial_id"] for t in body["trials"]]  # every compass's trial is processed
    again = fresh_client.post("/v1/vehicles/AUV-01/trials", params={"kind": "validation"},
                              content=two_compass_log.read_bytes(), headers=headers)
    assert again.status_code == 200 and [t["created"] for t in again.json()["trials"]] == [False, False]
    assert [t["trial_id"] for t in again.json()["trials"]] == [t["trial_id"] for t in body["trials"]]
    assert len(triggered) == 2


def test_a_csv_upload_is_one_trial_of_the_default_sensor(fresh_client, fresh, triggered):
    r = fresh_client.post("/v1/vehicles/AUV-07/trials", params={"kind": "calibration"},
                          content=fresh.files["parquet"].read_bytes(),
                          headers={**fresh.auth("engineer"), "Content-Type": "application/vnd.apache.parquet"})
    assert r.status_code == 201, r.text
    body = r.json()
    assert [t["trial_id"] for t in body["trials"]] == [body["trial_id"]] and body["sensor_id"] == "default"
