"""Issue 24 item 7 through the store and the CLI: ``magcal simulate --scenario surface`` (a
surface vessel, GPS throughout, never diving), ingested and calibrated with the whole method
(``magcal calibrate``, level swing) — once from the sample set's CSVs, once from ArduPilot
DataFlash logs (storage/dataflash_writer.py; positions throughout) — lands within 0.3° of the
simulator's true heading on the validation survey."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.coefficients import CoefficientSet
from fleet.apply import raw_unit_factor
from service_helpers import magcal
from services.cli.simulate import simulate_sample_set
from storage.dataflash_writer import write_dataflash

pytestmark = pytest.mark.slow

VEHICLE, SEED = "USV-S1", 5
#: The issue's target: validation heading RMS against the true heading [deg].
MAX_TRUTH_HEADING_RMS_DEG = 0.3


@pytest.fixture(scope="module")
def sample_set(tmp_path_factory):
    folder = tmp_path_factory.mktemp("surface")
    proc = magcal("simulate", "--scenario", "surface", "-o", folder, "--vehicle", VEHICLE, "--seed", SEED, "--json",
                  check=0)
    manifest = json.loads(proc.stdout)
    truth, sims, _ = simulate_sample_set("surface", vehicle_id=VEHICLE, seed=SEED)
    return folder, manifest, truth, sims


def _calibrate(home, files: dict) -> dict:
    for kind, (path, units) in files.items():
        magcal("ingest", path, "--vehicle", VEHICLE, "--kind", kind, *(("--units", units) if units else ()),
               home=home, check=0)
    proc = magcal("calibrate", "--vehicle", VEHICLE, "--json", home=home, check=0, timeout=600)
    return json.loads(proc.stdout)


def _heading_rms_against_truth_deg(document: dict, sim) -> float:
    coefficients = CoefficientSet.from_document(document)
    raw = sim.trial.mag * raw_unit_factor(document, "mG")  # the simulated log is in mG
    heading = coefficients.heading_deg(raw, sim.trial.roll_deg, sim.trial.pitch_deg)
    err = (heading - sim.true_heading_deg + 180.0) % 360.0 - 180.0
    return float(np.sqrt(np.mean(err[sim.underway] ** 2)))


def _check(document: dict, sims, what: str) -> float:
    assert document["status"] == "published" and document["level"] == "swing", document.get("reasons")
    deg = _heading_rms_against_truth_deg(document, sims.validation)
    q = document["quality"]
    print(f"surface vessel from {what}: validation heading RMS {deg:.3f} deg against the true heading "
          f"({q['validation_heading_rms_deg']:.3f} deg against GPS course), model {q['model_choice']['chosen']}")
    assert deg < MAX_TRUTH_HEADING_RMS_DEG
    return deg


def test_the_surface_scenario_is_a_sample_set_with_gps_throughout(sample_set):
    folder, manifest, truth, sims = sample_set
    assert manifest["scenario"] == "surface" and manifest["truth"]["misalignment_deg"] == [0.0, 0.0, 1.5]
    for sim in (sims.out_and_back, sims.validation):
        assert sim.trial.gps_valid.all() and np.nanmax(sim.trial.depth_m) < 1.0
    # The files are the simulated trials.
    assert manifest["files"]["run.csv"]["rows"] == sims.out_and_back.trial.n_samples


def test_a_surface_vessel_calibrates_from_its_csv_logs(sample_set, tmp_path):
    folder, _, _, sims = sample_set
    document = _calibrate(tmp_path / "home", {"calibration": (folder / "spin.csv", "mG"),
                                              "out_and_back": (folder / "run.csv", "mG"),
                                              "validation": (folder / "survey.csv", "mG")})
    _check(document, sims, "CSV")


def test_a_surface_vessel_calibrates_from_its_dataflash_logs(sample_set, tmp_path):
    folder, manifest, _, sims = sample_set
    onboard = manifest["onboard_offsets_mG"]
    for name, sim in (("spin.BIN", sims.calibration), ("run.BIN", sims.out_and_back)):
        write_dataflash(tmp_path / name, sim.trial, onboard_offsets_mG=onboard)
    document = _calibrate(tmp_path / "home", {"calibration": (tmp_path / "spin.BIN", None),
                                              "out_and_back": (tmp_path / "run.BIN", None),
                                              "validation": (folder / "survey.BIN", None)})
    _check(document, sims, "DataFlash .BIN")
