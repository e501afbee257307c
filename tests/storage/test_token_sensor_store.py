"""Tokens limited to one magnetometer (issue 17, migration 013) in the store: the catalog column,
the snapshot file, the refusals, and a lost catalog rebuilt from the snapshot keeps the sensor."""

from __future__ import annotations

import pytest

from storage import StoreError

from storage.store import Store, hash_secret
from storage.catalog import migrations


def test_migration_013_adds_the_sensor_column(store):
    assert 13 in {n for n, _, _ in migrations()}
    token_id, secret = store.tokens.create("vehicle", vehicle_id="AUV-01", sensor_id="rm3100-b")
    whole_id, whole = store.tokens.create("vehicle", vehicle_id="AUV-01")
    with store._catalog.shared() as con:
        rows = dict(con.execute("SELECT token_id, sensor_id FROM tokens").fetchall())
    assert rows == {token_id: "rm3100-b", whole_id: None}
    snapshot = store.tokens.read_snapshot()["tokens"]
    assert snapshot[hash_secret(secret)] == {"token_id": token_id, "role": "vehicle", "vehicle_id": "AUV-01",
                                             "sensor_id": "rm3100-b"}
    assert snapshot[hash_secret(whole)] == {"token_id": whole_id, "role": "vehicle", "vehicle_id": "AUV-01"}


def test_only_a_vehicle_token_names_a_valid_sensor(store):
    with pytest.raises(StoreError, match="only a vehicle token may be limited to a sensor"):
        store.tokens.create("engineer", sensor_id="rm3100-b")
    with pytest.raises(StoreError, match="sensor"):
        store.tokens.create("vehicle", vehicle_id="AUV-01", sensor_id="../x")
    assert store.tokens.list() == []


def test_a_rebuilt_catalog_keeps_the_token_sensor(tmp_path):
    from storage.repair import check_store, repair_store

    home = tmp_path / "home"
    store = Store.open(home)
    token_id, secret = store.tokens.create("vehicle", vehicle_id="AUV-01", sensor_id="rm3100-b")
    assert check_store(home).ok
    store.catalog_path.unlink()
    repair_store(home)
    again = Store.open(home)
    assert {t["token_id"]: t["sensor_id"] for t in again.tokens.list()} == {token_id: "rm3100-b"}
    assert again.tokens.read_snapshot()["tokens"][hash_secret(secret)]["sensor_id"] == "rm3100-b"
