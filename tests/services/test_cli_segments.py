"""Issue 24, items 5 and 6 in the CLI, run as users run it (the installed ``magcal`` in a subprocess):

- a tethered ROV's spin test without GPS and with a boot clock — a DataFlash log written by
  storage/dataflash_writer.py, and a trial-log CSV without lat/lon — ingested with ``--site`` and
  ``--start``, calibrates at ``--level spin`` (real Prefect), its reference field the site's;
- ``magcal segments`` proposes the windows of the simulated whole mission within 30 s of their
  true edges, and ``ingest --segments`` stores each as a trial of its kind, idempotently;
- the refusals are one line.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from service_helpers import magcal, one_line_error

from calibration.mission import simulate_whole_mission
from calibration.reference import reference_field
from calibration.simulate import TrialSettings, axis_aligned_truth, simulate_spin_test, write_trial_csv
from services.cli.simulate import sample_truth
from storage.store import Store
from storage.dataflash_writer import write_dataflash

SITE = (-33.85, 151.2)  # Sydney harbour: far from the simulator's default site
START = "2026-03-01T10:00:00Z"


@pytest.fixture(scope="module")
def rov_logs(tmp_path_factory):
    """The ROV's spin test as a .BIN without GPS (boot clock) and as a CSV without lat/lon (boot clock)."""
    folder = tmp_path_factory.mktemp("rov")
    truth, make_settings = sample_truth("axis-aligned", "ROV-7")
    settings = TrialSettings(site_lat_deg=SITE[0], site_lon_deg=SITE[1], start_date="2026-03-01", seed=3,
                             rate_hz=5.0)
    spin = simulate_spin_test(truth, settings, duration_s=600.0).trial
    write_dataflash(folder / "rov.BIN", spin, gps=False, boot_s=25.0)
    columns = spin.to_columns()
    columns["time"] = columns["time"] - columns["time"][0] + 25.0  # seconds since boot
    lines = ["time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,depth_m,yaw_deg"]
    lines += [",".join(f"{columns[c][i]:.4f}" for c in ("time", "mag_x", "mag_y", "mag_z", "roll_deg", "pitch_deg",
                                                         "depth_m", "yaw_deg")) for i in range(spin.n_samples)]
    (folder / "rov.csv").write_text("\n".join(lines) + "\n")
    return folder, spin


@pytest.mark.parametrize("name, units", [("rov.BIN", None), ("rov.csv", "mG")])
def test_a_tethered_rovs_spin_test_without_gps_or_clock_calibrates_at_level_spin(rov_logs, tmp_path, name, units):
    folder, spin = rov_logs
    home = tmp_path / "home"
    log = folder / name
    extra = [] if units is None else ["--units", units]
    # Without the site the log cannot be placed: refused in one line that names --site (CSV) or
    # stored without position (an ArduPilot log) — either way not calibrated against a wrong place.
    if name.endswith(".csv"):
        Store.open(home)  # a store exists: its creation is not announced among the refusals
        assert "--site" in one_line_error(magcal("ingest", log, "--vehicle", "ROV-7", "--kind", "calibration",
                                                  *extra, "--start", START, home=home))
        assert "--start" in one_line_error(magcal("ingest", log, "--vehicle", "ROV-7", "--kind", "calibration",
                                                   *extra, f"--site={SITE[0]},{SITE[1]}", home=home))
    ingested = magcal("ingest", log, "--vehicle", "ROV-7", "--kind", "calibration", *extra,
                      f"--site={SITE[0]},{SITE[1]}", "--start", START, "--json", home=home, check=0)
    trial = json.loads(ingested.stdout)["trial"]
    assert trial["start_time"].startswith("2026-03-01T10:00:00") and trial["n_rows"] == spin.n_samples
    assert (trial["site_lat_deg"], trial["site_lon_deg"]) == SITE
    proc = magcal("calibrate", "--vehicle", "ROV-7", "--level", "spin", "--json", home=home, check=0, timeout=600)
    doc = json.loads(proc.stdout)
    assert doc["level"] == "spin" and doc["status"] == "published", doc.get("reasons")
    ref = doc["reference_field"]
    assert (ref["lat_deg"], ref["lon_deg"]) == SITE and ref["date"] == "2026-03-01"
    assert ref["total_nT"] == pytest.approx(reference_field(*SITE, "2026-03-01").total_nT, abs=1.0)
    # The sphere fit found the simulated hard iron [mG] (1 mG = 100 nT; the log is in mG).
    truth, _ = sample_truth("axis-aligned", "ROV-7")
    np.testing.assert_allclose(np.asarray(doc["bias"]) / 100.0 if doc.get("raw_units") == "nT" else doc["bias"],
                               truth.bias, atol=0.02 * np.abs(truth.bias).max())


