"""Issue 17 over the API: `POST /v1/vehicles/{id}/calibrations` takes `sensor` and `level` (spin,
backstep, swing), so an engineer does over HTTP what `magcal calibrate --sensor S --level L`
does, with the CLI's refusals (one line, a 4xx with a stable code) before anything starts.

A tethered ROV whose ArduPilot spin test logged two compasses (COMPASS_DEV_ID 97539 and 131874,
the second with 120/-80/40 mG more hard iron), in a real DuckDB store; the refusals from the app
in process (nothing starts, so no worker is needed); the calibration itself through a real
``magcal up`` on the store: its API (uvicorn) submits it to its worker, as in production.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from service_helpers import Seed, make_client, up_running

from storage.store import Store
from storage.dataflash_writer import write_dataflash
from storage.formats import ingest_every_compass

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

VEHICLE = "ROV-43"
EXTRA_HARD_IRON_MG = (120.0, -80.0, 40.0)
CALIBRATE = f"/v1/vehicles/{VEHICLE}/calibrations"


@pytest.fixture(scope="module")
def rov(tmp_path_factory):
    """(client, engineer headers, {sensor: spin trial id}, truth) on a store holding the two-compass spin test."""
    from calibration.simulate import simulate_fleet_vehicle
    from services.cli.simulate import sample_truth
    root = tmp_path_factory.mktemp("rov")
    truth, make_settings = sample_truth("axis-aligned", VEHICLE)
    spin = simulate_fleet_vehicle(VEHICLE, truth=truth, settings=make_settings(5, 5.0), seed=5,
                                  rate_hz=5.0).calibration.trial
    write_dataflash(root / "spin.BIN", spin, params={"COMPASS_DEV_ID": 97539, "COMPASS_DEV_ID2": 131874},
                    extra_compasses={1: EXTRA_HARD_IRON_MG})
    store = Store.open(root / "home")
    records = ingest_every_compass(store, root / "spin.BIN", vehicle_id=VEHICLE, kind="calibration")
    _, secret = store.tokens.create("engineer", label="test engineer")
    spins = {r.metadata["sensor_id"]: r.trial_id for r in records}
    with make_client(Seed(home=store.home, tokens={"engineer": secret})) as client:
        yield client, {"Authorization": f"Bearer {secret}"}, spins, truth


def _refusal(response, status: int, code: str) -> str:
    assert response.status_code == status, response.text
    body = response.json()
    assert body["code"] == code and body["type"] == "/problems/" + code.replace("_", "-"), body
    assert "\n" not in body["detail"] and "Traceback" not in body["detail"]
    return body["detail"]


def test_the_cli_refusals_answer_over_http_before_anything_starts(rov):
    client, eng, spins, _ = rov
    # No level: the whole method, which needs an out-and-back run (as `magcal calibrate` without --level).
    detail = _refusal(client.post(CALIBRATE, json={}, headers=eng), 409, "spin_test_only")
    assert "no out_and_back trial" in detail and f"magcal calibrate --vehicle {VEHICLE} --level spin" in detail
    detail = _refusal(client.post(CALIBRATE, json={"level": "spin", "sensor": "rm3100-z"}, headers=eng), 404,
                      "sensor_spin_test_missing")
    assert "logged by magnetometer rm3100-z" in detail
    detail = _refusal(client.post(CALIBRATE, json={"level": "spin", "trials": {
        "calibration": spins["97539"], "out_and_back": spins["131874"]}}, headers=eng), 422, "spin_level_trials")
    assert "spin test alone" in detail
    backstep = client.post(CALIBRATE, json={"level": "backstep", "sensor": "97539"}, headers=eng)
    assert backstep.status_code == 404 and "no out_and_back" in backstep.json()["detail"], backstep.text
    for body, field in (({"level": "orbit"}, "body.level"), ({"sensor": "../etc"}, "body.sensor")):
        r = client.post(CALIBRATE, json=body, headers=eng)
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == field, r.text
    runs = client.get(f"/v1/vehicles/{VEHICLE}/calibrations", headers=eng).json()
    assert runs["count"] == 0  # nothing was started


@pytest.mark.timeout(900)
def test_a_spin_level_calibration_of_one_sensor_over_http(rov, tmp_path):
    import httpx

    app_client, eng, spins, truth = rov
    home = app_client.app.state.home
    with up_running(home, tmp_path / "up.log") as (_, _, api_url), \
            httpx.Client(base_url=api_url, headers=eng, timeout=30) as client:
        r = client.post(CALIBRATE, json={"level": "spin", "sensor": "131874"})
        assert r.status_code == 202 and r.json()["level"] == "spin", r.text
        run_id = r.json()["run_id"]
        deadline = time.monotonic() + 240
        run = client.get(f"/v1/calibrations/{run_id}").json()
        while run["status"] == "running":
            assert time.monotonic() < deadline, "the spin-level calibration on up's worker did not finish in 240 s"
            time.sleep(1)
            run = client.get(f"/v1/calibrations/{run_id}").json()
        assert run["status"] == "succeeded", run
        used = {kind: trial for kind, trial in run["inputs"]["trials"].items() if trial is not None}
        assert used == {"calibration": spins["131874"]}  # that compass's spin test alone
        assert run["parameters"]["level"] == "spin"
        served = client.get(f"/v1/vehicles/{VEHICLE}/versions", params={"sensor": "131874"}).json()
        [listed] = served["data"]
        assert listed["sensor_id"] == "131874" and listed["status"] == "published" and listed["run_id"] == run_id
        version = Store.open(home).versions.get(VEHICLE, listed["version"])
        assert version["sensor_id"] == "131874" and version["level"] == "spin"
        assert client.get(f"/v1/vehicles/{VEHICLE}/versions", params={"sensor": "97539"}).json()["count"] == 0
        again = client.post(CALIBRATE, json={"level": "spin", "sensor": "131874"})
        assert again.status_code == 202 and again.json()["run_id"] == run_id  # the same inputs: the same run
    # Its bias holds the second compass's extra hard iron (the truth's bias + 120/-80/40 mG, in nT).
    expected_nT = np.multiply(np.add(truth.bias, EXTRA_HARD_IRON_MG), 100.0)
    np.testing.assert_allclose(version["bias"], expected_nT, atol=300.0)
