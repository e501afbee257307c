"""Issue 15 item 5, follow-up: ``magcal calibrate`` and ``magcal ingest --process`` refuse a
spin test in counts with an out-and-back run in mG before Prefect starts — one line on stderr,
naming both units, exit 2, Prefect never imported (``services.cli.main`` in a fresh interpreter,
``sys.modules`` looked at afterwards)."""

from __future__ import annotations

import json

import pytest

from tests.services.test_cli_first_day import _main_in_fresh_interpreter


@pytest.fixture(scope="module")
def mixed_units(tmp_path_factory):
    """A store holding AUV-01's spin test in counts; the out-and-back CSV beside it, not ingested."""
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv
    from storage.store import Store

    folder = tmp_path_factory.mktemp("mixed-units")
    sims = simulate_fleet_vehicle("AUV-01", seed=4)
    files = {}
    from tests.units_scaled_logs import in_units
    for kind, sim in zip(("calibration", "out_and_back"), sims):
        files[kind] = folder / f"{kind}.csv"
        # the run in mG must look like mG (issue 24 checks |H| against the IGRF at ingest)
        write_trial_csv(files[kind], in_units(sim.trial, "mG") if kind == "out_and_back" else sim.trial)
    home = folder / "home"
    spin = Store.open(home).trials.ingest_file(files["calibration"], vehicle_id="AUV-01", kind="calibration",
                                        units="counts")
    return {"home": home, "files": files, "spin": spin.trial_id}


def _one_line(proc) -> str:
    assert "no prefect" in proc.stdout and "rc 2" in proc.stdout, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("magcal: error: "), proc.stderr
    return lines[0]


def test_ingest_process_refuses_mixed_units_before_prefect(mixed_units):
    proc = _main_in_fresh_interpreter(["ingest", str(mixed_units["files"]["out_and_back"]), "--vehicle", "AUV-01",
                                       "--kind", "out_and_back", "--units", "mG", "--process", "--json",
                                       "--home", str(mixed_units["home"])])
    line = _one_line(proc)
    assert f"the calibration trial {mixed_units['spin']} is in counts" in line
    assert "is in mG" in line and "is stored but not processed" in line
    from storage.store import Store
    store = Store.open(mixed_units["home"])
    assert store.trials.latest_set("AUV-01")["out_and_back"]  # the trial was stored …
    assert store.runs.list("AUV-01")[1] == 0  # … and no calibration was started


def test_calibrate_refuses_mixed_units_before_prefect(mixed_units):
    from storage.store import Store
    store = Store.open(mixed_units["home"])
    store.trials.ingest_file(mixed_units["files"]["out_and_back"], vehicle_id="AUV-01", kind="out_and_back", units="mG")
    proc = _main_in_fresh_interpreter(["calibrate", "--vehicle", "AUV-01", "--home", str(mixed_units["home"])])
    line = _one_line(proc)
    assert f"{mixed_units['spin']} is in counts" in line and "is in mG" in line