@pytest.fixture(scope="module")
def mission_csv(tmp_path_factory):
    mission = simulate_whole_mission(axis_aligned_truth(vehicle_id="AUV-12"), TrialSettings(seed=9, rate_hz=5.0))
    path = tmp_path_factory.mktemp("mission") / "mission.csv"
    write_trial_csv(path, mission.trial)
    return mission, path


def test_segments_proposes_the_missions_windows_within_30_s(mission_csv):
    mission, path = mission_csv
    found = json.loads(magcal("segments", path, "--json", check=0).stdout)
    assert [s["kind"] for s in found["segments"]] == ["calibration", "out_and_back", "validation"]
    t0 = float(mission.trial.time_s[0])
    for s in found["segments"]:
        truth = mission.window(s["kind"])
        assert abs(t0 + s["start_offset_s"] - truth.start_s) <= 30, s
        assert abs(t0 + s["start_offset_s"] + s["duration_s"] - truth.end_s) <= 30, s
    table = magcal("segments", path, check=0).stdout
    assert table.splitlines()[0].split()[:4] == ["kind", "since", "until", "duration"]
    assert "out_and_back" in table and "straight legs" in table


def test_ingest_segments_stores_each_window_with_its_kind_once(mission_csv, tmp_path):
    mission, path = mission_csv
    home = tmp_path / "home"
    first = json.loads(magcal("ingest", path, "--vehicle", "AUV-12", "--segments", "--json", home=home,
                              check=0).stdout)
    kinds = [s["kind"] for s in first["segments"]]
    assert kinds == ["calibration", "out_and_back", "validation"]
    ids = [s["trials"][0]["trial_id"] for s in first["segments"]]
    assert all(s["trials"][0]["created"] for s in first["segments"]) and len(set(ids)) == 3
    again = json.loads(magcal("ingest", path, "--vehicle", "AUV-12", "--segments", "--json", home=home,
                              check=0).stdout)
    assert [s["trials"][0]["trial_id"] for s in again["segments"]] == ids
    assert not any(s["trials"][0]["created"] for s in again["segments"])
    # One window by hand, as `segments` printed it: the same trial again.
    spin = first["segments"][0]
    by_hand = json.loads(magcal("ingest", path, "--vehicle", "AUV-12", "--kind", "calibration", "--since",
                                spin["since"], "--until", spin["until"], "--json", home=home, check=0).stdout)
    assert by_hand["trial"]["trial_id"] == ids[0] and not by_hand["trial"]["created"]
    store = Store.open(home)
    assert sorted(t.kind for t in store.trials.list(vehicle_id="AUV-12")[0]) == sorted(kinds)


def test_the_refusals_are_one_line_and_store_nothing(mission_csv, tmp_path):
    _, path = mission_csv
    home = tmp_path / "home"
    Store.open(home)  # a store exists: its creation is not announced among the refusals
    cases = [
        (["--kind", "calibration", "--site", "95,10"], "latitude must be within ±90°"),
        (["--kind", "calibration", "--since", "yesterday"], "--since must be an ISO-8601 UTC time or +SECONDS"),
        (["--kind", "calibration", "--since", "+99999"], "holds no samples"),
        (["--segments", "--kind", "calibration"], "leave out --kind"),
        (["--segments", "--since", "+0"], "leave out --since/--until"),
        ([], "--kind is required"),
        (["--kind", "calibration", "--start", START], "--start is for a log whose clock counts from boot"),
        (["--kind", "calibration", "--site", "40,10"], "km from --site 40.00000,10.00000, more than 50 km"),
    ]
    for extra, message in cases:
        line = one_line_error(magcal("ingest", path, "--vehicle", "AUV-12", *extra, home=home))
        assert message in line, (extra, line)
    assert Store.open(home).trials.list()[1] == 0 and list((home / "tmp").iterdir()) == []
