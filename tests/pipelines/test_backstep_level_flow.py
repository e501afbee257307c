"""Issue 17, the ``backstep`` level as the service runs it (real Prefect runs on a real store):
a vehicle whose out-and-back run has no GPS course is calibrated without the swing when its
minimum level allows it (``process_trial`` under ``min-level backstep``), the document says
``level: backstep`` and whether its heading was checked, the run record and the run report show
the level, and the validation trial's heading against GPS course is gated where it exists."""

from __future__ import annotations

import pyarrow.csv as pcsv
import pytest

from calibration.record import read_run_record
from calibration.simulate import TrialSettings, simulate_fleet_vehicle, write_trial_csv
from pipelines.flows import calibrate
from pipelines.flows import ingest_trial
from pipelines.flows import process_trial
from reports.run_report import run_report_html
from storage.store import Store

NO_COURSE = ("gps_course_deg", "gps_speed_mps", "gps_valid")


@pytest.fixture(scope="module")
def no_course_files(tmp_path_factory):
    """AUV-B2's spin test (a pier anomaly at the site), an out-and-back run logged without GPS
    course (dead-reckoned positions only) and a validation survey with GPS course, as CSV."""
    folder = tmp_path_factory.mktemp("backstep-files")
    sims = simulate_fleet_vehicle("AUV-B2", settings=TrialSettings(seed=3, site_anomaly_ned_nT=(150.0, -100.0, 300.0)),
                                  seed=3)
    files = {}
    for kind, sim in zip(("calibration", "out_and_back", "validation"), sims):
        files[kind] = folder / f"{kind}.csv"
        write_trial_csv(files[kind], sim.trial)
    table = pcsv.read_csv(files["out_and_back"])
    pcsv.write_csv(table.drop_columns(list(NO_COURSE)), files["out_and_back"])
    return sims, files


def test_min_level_backstep_makes_the_automatic_processing_calibrate_without_the_swing(tmp_path, no_course_files):
    _, files = no_course_files
    home = str(tmp_path)
    ingest_trial(str(files["calibration"]), "AUV-B2", "calibration", home=home)
    run = ingest_trial(str(files["out_and_back"]), "AUV-B2", "out_and_back", home=home)
    store = Store.open(home)
    assert "gps_course_deg" not in store.trials.get(run["trial_id"]).columns_present
    store.versions.set_min_level("AUV-B2", "backstep", actor="eng", reason="no GNSS course on this vehicle's runs")
    done = process_trial(run["trial_id"], home=home)
    assert done["action"] == "calibrated" and done["level"] == "backstep", done
    assert done["calibration"]["status"] == "published", done["calibration"]["reasons"]
    doc = Store.open(home).versions.read_published("AUV-B2")
    q = doc["quality"]
    assert doc["level"] == "backstep" and doc["swing_rad"] == {k: 0.0 for k in "ABCDE"}
    assert q["heading_validated"] is False and q["validation_heading_rms_deg"] is None
    assert abs(q["backstep_final_step_nT"]) < 20.0 and q["backstep_passes"] >= 1
    assert "heading not checked" in q["note"]
    gates = {g["name"] for g in q["gates"]}
    assert "swing_residual" not in gates and "validation_heading_rms" not in gates and "backstep_converged" in gates
    # The run: its steps (no swing_fit), its level in the record and in the report.
    record = Store.open(home).runs.get(done["calibration"]["run_id"])
    assert [s["step"] for s in record["steps"]] == ["sphere_fit", "backstep", "validation", "gates", "coefficients"]
    assert read_run_record(record).level == "backstep" and record["parameters"]["level"] == "backstep"
    html = run_report_html(record, {}, document=doc)
    assert "backstep — spin test and out-and-back corrections: no swing against GPS course" in html
    # Processing the same trial again calibrates nothing new.
    again = process_trial(run["trial_id"], home=home)
    assert again["action"] == "already_calibrated" and again["version"] == doc["version"]


def test_the_default_minimum_level_does_not_calibrate_at_level_backstep(tmp_path, no_course_files):
    """min-level swing (the default): the whole method runs as before and its swing step refuses
    the run without a course — never a backstep-level version by itself."""
    _, files = no_course_files
    home = str(tmp_path)
    ingest_trial(str(files["calibration"]), "AUV-B3", "calibration", home=home)
    run = ingest_trial(str(files["out_and_back"]), "AUV-B3", "out_and_back", home=home)
    done = process_trial(run["trial_id"], home=home)
    assert done["action"] == "calibrated" and done["level"] == "swing"  # the whole method, not a lower level
    assert done["calibration"]["status"] == "rejected"
    versions = Store.open(home).versions.list("AUV-B3")
    assert [v.get("level") for v in versions] != ["backstep"]


def test_a_validation_trial_with_gps_course_is_gated_at_level_backstep(tmp_path, no_course_files):
    sims, files = no_course_files
    home = str(tmp_path)
    for kind in ("calibration", "out_and_back", "validation"):
        ingest_trial(str(files[kind]), "AUV-B4", kind, home=home)
    outcome = calibrate("backstep", "AUV-B4", home=home)
    q = outcome["document"]["quality"]
    assert q["heading_validated"] is True and q["validation_heading_rms_deg"] > 2.0  # no swing: A etc. left
    # Honestly recorded: the heading gate fails (5.2 deg here against the 2 deg limit), so it is rejected.
    assert outcome["status"] == "rejected" and outcome["level"] == "backstep"
    assert any(r["code"] == "validation_heading_rms" for r in outcome["reasons"])
