"""The inbox watcher: a dropped file is processed once; a bad one goes to failed/ and the watcher goes on."""

from __future__ import annotations

import json
import shutil
import time

from calibration.simulate import TrialSettings, axis_aligned_truth, simulate_mission, write_trial_csv
from pipelines.inbox import InboxWatcher
from storage.store import Store


def test_watcher_processes_dropped_files_and_survives_a_bad_one(tmp_path, axis_aligned_set):
    _, files = axis_aligned_set
    inbox, home = tmp_path / "inbox", tmp_path / "home"
    for kind in ("calibration", "out_and_back", "validation"):
        (inbox / "AUV-04" / kind).mkdir(parents=True)
        shutil.copy(files[kind], inbox / "AUV-04" / kind / f"{kind}.csv")
    bad = inbox / "AUV-04" / "validation" / "broken.csv"
    bad.write_text("time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg\n"
                   "1600000000.0,12.5,1,2,0,0,36.5,49.7\n1600000000.1,twelve,1,2,0,0,36.5,49.7\n")
    (inbox / "AUV-04" / "calibration" / "still-copying.csv.part").write_text("time,")
    watcher = InboxWatcher(inbox, str(home), interval_s=0.05)
    results = watcher.run_once(settle_s=0.2)

    by_name = {r["file"]: r for r in results}
    assert set(by_name) == {"calibration.csv", "out_and_back.csv", "validation.csv", "broken.csv"}
    failed = by_name["broken.csv"]
    assert failed["status"] == "failed" and "mag_x" in failed["error"] and "row 2" in failed["error"]
    assert (inbox / "AUV-04" / "validation" / "failed" / "broken.csv").exists()
    sidecar = json.loads((inbox / "AUV-04" / "validation" / "failed" / "broken.csv.result.json").read_text())
    assert sidecar["error"] == failed["error"]
    for kind in ("calibration", "out_and_back", "validation"):
        assert (inbox / "AUV-04" / kind / "processed" / f"{kind}.csv").exists()
        assert not (inbox / "AUV-04" / kind / f"{kind}.csv").exists()
    actions = sorted(r["processing"]["action"] for r in results if r["status"] == "processed")
    assert actions == ["already_calibrated", "already_calibrated", "calibrated"]
    store = Store.open(home)
    assert store.versions.latest_published("AUV-04")["version"] == 1
    assert (inbox / "AUV-04" / "calibration" / "still-copying.csv.part").exists()

    # It keeps going: a file dropped later is processed by the next poll; each file only once.
    mission_dir = inbox / "AUV-04" / "mission"
    mission_dir.mkdir()
    mission = simulate_mission(axis_aligned_truth(vehicle_id="AUV-04"), TrialSettings(seed=41), n_lanes=2,
                               lane_length_m=600.0, dive_s=200.0, surface_s=60.0, t0_s=1.7e9)
    write_trial_csv(mission_dir / "survey.csv", mission.trial)
    first_sight = time.monotonic()
    assert watcher.poll() == []  # first sight: not yet known to be complete
    assert watcher.poll() == []  # unchanged, but not yet for settle_s (0.2 s, from run_once)
    deadline = first_sight + 30
    while not (later := watcher.poll()):  # taken once it has been unchanged for settle_s, not before
        assert time.monotonic() < deadline, "the settled file was never taken"
        time.sleep(0.05)
    assert time.monotonic() - first_sight >= 0.2
    assert [r["file"] for r in later] == ["survey.csv"] and later[0]["processing"]["action"] == "drift_checked"
    assert watcher.poll() == []


def test_unknown_kind_folder_fails_clearly(tmp_path):
    inbox = tmp_path / "inbox"
    (inbox / "AUV-04" / "holiday").mkdir(parents=True)
    (inbox / "AUV-04" / "holiday" / "x.csv").write_text("time\n")
    results = InboxWatcher(inbox, str(tmp_path / "home")).run_once(settle_s=0.05)
    assert results[0]["status"] == "failed" and "not a trial kind" in results[0]["error"]
    assert (inbox / "AUV-04" / "holiday" / "failed" / "x.csv.result.json").exists()
