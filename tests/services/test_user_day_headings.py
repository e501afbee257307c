"""Issue 24: the README's user day, step 7 included, gives headings within 1° of the truth.

Runs the day's own commands on `magcal simulate` output (a sensor in mG): ingest the spin test
and the run (CSV, --units mG) and the survey (.BIN), calibrate, then `magcal apply` the mission
log with no --units (its units are those the vehicle's trials were stored in) and the survey
.BIN (read by apply itself), and compares heading_deg with the true headings the simulator wrote
(mission-truth.csv, survey-truth.csv). Before issue 24, apply read the mG readings as nT and
its headings were 90-100° off, with exit 0.
"""

from __future__ import annotations

import numpy as np
import pyarrow.csv as pcsv
import pyarrow.parquet as pq

from service_helpers import magcal

MAX_HEADING_ERROR_DEG = 1.0


def _heading_error_deg(calibrated, truth_csv) -> np.ndarray:
    """|heading_deg − true heading| on the samples of the calibrated log [deg], matched by time."""
    truth = pcsv.read_csv(truth_csv)
    t_true = truth.column("time").to_numpy()
    table = pq.read_table(calibrated)
    time = table.column("time")
    t = (time.cast("int64").to_numpy() / 1e6 if str(time.type).startswith("timestamp")
         else time.to_numpy().astype(float))
    index = np.searchsorted(t_true, t)
    index = np.clip(index, 0, t_true.size - 1)
    assert np.abs(t_true[index] - t).max() < 1e-3  # every calibrated sample has its truth
    error = table.column("heading_deg").to_numpy() - truth.column("true_heading_deg").to_numpy()[index]
    return np.abs((error + 180.0) % 360.0 - 180.0)


def test_the_readme_day_applies_headings_within_a_degree(tmp_path):
    sample, home = tmp_path / "sample", tmp_path / "home"
    magcal("simulate", "--scenario", "axis-aligned", "-o", sample, check=0)
    for name, kind, extra in (("spin.csv", "calibration", ("--units", "mG")), ("run.csv", "out_and_back", ("--units", "mG")),
                              ("survey.BIN", "validation", ("--compass", "0"))):
        magcal("ingest", sample / name, "--vehicle", "AUV-01", "--kind", kind, *extra, home=home, check=0)
    magcal("calibrate", "--vehicle", "AUV-01", "--tolerance-nt", "20", home=home, check=0, timeout=600)
    magcal("apply", "--vehicle", "AUV-01", sample / "mission.csv", "-o", tmp_path / "mission-calibrated.parquet",
           home=home, check=0)
    mission = _heading_error_deg(tmp_path / "mission-calibrated.parquet", sample / "mission-truth.csv")
    assert np.percentile(mission, 99) < MAX_HEADING_ERROR_DEG, np.percentile(mission, [50, 99, 100])
    magcal("apply", "--vehicle", "AUV-01", sample / "survey.BIN", "--compass", "0", "-o",
           tmp_path / "survey-calibrated.parquet", home=home, check=0)
    survey = _heading_error_deg(tmp_path / "survey-calibrated.parquet", sample / "survey-truth.csv")
    assert np.percentile(survey, 99) < MAX_HEADING_ERROR_DEG, np.percentile(survey, [50, 99, 100])
    # Declared units win, and a wrong declaration is refused for an ArduPilot log in one line.
    proc = magcal("apply", "--vehicle", "AUV-01", sample / "survey.BIN", "--units", "nT", "-o",
                  tmp_path / "x.parquet", home=home)
    assert proc.returncode == 2 and "magnetometer is in mG, not 'nT'" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "x.parquet").exists()
