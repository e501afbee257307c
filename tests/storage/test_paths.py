"""User-given vehicle ids and file names never become raw paths."""

from __future__ import annotations

import os

import pytest

from storage_helpers import trial_columns, write_csv
from storage import InvalidIdentifierError, resolve_home, safe_source_name
from storage.paths import check_vehicle_id

BAD_IDS = ["", ".", "..", "../evil", "a/b", "/etc", "a\\b", "a\x00b", "-rf", " AUV", "AUV 01", "x" * 65, None, 7,
           "ünï"]


@pytest.mark.parametrize("vehicle_id", BAD_IDS)
def test_bad_vehicle_ids_are_refused(vehicle_id):
    with pytest.raises(InvalidIdentifierError, match="vehicle id"):
        check_vehicle_id(vehicle_id)


@pytest.mark.parametrize("vehicle_id", ["AUV-01", "auv_2", "A", "fleet.7", "x" * 64])
def test_good_vehicle_ids(vehicle_id):
    assert check_vehicle_id(vehicle_id) == vehicle_id


@pytest.mark.parametrize("vehicle_id", ["../evil", "/abs", "a/../../b", ""])
def test_store_api_refuses_bad_ids_before_touching_files(store, tmp_path, vehicle_id):
    path = write_csv(tmp_path / "a.csv", trial_columns(10))
    with pytest.raises(InvalidIdentifierError):
        store.trials.ingest_file(path, vehicle_id=vehicle_id, kind="calibration")
    with pytest.raises(InvalidIdentifierError):
        store.versions.published_path(vehicle_id)
    with pytest.raises(InvalidIdentifierError):
        store.versions.add(vehicle_id, {"bias": [0, 0, 0], "scale": [1, 1, 1]}, status="published")
    # (the DuckDB file's analytics copy for readers, issue 29, is the store's own, made at its start)
    analytics = ["analytics.duckdb"] if store._catalog.dialect == "duckdb" else []
    assert sorted(p.name for p in store.home.iterdir()) == sorted(
        analytics + ["auth", "catalog.duckdb", "catalog.lock", "published", "tmp", "trials"])


@pytest.mark.parametrize("name,expected", [
    ("../../etc/passwd", "passwd"), ("/abs/log.csv", "log.csv"), ("C:\\logs\\run 1.csv", "run 1.csv"),
    ("a\x00b.csv", "ab.csv"), ("..", "unnamed"), ("", "unnamed"), ("spin;rm -rf.csv", "spin_rm -rf.csv"),
])
def test_source_names_are_reduced_to_safe_labels(name, expected):
    assert safe_source_name(name) == expected


def test_trial_ids_are_checked(store):
    with pytest.raises(InvalidIdentifierError):
        store.trials.get("../t_0000")


def test_resolve_home(monkeypatch, tmp_path):
    monkeypatch.delenv("MAGCAL_HOME", raising=False)
    monkeypatch.chdir(tmp_path)
    assert resolve_home(None) == tmp_path / "magcal-data"
    monkeypatch.setenv("MAGCAL_HOME", str(tmp_path / "env"))
    assert resolve_home(None) == tmp_path / "env"
    assert resolve_home(tmp_path / "arg") == tmp_path / "arg"
    assert resolve_home("rel") == tmp_path / "rel"
    assert os.path.isabs(resolve_home("rel"))
