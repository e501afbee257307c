"""Issue 17, calibration levels: a spin-level calibration from a spin test alone (real Prefect
runs on a real store), `level` in every document, the automatic processing's per-vehicle
minimum level, and a lower level never replacing a higher one automatically."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.simulate import TrialSettings, simulate_fleet_vehicle, write_trial_csv
from pipelines.flows import calibrate, ingest_trial
from pipelines.flows import process_trial
from storage.store import Store

DAY_S = 86400.0


def _files(folder, vehicle_id: str, seed: int, day: int) -> dict:
    t0 = TrialSettings().start_epoch_s + 7 * 3600.0 + day * DAY_S
    sims = simulate_fleet_vehicle(vehicle_id, seed=seed, t0_s=t0)
    files = {}
    for kind, sim in zip(("calibration", "out_and_back", "validation"), sims):
        files[kind] = folder / f"{vehicle_id}-{seed}-{kind}.csv"
        write_trial_csv(files[kind], sim.trial)
    return sims, files


@pytest.fixture(scope="module")
def rov(tmp_path_factory):
    """ROV-1: a spin test only, calibrated at level spin; then a full set, calibrated by the
    whole method; then a new spin test, calibrated at level spin again."""
    folder = tmp_path_factory.mktemp("rov-files")
    home = str(tmp_path_factory.mktemp("rov-home"))
    sims, files = _files(folder, "ROV-1", 5, 0)
    spin_id = ingest_trial(str(files["calibration"]), "ROV-1", "calibration", home=home)["trial_id"]
    first = calibrate("spin", "ROV-1", home=home)
    _, files2 = _files(folder, "ROV-1", 6, 3)
    for kind in ("calibration", "out_and_back", "validation"):
        ingest_trial(str(files2[kind]), "ROV-1", kind, home=home)
    full = calibrate("swing", "ROV-1", home=home)
    _, files3 = _files(folder, "ROV-1", 7, 6)
    ingest_trial(str(files3["calibration"]), "ROV-1", "calibration", home=home)
    again = calibrate("spin", "ROV-1", home=home)
    return home, sims, spin_id, first, full, again


def test_a_spin_test_alone_gives_a_spin_level_version(rov):
    home, sims, spin_id, first, _, _ = rov
    assert first["status"] == "published" and first["version"] == 1, first["reasons"]
    doc = Store.open(home).versions.get("ROV-1", 1)
    assert doc["level"] == "spin" and doc["trials"] == {"calibration": spin_id}
    assert doc["swing_rad"] == {k: 0.0 for k in "ABCDE"} and doc["model"] == "axis-aligned"
    q = doc["quality"]
    assert q["level"] == "spin" and set(q["excitation"]) == set("xyz") and all(q["axes_determined"].values())
    assert 0 < q["predicted_heading_sigma_deg"] < 1.0 and {g["name"] for g in q["gates"]} == {
        "sphere_residual", "axes_determined", "predicted_heading_sigma"}
    # The sphere fit against the simulator's hard iron and scale (axis-aligned truth: the sphere is exact).
    np.testing.assert_allclose(doc["bias"], sims.calibration.truth.bias, atol=2.0)
    np.testing.assert_allclose(doc["scale"], sims.calibration.truth.scale, rtol=1e-3)


def test_the_whole_method_is_level_swing_and_replaces_a_spin_level_version(rov):
    home, _, _, _, full, _ = rov
    assert full["status"] == "published" and full["version"] == 2, full["reasons"]
    assert full["document"]["level"] == "swing"
    comparison = full["document"]["quality"]["champion_comparison"]
    assert (comparison["champion_level"], comparison["challenger_level"]) == ("spin", "swing")
    assert Store.open(home).versions.read_published("ROV-1")["version"] == 2


def test_a_spin_level_version_never_replaces_a_swing_level_one_automatically(rov):
    home, _, _, _, _, again = rov
    assert again["version"] == 3 and again["status"] == "candidate", again["reasons"]
    assert again["reasons"][0]["code"] == "champion_challenger"  # structured reasons (code, message)
    assert "level spin is below the level swing of version 2" in again["reasons"][0]["message"]
    assert Store.open(home).versions.read_published("ROV-1")["version"] == 2


def test_the_automatic_processing_follows_the_vehicles_minimum_level(tmp_path, axis_aligned_set):
    _, files = axis_aligned_set
    home = str(tmp_path)
    record = ingest_trial(str(files["calibration"]), "ROV-2", "calibration", home=home)
    waiting = process_trial(record["trial_id"], home=home)
    assert waiting["action"] == "waiting" and "no out_and_back" in waiting["reason"]
    store = Store.open(home)
    assert store.versions.min_level("ROV-2")["min_level"] == "swing"
    setting = store.versions.set_min_level("ROV-2", "spin", actor="eng", reason="tethered ROV, no GPS")
    assert (setting["min_level"], setting["set_by"], setting["reason"]) == ("spin", "eng", "tethered ROV, no GPS")
    done = process_trial(record["trial_id"], home=home)
    assert done["action"] == "calibrated" and done["level"] == "spin"
    assert done["calibration"]["status"] == "published"
    assert Store.open(home).versions.read_published("ROV-2")["level"] == "spin"
