"""Issue 17 in the CLI: `magcal calibrate` refuses a spin-only vehicle in one line that
mentions `--level spin`, `--level spin` calibrates it (real Prefect in a subprocess), and
`magcal min-level` shows and sets the automatic processing's minimum level."""

from __future__ import annotations

import json

import pytest

from test_cli_commands import magcal, one_line_error

from storage.store import Store


@pytest.fixture
def spin_only(tmp_path, trial_files):
    home = tmp_path / "home"
    store = Store.open(home)
    record = store.trials.ingest_file(trial_files["files"]["calibration"], vehicle_id="ROV-9", kind="calibration")
    return home, record.trial_id


def test_a_spin_only_vehicle_is_refused_in_one_line_naming_level_spin(spin_only):
    home, spin_id = spin_only
    line = one_line_error(magcal("calibrate", "--vehicle", "ROV-9", home=home))
    assert "no out_and_back trial" in line and spin_id in line
    assert "magcal calibrate --vehicle ROV-9 --level spin" in line
    assert Store.open(home).versions.list("ROV-9") == []


def test_level_spin_calibrates_from_the_spin_test_alone(spin_only):
    home, spin_id = spin_only
    proc = magcal("calibrate", "--vehicle", "ROV-9", "--level", "spin", "--json", home=home, check=0, timeout=400)
    doc = json.loads(proc.stdout)
    assert doc["level"] == "spin" and doc["status"] == "published" and doc["trials"] == {"calibration": spin_id}
    served = Store.open(home).versions.read_published("ROV-9")
    assert served["level"] == "spin" and served["quality"]["predicted_heading_sigma_deg"] > 0
    refused = magcal("calibrate", "--vehicle", "ROV-9", "--level", "spin", "--out-and-back-trial", "t_0", home=home)
    assert "--level spin uses the spin test alone" in one_line_error(refused)


def test_min_level_shows_and_sets_the_vehicles_minimum(spin_only):
    home, _ = spin_only
    shown = magcal("min-level", "--vehicle", "ROV-9", home=home, check=0).stdout
    assert "level swing or above" in shown and "the default" in shown
    assert "--reason" in one_line_error(magcal("min-level", "--vehicle", "ROV-9", "--set", "spin", home=home))
    out = magcal("min-level", "--vehicle", "ROV-9", "--set", "spin", "--reason", "tethered, no GPS", "--json",
                 home=home, check=0)
    assert json.loads(out.stdout)["min_level"] == "spin"
    assert Store.open(home).versions.min_level("ROV-9")["reason"] == "tethered, no GPS"
    assert "no vehicle ROV-8" in one_line_error(magcal("min-level", "--vehicle", "ROV-8", home=home))
