"""Issue 24, item 6: a whole mission log dropped in the inbox under ``<vehicle>/auto/`` is cut
into its trials, each ingested with its kind and all of them processed — no person cutting it.

The real inbox watcher, Prefect's runtime (the session harness), a real DuckDB store; the log is
the simulated whole mission (calibration/mission.py) as a trial-log CSV, its edges known.
"""

from __future__ import annotations

import json

import pytest

from calibration.mission import simulate_whole_mission
from calibration.simulate import TrialSettings, axis_aligned_truth, write_trial_csv
from pipelines.inbox import InboxWatcher, summary_counts
from storage.store import Store

VEHICLE = "AUV-31"


@pytest.fixture(scope="module")
def landed(tmp_path_factory):
    root = tmp_path_factory.mktemp("auto")
    inbox, home = root / "inbox", root / "home"
    mission = simulate_whole_mission(axis_aligned_truth(vehicle_id=VEHICLE), TrialSettings(seed=7))
    folder = inbox / VEHICLE / "auto"
    folder.mkdir(parents=True)
    write_trial_csv(folder / "mission-0601.csv", mission.trial)
    (inbox / VEHICLE / "auto" / "idle.csv").write_text(_idle_csv())
    lines = []
    results = InboxWatcher(inbox, str(home), interval_s=0.05, echo=lines.append).run_once(settle_s=0.2)
    return mission, inbox, home, results, lines


def _idle_csv() -> str:
    """Ten minutes of a vehicle lying still: no window to find (its readings move by the sensor's
    noise only: an axis reading one value throughout is refused as stuck before any segmenting)."""
    rows = [f"{1622541600 + i},{100 + i % 7 - 3},{200 + i % 5 - 2},{300 + i % 3 - 1},0.5,0.2,36.57,49.74,,,,,"
            f"{90.0:.1f}" for i in range(600)]
    return "time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg,depth_m,gps_valid,gps_course_deg," \
           "gps_speed_mps,yaw_deg\n" + "\n".join(rows) + "\n"


def test_a_whole_mission_in_auto_is_cut_ingested_and_calibrated(landed, heading_rms_against_truth):
    mission, inbox, home, results, lines = landed
    by_name = {r["source"].rsplit("/", 1)[-1]: r for r in results}
    outcome = by_name["mission-0601.csv"]
    assert outcome["status"] == "processed", outcome
    kinds = [s["kind"] for s in outcome["segments"]]
    assert kinds == ["calibration", "out_and_back", "validation"]
    for segment in outcome["segments"]:
        truth = mission.window(segment["kind"])
        assert abs(segment["start_s"] - truth.start_s) <= 30 and abs(segment["end_s"] - truth.end_s) <= 30
    store = Store.open(home)
    trials, total = store.trials.list(vehicle_id=VEHICLE)
    assert total == 3 and sorted(t.kind for t in trials) == ["calibration", "out_and_back", "validation"]
    # Processed with no person cutting it: the set the windows make is calibrated once.
    actions = [outcome["processing"]["action"]] + [t["processing"]["action"] for t in outcome["more_trials"]]
    assert actions[0] == "calibrated" and actions[1:] == ["already_calibrated", "already_calibrated"], outcome
    assert outcome["processing"]["calibration"]["status"] == "published", outcome["processing"]
    version = store.versions.get(VEHICLE, outcome["processing"]["calibration"]["version"])
    assert version["trials"]["calibration"] == outcome["trial_id"]
    assert set(version["trials"].values()) == {t.trial_id for t in trials}
    # The whole method on the windows it cut: headings of the survey part against the simulator's truth.
    rms_deg = heading_rms_against_truth(version, mission.parts[3])
    print(f"auto/ mission: survey heading RMS against truth {rms_deg:.3f} deg")
    assert rms_deg < 0.5
    sidecar = json.loads((inbox / VEHICLE / "auto" / "processed" / "mission-0601.csv.result.json").read_text())
    assert [s["kind"] for s in sidecar["segments"]] == kinds
    assert any("mission-0601.csv" in line and "out_and_back" in line for line in lines)


def test_a_log_with_nothing_to_cut_is_refused_and_stores_nothing(landed):
    _, inbox, home, results, _ = landed
    idle = next(r for r in results if r["source"].endswith("idle.csv"))
    assert idle["status"] == "failed" and "no spin test, out-and-back run or survey legs found" in idle["error"]
    assert (inbox / VEHICLE / "auto" / "failed" / "idle.csv").exists()
    assert summary_counts(results)["failed"] == 1
    assert all(t.source_name != "idle.csv" for t in Store.open(home).trials.list(vehicle_id=VEHICLE)[0])
