"""``magcal apply`` with thruster-current compensation (issue 16), run as the installed script.

A published ``full`` document with ``current_comp`` (fitted on the simulated thruster vehicle)
is applied to the validation log with its ``current_a`` column; the same log without the
column is refused with a one-line error that names the channel, and nothing is written.
"""

from __future__ import annotations

import csv
from dataclasses import replace

import numpy as np
import pytest

from service_helpers import magcal, one_line_error


@pytest.fixture(scope="module")
def thruster_store(tmp_path_factory):
    from calibration.method import coefficient_document, run_full_step
    from calibration.reference import reference_for_trial
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv
    from storage.store import Store

    folder = tmp_path_factory.mktemp("thruster-cli")
    sims = simulate_fleet_vehicle("AUV-03", preset="thruster", rate_hz=5.0, seed=2)
    step = run_full_step(sims.calibration.trial, sims.out_and_back.trial, sims.validation.trial)
    assert step.coefficients.current_comp, "the fit must estimate the compensation"
    doc = coefficient_document(vehicle_id="AUV-03", coefficients=step.coefficients,
                               reference=reference_for_trial(sims.calibration.trial), quality={}, trials={})
    doc.pop("vehicle_id")
    home = folder / "home"
    store = Store.open(home)
    store.versions.add("AUV-03", doc, status="published")
    plain = {k: v for k, v in doc.items() if k != "current_comp"}
    store.versions.add("AUV-04", plain, status="published")
    with_current = folder / "validation.csv"
    write_trial_csv(with_current, sims.validation.trial)
    without = folder / "validation-no-current.csv"
    write_trial_csv(without, replace(sims.validation.trial, currents={}))
    return {"home": home, "folder": folder, "sim": sims.validation, "with": with_current, "without": without}


def _heading_rms_deg(path, sim) -> float:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    psi = np.array([float(r["heading_deg"]) for r in rows])
    uw = sim.underway
    err = (psi[uw] - sim.true_heading_deg[uw] + 180.0) % 360.0 - 180.0
    return float(np.sqrt(np.mean(err ** 2)))


def test_apply_compensates_from_the_log_current(thruster_store):
    out = thruster_store["folder"] / "applied.csv"
    magcal("apply", "--vehicle", "AUV-03", thruster_store["with"], "-o", out, home=thruster_store["home"], check=0)
    rms = _heading_rms_deg(out, thruster_store["sim"])
    # The same coefficients without their compensation: the heading follows the speed.
    plain = thruster_store["folder"] / "applied-plain.csv"
    magcal("apply", "--vehicle", "AUV-04", thruster_store["with"], "-o", plain, home=thruster_store["home"], check=0)
    rms_plain = _heading_rms_deg(plain, thruster_store["sim"])
    assert rms < 0.25 and rms_plain > 2 * rms


def test_apply_refuses_a_log_without_the_channel(thruster_store):
    out = thruster_store["folder"] / "nothing.csv"
    line = one_line_error(magcal("apply", "--vehicle", "AUV-03", thruster_store["without"], "-o", out,
                                 home=thruster_store["home"]))
    assert "current_a" in line and "no such column" in line
    assert not out.exists()
