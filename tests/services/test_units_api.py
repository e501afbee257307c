"""Issue 15 item 5 through the API: the upload's units are one of counts/nT/uT/mG/G (µT for uT),
anything else is a one-line 422 before the body is stored; a calibration of trials in units that
cannot be fitted together is refused (409) before any run starts."""

from __future__ import annotations

from storage.store import Store

CSV = {"Content-Type": "text/csv"}


def test_unknown_units_are_422_in_one_line(fresh_client, fresh):
    eng = {**fresh.auth("engineer"), **CSV}
    before = fresh_client.get("/v1/trials", headers=eng).json()["count"]
    r = fresh_client.post("/v1/vehicles/AUV-01/trials", params={"kind": "validation", "units": "furlongs"},
                          content=fresh.files["parquet"].read_bytes(), headers=eng)
    assert r.status_code == 422
    body = r.json()
    assert "'furlongs' are not one of counts, nT, uT, mG, G" in body["detail"] and "\n" not in body["detail"]
    assert body["errors"] == [{"field": "query.units", "message": body["detail"], "type": "invalid_units"}]
    assert fresh_client.get("/v1/trials", headers=eng).json()["count"] == before


def test_units_are_read_as_the_store_spells_them(fresh_client, fresh):
    """µT is uT: the stored calibration log (counts) uploaded again as µT is a conflict naming uT."""
    eng = {**fresh.auth("engineer"), **CSV}
    data = fresh.files["calibration"].read_bytes()
    r = fresh_client.post("/v1/vehicles/AUV-01/trials", params={"kind": "calibration", "units": "µT"},
                          content=data, headers=eng)
    assert r.status_code == 409 and "in counts, not uT" in r.json()["detail"], r.text
    r = fresh_client.post("/v1/vehicles/AUV-01/trials", params={"kind": "calibration", "units": "counts"},
                          content=data, headers=eng)
    assert r.status_code == 200 and r.json()["created"] is False and r.json()["units"] == "counts"


def test_calibration_of_mixed_units_is_refused_before_any_run(fresh_client, fresh, tmp_path):
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    store = Store.open(fresh.home)
    table = pq.read_table(fresh.files["parquet"])  # a run in counts, scaled to look like mG (issue 24's check)
    k = 480.0 / np.median(np.linalg.norm(np.column_stack([table[c].to_numpy() for c in ("mag_x", "mag_y", "mag_z")]),
                                         axis=1))
    for c in ("mag_x", "mag_y", "mag_z"):
        table = table.set_column(table.schema.get_field_index(c), c, pa.array(table[c].to_numpy() * k))
    pq.write_table(table, tmp_path / "run-mG.parquet")
    run = store.trials.ingest_file(tmp_path / "run-mG.parquet", vehicle_id="AUV-01", kind="out_and_back", units="mG")
    runs_before = store.runs.list()[1]
    trials = {"calibration": fresh.trial_ids["calibration"], "out_and_back": run.trial_id}
    r = fresh_client.post("/v1/vehicles/AUV-01/calibrations", json={"trials": trials}, headers=fresh.auth("engineer"))
    assert r.status_code == 409, r.text
    detail = r.json()["detail"]
    assert f"{fresh.trial_ids['calibration']} is in counts" in detail and f"{run.trial_id} is in mG" in detail
    assert store.runs.list()[1] == runs_before


def test_the_units_parameter_is_documented(client):
    spec = client.get("/openapi.json").json()
    params = spec["paths"]["/v1/vehicles/{vehicle_id}/trials"]["post"]["parameters"]
    units = next(p for p in params if p["name"] == "units")
    assert "counts, nT, uT, mG, G" in units["description"]


def test_an_upload_whose_field_does_not_fit_its_units_is_422_with_its_code(fresh_client, fresh):
    """Issue 24: a run logged in counts (|raw| ~6,700) uploaded as nT is 70 x too weak for the earth."""
    eng = {**fresh.auth("engineer"), **CSV}
    before = fresh_client.get("/v1/trials", headers=eng).json()["count"]
    r = fresh_client.post("/v1/vehicles/AUV-01/trials", params={"kind": "out_and_back", "units": "nT"},
                          content=fresh.files["parquet"].read_bytes(), headers=eng)
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["code"] == "field_units_implausible" and "where IGRF gives" in body["detail"]
    assert "\n" not in body["detail"]
    assert fresh_client.get("/v1/trials", headers=eng).json()["count"] == before
