"""Issue 15 item 7: the API's run summary leads with the published model, the other beside it."""

from __future__ import annotations

from storage.store import Store


def _choice(chosen: str) -> dict:
    return {"chosen": chosen, "reason": "test", "models": "both", "full_error": None,
            "axis-aligned": {"heading_rms_deg": 0.51, "heading_max_deg": 1.9, "total_rms_error_nT": 120.0,
                             "gates_passed": True},
            "full": {"heading_rms_deg": 0.36, "heading_max_deg": 1.2, "total_rms_error_nT": 15.0, "gates_passed": True}}


def test_run_summary_headline_is_the_published_model(fresh, fresh_client):
    store = Store.open(fresh.home)
    run_id = store.runs.create("AUV-01", inputs={"trials": dict(fresh.trial_ids)}, parameters={})
    # The metrics as fleet.calibration_run.CalibrationRun.decide_and_store records them: the published model's quality.
    quality = {"model": "full", "validation_heading_rms_deg": 0.36, "validation_heading_max_deg": 1.2,
               "validation_total_rms_nT": 15.0, "gates_passed": True, "model_choice": _choice("full")}
    store.runs.finish(run_id, "succeeded", metrics=quality, gates=[{"name": "validation_heading_rms", "passed": True,
                                                                   "value": 0.36, "limit": 2.0, "code": "validation_heading_rms",
                                                                   "message": "within"}])
    for r in (fresh_client.get(f"/v1/calibrations/{run_id}", headers=fresh.auth("engineer")),
              fresh_client.get("/v1/calibrations?status=succeeded", headers=fresh.auth("engineer"))):
        assert r.status_code == 200, r.text
        body = r.json()
        run = body if "run_id" in body else next(x for x in body["data"] if x["run_id"] == run_id)
        h = run["headline"]
        assert h["model"] == "full" and h["heading_rms_deg"] == 0.36 and h["total_rms_nT"] == 15.0
        assert h["other"]["model"] == "axis-aligned" and h["other"]["heading_rms_deg"] == 0.51
    # The seeded run fitted the paper's model alone (calibration.method.calibrate, no model
    # choice): the headline is its own recorded figures, axis-aligned, with nothing beside.
    r = fresh_client.get(f"/v1/calibrations/{fresh.run_id}", headers=fresh.auth("engineer"))
    seeded = store.runs.get(fresh.run_id)["metrics"]
    assert seeded["model"] is None and seeded["model_choice"] is None
    h = r.json()["headline"]
    assert (h["model"], h["other"]) == ("axis-aligned", None)
    assert h["heading_rms_deg"] == seeded["validation_heading_rms_deg"] and 0 < h["heading_rms_deg"] < 2.0
    assert h["total_rms_nT"] == seeded["validation_total_rms_nT"] and h["total_rms_nT"] > 0
    # The schema documents it.
    schema = fresh_client.get("/openapi.json").json()["components"]["schemas"]
    assert "headline" in schema["RunPublic"]["properties"] and "RunHeadlinePublic" in schema
