"""Issue 17 in the CLI, level ``backstep``: `magcal calibrate` without `--level` refuses, in one
line naming what is missing and `--level backstep`, a vehicle whose out-and-back run has no GPS
course, and (MAGCAL_GATE_REQUIRE_VALIDATION_TRIAL) one without a validation trial — before
Prefect starts, nothing stored; `--level backstep` is a choice of `calibrate` and of `min-level`."""

from __future__ import annotations

import pyarrow.csv as pcsv
import pytest

from service_helpers import magcal, one_line_error

from storage.store import Store


@pytest.fixture
def spin_and_run(tmp_path, trial_files):
    home = tmp_path / "home"
    no_course = tmp_path / "run-no-course.csv"
    table = pcsv.read_csv(trial_files["files"]["out_and_back"])
    pcsv.write_csv(table.drop_columns(["gps_course_deg", "gps_speed_mps", "gps_valid"]), no_course)
    store = Store.open(home)
    store.trials.ingest_file(trial_files["files"]["calibration"], vehicle_id="AUV-B5", kind="calibration")
    run = store.trials.ingest_file(no_course, vehicle_id="AUV-B5", kind="out_and_back")
    other = Store.open(tmp_path / "home-b6")  # the same files, so another store
    other.trials.ingest_file(trial_files["files"]["out_and_back"], vehicle_id="AUV-B6", kind="out_and_back")
    other.trials.ingest_file(trial_files["files"]["calibration"], vehicle_id="AUV-B6", kind="calibration")
    return home, run.trial_id


def test_a_run_without_gps_course_is_refused_in_one_line_naming_level_backstep(spin_and_run):
    home, run_id = spin_and_run
    line = one_line_error(magcal("calibrate", "--vehicle", "AUV-B5", home=home))
    assert f"out_and_back trial {run_id} has no GPS course (gps_course_deg)" in line
    assert "magcal calibrate --vehicle AUV-B5 --level backstep" in line
    assert Store.open(home).versions.list("AUV-B5") == []


def test_no_validation_trial_when_one_is_required_is_refused_naming_level_backstep(spin_and_run, monkeypatch):
    home = spin_and_run[0].parent / "home-b6"
    monkeypatch.setenv("MAGCAL_GATE_REQUIRE_VALIDATION_TRIAL", "true")
    line = one_line_error(magcal("calibrate", "--vehicle", "AUV-B6", home=home))
    assert "vehicle AUV-B6 has no validation trial" in line and "--level backstep" in line
    monkeypatch.delenv("MAGCAL_GATE_REQUIRE_VALIDATION_TRIAL")
    # Without the setting the whole method calibrates such a vehicle as before: no refusal here
    # (checked without running it: --level nonsense is refused by argparse, backstep is a choice).
    assert "invalid choice" in magcal("calibrate", "--vehicle", "AUV-B6", "--level", "nonsense", home=home).stderr
    assert Store.open(home).versions.list("AUV-B6") == []


def test_min_level_accepts_backstep(spin_and_run):
    home, _ = spin_and_run
    out = magcal("min-level", "--vehicle", "AUV-B5", "--set", "backstep", "--reason", "dead reckoning only",
                 home=home, check=0).stdout
    assert "level backstep or above" in out
    assert Store.open(home).versions.min_level("AUV-B5")["min_level"] == "backstep"


def test_level_backstep_calibrates_without_the_swing(spin_and_run):
    import json
    home, run_id = spin_and_run
    proc = magcal("calibrate", "--vehicle", "AUV-B5", "--level", "backstep", "--json", home=home, check=0,
                  timeout=400)
    doc = json.loads(proc.stdout)
    assert doc["level"] == "backstep" and doc["status"] == "published" and doc["trials"]["out_and_back"] == run_id
    assert doc["quality"]["heading_validated"] is False and doc["swing_rad"] == {k: 0.0 for k in "ABCDE"}
    assert Store.open(home).versions.read_published("AUV-B5")["level"] == "backstep"
    text = magcal("calibrate", "--vehicle", "AUV-B5", "--level", "backstep", home=home, check=0, timeout=400).stdout
    assert "level: backstep" in text and "heading not checked against GPS course" in text
