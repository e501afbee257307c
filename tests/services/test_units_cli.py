"""Issue 15 item 5 on the command line: ``magcal ingest --units`` takes counts/nT/uT/mG/G (µT for
uT); anything else is one line on stderr, exit 2, nothing stored."""

from __future__ import annotations

import json

from service_helpers import magcal, one_line_error


def _log(tmp_path):
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv
    path = tmp_path / "spin.csv"
    write_trial_csv(path, simulate_fleet_vehicle("AUV-01", seed=3).calibration.trial)
    return path


def test_unknown_units_are_refused_in_one_line(tmp_path):
    home = tmp_path / "home"
    line = one_line_error(magcal("ingest", _log(tmp_path), "--vehicle", "AUV-01", "--kind", "calibration",
                                 "--units", "furlongs", "--home", home))
    assert "units 'furlongs' are not one of counts, nT, uT, mG, G" in line
    from storage.store import Store
    assert Store.open(home).trials.list()[1] == 0


def test_micro_tesla_is_stored_as_uT(tmp_path):
    from calibration.simulate import simulate_fleet_vehicle
    from tests.units_scaled_logs import write_in_units
    path = write_in_units(tmp_path / "spin-uT.csv", simulate_fleet_vehicle("AUV-01", seed=3).calibration.trial, "uT")
    proc = magcal("ingest", path, "--vehicle", "AUV-01", "--kind", "calibration", "--units", "µT",
                  "--json", "--home", tmp_path / "home", check=0)
    assert json.loads(proc.stdout)["trial"]["units"] == "uT"


def test_help_lists_the_units():
    text = " ".join(magcal("ingest", "--help", check=0).stdout.split())
    assert "nT, uT (or µT), mG or G" in text and "counts:SENSOR" in text
