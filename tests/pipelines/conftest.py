"""One Prefect test harness for the whole pipelines test run (11-16 s to start), and simulated
trial sets written as CSV files once per session."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.simulate import simulate_fleet_vehicle, write_trial_csv


@pytest.fixture(scope="session", autouse=True)
def prefect_harness():
    from prefect.testing.utilities import prefect_test_harness
    with prefect_test_harness(server_startup_timeout=90):
        yield


@pytest.fixture(scope="session")
def axis_aligned_set(tmp_path_factory):
    """AUV-01's simulated spin test, out-and-back and validation (10 Hz) and their CSV files."""
    folder = tmp_path_factory.mktemp("sim-auv01")
    sims = simulate_fleet_vehicle("AUV-01", seed=5)
    files = {}
    for kind, sim in zip(("calibration", "out_and_back", "validation"), sims):
        files[kind] = folder / f"{kind}.csv"
        write_trial_csv(files[kind], sim.trial)
    return sims, files


@pytest.fixture(scope="session")
def heading_rms_against_truth():
    return heading_rms_against_truth_deg


def heading_rms_against_truth_deg(document: dict, sim) -> float:
    from calibration.coefficients import CoefficientSet
    coefficients = CoefficientSet.from_document(document)
    heading = coefficients.heading_deg(sim.trial.mag, sim.trial.roll_deg, sim.trial.pitch_deg)
    err = (heading - sim.true_heading_deg + 180.0) % 360.0 - 180.0
    return float(np.sqrt(np.mean(err**2)))
