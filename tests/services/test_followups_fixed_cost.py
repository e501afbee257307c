"""Issue 15 item 12 follow-up: the fixed cost of ``magcal calibrate`` — the heavy imports run
with the cyclic collector off and what they made is frozen afterwards, and ``Store.trials.load``
reads a trial's catalog record once."""

from __future__ import annotations

import dataclasses
import gc

import numpy as np
import pytest

from services.cli.lazy import imports_without_gc


@pytest.fixture
def collector_restored():
    enabled = gc.isenabled()
    yield
    (gc.enable if enabled else gc.disable)()


def test_imports_run_without_the_collector_and_are_frozen_after(collector_restored):
    gc.enable()
    frozen_before = gc.get_freeze_count()
    with imports_without_gc():
        assert not gc.isenabled()
        made = [[object()] for _ in range(1000)]  # what an import builds
    assert gc.isenabled() and gc.get_freeze_count() >= frozen_before + len(made)


def test_a_collector_turned_off_by_the_caller_stays_off(collector_restored):
    gc.disable()
    made = [[i] for i in range(1000)]  # young objects a freeze would move to the permanent generation
    frozen_before = gc.get_freeze_count()
    with imports_without_gc():
        pass
    # Nothing frozen (frozen objects may die meanwhile, so the count can only fall).
    assert not gc.isenabled() and gc.get_freeze_count() <= frozen_before
    del made


def test_the_collector_comes_back_when_an_import_fails(collector_restored):
    gc.enable()
    with pytest.raises(ImportError):
        with imports_without_gc():
            import magcal_no_such_module  # noqa: F401
    assert gc.isenabled()


def test_load_trial_opens_the_catalog_once(tmp_path, monkeypatch):
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv
    from storage.catalog import Catalog
    from storage.store import Store

    from tests.units_scaled_logs import in_units
    sim = simulate_fleet_vehicle("AUV-01", seed=2, rate_hz=1.0).calibration
    sim = dataclasses.replace(sim, trial=in_units(sim.trial, "mG"))  # issue 24: plausible as mG
    write_trial_csv(tmp_path / "spin.csv", sim.trial)
    store = Store.open(tmp_path / "home")
    trial_id = store.trials.ingest_file(tmp_path / "spin.csv", vehicle_id="AUV-01", kind="calibration", units="mG").trial_id
    opened = []
    connect = Catalog._connect
    monkeypatch.setattr(Catalog, "_connect", lambda self, read_only: opened.append(read_only) or connect(self, read_only))
    trial = store.trials.load(trial_id)
    assert opened == [True]
    np.testing.assert_allclose(trial.mag, sim.trial.mag * 100.0, atol=0.06)  # mG → nT (the CSV kept 0.001 mG)
