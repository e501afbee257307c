"""Issue 15 item 5 through Prefect's real runtime: a calibration's trials in units that cannot be
fitted together are refused by the automatic processing and by the calibration flow before any fit
(no run recorded); trials in a physical unit are fitted in nT and the document says so."""

from __future__ import annotations

import numpy as np
import pytest

from pipelines.flows import calibrate
from pipelines.flows import process_trial
from storage.errors import UnitsMismatchError
from storage.store import Store
from tests.units_scaled_logs import factor_to, write_in_units


def _ingest(home, files, units: dict) -> dict:
    store = Store.open(home)
    return {kind: store.trials.ingest_file(path, vehicle_id="AUV-01", kind=kind, units=units[kind]).trial_id
            for kind, path in files.items() if kind in units}


def test_mixed_units_are_refused_before_any_fit(tmp_path, axis_aligned_set):
    sims, files = axis_aligned_set
    files = dict(files, out_and_back=write_in_units(tmp_path / "run-mG.csv", sims[1].trial, "mG"))  # issue 24
    ids = _ingest(tmp_path / "home", files, {"calibration": "counts", "out_and_back": "mG"})
    home = str(tmp_path / "home")
    with pytest.raises(UnitsMismatchError, match="in counts .* in mG"):
        process_trial(ids["out_and_back"], home=home)  # what an upload or the inbox starts
    with pytest.raises(UnitsMismatchError):
        calibrate("swing", "AUV-01", home=home)
    assert Store.open(home).runs.list()[1] == 0 and Store.open(home).versions.list("AUV-01") == []


def test_documents_say_their_raw_units_and_mG_is_fitted_in_nT(tmp_path, axis_aligned_set):
    _, files = axis_aligned_set
    units = {"calibration": "counts", "out_and_back": "counts", "validation": "counts"}
    _ingest(tmp_path / "counts", files, units)
    in_counts = calibrate("swing", "AUV-01", home=str(tmp_path / "counts"))
    sims, _ = axis_aligned_set
    k = factor_to(sims[0].trial, "mG")  # one sensor: one factor (issue 24 checks |H| at ingest)
    in_mG = {kind: write_in_units(tmp_path / f"{kind}-mG.csv", sim.trial, "mG", k)
             for kind, sim in zip(("calibration", "out_and_back", "validation"), sims)}
    _ingest(tmp_path / "mG", in_mG, {k: "mG" for k in units})
    in_mG = calibrate("swing", "AUV-01", home=str(tmp_path / "mG"))
    assert in_counts["document"]["raw_units"] == "counts" and in_mG["document"]["raw_units"] == "nT"
    assert in_counts["document"]["model"] == in_mG["document"]["model"]
    # The numbers times k read as mG are 100 k nT each: the bias and scale scale by 100 k.
    np.testing.assert_allclose(np.asarray(in_mG["document"]["bias"]),
                               100 * k * np.asarray(in_counts["document"]["bias"]), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(in_mG["document"]["scale"]),
                               100 * k * np.asarray(in_counts["document"]["scale"]), rtol=1e-5)


def test_a_drift_check_refuses_a_mission_in_other_units(tmp_path, axis_aligned_set):
    from pipelines.flows import drift_check

    _, files = axis_aligned_set
    home = tmp_path / "home"
    store = Store.open(home)
    mission = store.trials.ingest_file(files["validation"], vehicle_id="AUV-01", kind="mission", units="counts")
    store.versions.add("AUV-01", {"model": "axis-aligned", "bias": [-186500.0, 138500.0, -517100.0],
                                 "scale": [19.9, 9.2, 26.1], "raw_units": "nT", "trials": {}}, status="published")
    with pytest.raises(UnitsMismatchError, match="fitted on raw readings in nT, but the mission trial .* is in counts"):
        drift_check("AUV-01", mission.trial_id, home=str(home))
    assert store.drift.list("AUV-01")[1] == 0


def test_the_inbox_takes_compressed_csv(tmp_path, axis_aligned_set):
    import pyarrow as pa
    import pyarrow.csv as pcsv

    from pipelines.inbox import InboxWatcher

    _, files = axis_aligned_set
    inbox = tmp_path / "inbox"
    (inbox / "AUV-01" / "calibration").mkdir(parents=True)
    dropped = inbox / "AUV-01" / "calibration" / "spin.csv.zst"
    with pa.CompressedOutputStream(str(dropped), "zstd") as out:
        pcsv.write_csv(pcsv.read_csv(files["calibration"]), out)
    watcher = InboxWatcher(inbox, str(tmp_path / "home"))
    [outcome] = watcher.process_batch([dropped])
    assert outcome["status"] == "processed", outcome
    assert outcome["processing"]["action"] == "waiting"  # no out-and-back yet
    assert Store.open(tmp_path / "home").trials.get(outcome["trial_id"]).n_rows == outcome["n_rows"] > 0
