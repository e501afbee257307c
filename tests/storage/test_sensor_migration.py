"""A store written before versions were per sensor (schema 11, ``published/<vehicle>.json``)
opens with migration 012: each version's sensor is its document's, the old published files keep
being served, and a named sensor's old file moves to ``published/<vehicle>/<sensor>.json``."""

from __future__ import annotations

import datetime as dt
import json

from storage.store import Store
from storage.catalog import Catalog, migrate


def _old_store(home):
    """Schema 11 with AUV-01 (unnamed sensor, v1 superseded, v2 published) and AUV-02 (compass
    rm3100-b, v1 published), and their published files as that magcal wrote them."""
    home.mkdir()
    (home / "published").mkdir()
    catalog = Catalog(home)
    now = dt.datetime(2026, 6, 1)
    docs = {("AUV-01", 1): {"bias": [0, 0, 0], "scale": [1, 1, 1]},
            ("AUV-01", 2): {"bias": [1, 1, 1], "scale": [1, 1, 1]},
            ("AUV-02", 1): {"bias": [2, 2, 2], "scale": [1, 1, 1], "sensor_id": "rm3100-b"}}
    status = {("AUV-01", 1): "superseded", ("AUV-01", 2): "published", ("AUV-02", 1): "published"}
    with catalog.exclusive() as con:
        assert migrate(con, upto=11)[-1] == 11
        for vehicle in ("AUV-01", "AUV-02"):
            con.execute("INSERT INTO vehicles VALUES (?, ?)", [vehicle, now])
        for (vehicle, version), doc in docs.items():
            stored = dict(doc, vehicle_id=vehicle, version=version, status=status[(vehicle, version)],
                          created_at="2026-06-01T00:00:00Z")
            con.execute("INSERT INTO coefficient_versions VALUES (?, ?, ?, ?, NULL, NULL, '[]', ?, ?)",
                        [vehicle, version, status[(vehicle, version)], json.dumps(stored, sort_keys=True), now, now])
            if status[(vehicle, version)] == "published":
                (home / "published" / f"{vehicle}.json").write_text(json.dumps(stored, sort_keys=True, indent=1))
        con.execute("INSERT INTO audit_log (acted_at, actor, action, vehicle_id, version, previous_version, reason) "
                    "VALUES (?, 'pipeline', 'publish', 'AUV-02', 1, NULL, 'new version')", [now])


def test_an_old_store_keeps_serving_its_published_files(tmp_path):
    home = tmp_path / "home"
    _old_store(home)
    store = Store.open(home)
    with Catalog(home).shared() as con:
        sensors = con.execute("SELECT vehicle_id, version, sensor_id FROM coefficient_versions "
                              "ORDER BY vehicle_id, version").fetchall()
        audited = con.execute("SELECT vehicle_id, sensor_id FROM audit_log").fetchall()
    assert sensors == [("AUV-01", 1, "default"), ("AUV-01", 2, "default"), ("AUV-02", 1, "rm3100-b")]
    assert audited == [("AUV-02", "rm3100-b")]
    assert json.loads((home / "published" / "AUV-01.json").read_text())["version"] == 2  # the same file
    assert store.versions.read_published("AUV-01")["version"] == 2
    assert not (home / "published" / "AUV-02.json").exists()  # moved: it was the named sensor's
    assert store.versions.read_published("AUV-02")["sensor_id"] == "rm3100-b"
    assert store.versions.read_published("AUV-02", "rm3100-b")["bias"] == [2, 2, 2]

    from fastapi.testclient import TestClient
    from config.settings import MagcalSettings
    from services.app import create_app
    _, secret = store.tokens.create("vehicle", vehicle_id="AUV-01")
    with TestClient(create_app(MagcalSettings(home=home)), raise_server_exceptions=False) as client:
        got = client.get("/v1/vehicles/AUV-01/coefficients/latest", headers={"Authorization": f"Bearer {secret}"})
    assert got.status_code == 200 and got.json()["version"] == 2 and got.json()["bias"] == [1, 1, 1]


def test_a_served_file_written_the_old_way_without_opening_the_store(tmp_path):
    # An API replica whose files an older magcal wrote: the cache reads published/<vehicle>.json.
    from services.cache import PublishedDocumentCache
    published = tmp_path / "published"
    published.mkdir()
    (published / "AUV-07.json").write_text(json.dumps({"vehicle_id": "AUV-07", "version": 4, "bias": [0, 0, 0],
                                                        "scale": [1, 1, 1], "status": "published"}))
    from services.signing import load_or_create_key
    cache = PublishedDocumentCache(published, load_or_create_key(tmp_path / "signing.pem"))
    served = cache.get("AUV-07")
    assert served.version == 4 and served.sensor_id == "default"
    assert cache.get("AUV-07", "default").body == served.body
    assert cache.get("AUV-07", "rm3100-b") is None


def test_repair_rebuilds_one_published_version_per_sensor(tmp_path):
    from storage.repair import check_store, repair_store
    from storage_helpers import document
    home = tmp_path / "home"
    store = Store.open(home)
    store.versions.add("AUV-03", document(), status="published")                                   # v1 unnamed
    store.versions.add("AUV-03", document(bias=(1, 1, 1), sensor_id="97539"), status="published")  # v2
    store.versions.add("AUV-03", document(bias=(2, 2, 2), sensor_id="97539"), status="published")  # v3
    store.versions.rollback("AUV-03", 2, actor="eng", reason="compass 97539 back to v2")
    assert check_store(home).ok
    (home / "catalog.duckdb").unlink()
    repair_store(home)
    repaired = Store.open(home)
    assert [(v["version"], v["sensor_id"], v["status"]) for v in repaired.versions.list("AUV-03")] == [
        (1, "default", "published"), (2, "97539", "published"), (3, "97539", "superseded")]
    assert [a["sensor_id"] for a in repaired.versions.audit_log("AUV-03")] == ["default", "97539", "97539", "97539"]
    assert check_store(home).ok
