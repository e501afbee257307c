"""Issue 14 item 1: GET /v1/calibrations/{run_id} serves the typed run record, schema and all."""

from __future__ import annotations

import json
from pathlib import Path

import duckdb

from storage.store import Store

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "run_record_v1.json"
FREE_FORM = ({}, {"type": "object"}, {"additionalProperties": True, "type": "object"})


def _free_form_paths(schemas: dict, root: str) -> tuple[set, list]:
    """The component schemas reachable from ``root`` and the places where one is a free-form object."""
    seen, bad = set(), []

    def walk(node, path):
        if isinstance(node, dict):
            if "$ref" in node:
                name = node["$ref"].rsplit("/", 1)[-1]
                if name not in seen:
                    seen.add(name)
                    walk(schemas[name], name)
                return
            if node in FREE_FORM or node.get("additionalProperties") is True:
                bad.append(path)
            for key, value in node.items():
                if key in ("properties",):
                    for name, prop in value.items():
                        if prop in FREE_FORM:
                            bad.append(f"{path}.{name}")
                        walk(prop, f"{path}.{name}")
                elif key not in ("default", "examples", "description", "title"):
                    walk(value, f"{path}.{key}")
        elif isinstance(node, list):
            for i, value in enumerate(node):
                walk(value, f"{path}[{i}]")

    walk(schemas[root], root)
    return seen, bad


def test_the_run_schema_lists_every_field(client):
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    seen, bad = _free_form_paths(schemas, "RunDetailPublic")
    assert bad == []
    assert {"SphereFitStepRecord", "BackstepStepRecord", "FullFitStepRecord", "ChooseModelStepRecord",
            "PassRecord", "GatePublic", "ReasonPublic", "FullFitRecord", "RunMetrics"} <= seen
    assert "return" in schemas["PassRecord"]["properties"]
    assert "axis-aligned" in schemas["ChoiceRecord"]["properties"]
    assert set(schemas["GatePublic"]["properties"]) >= {"name", "passed", "value", "limit", "code", "message"}
    assert schemas["RunDetailPublic"]["properties"]["steps"]["items"]["discriminator"]["propertyName"] == "step"


def test_a_run_is_served_as_the_current_schema_version(client, seeded):
    run = client.get(f"/v1/calibrations/{seeded.run_id}", headers=seeded.auth("engineer")).json()
    assert run["schema_version"] == 2
    steps = {s["step"]: s for s in run["steps"]}
    assert run["inputs"]["trials"] == {k: seeded.trial_ids[k] for k in ("calibration", "out_and_back", "validation")}
    assert steps["sphere_fit"]["inputs"]["n_samples"] == steps["sphere_fit"]["outputs"]["fit"]["n_samples"] > 0
    assert steps["backstep"]["outputs"]["result"]["passes"][-1]["return"]["n_samples"] > 0
    assert run["passes"] == steps["backstep"]["outputs"]["result"]["passes"]


def test_a_version_1_run_in_the_store_is_served_upgraded(fresh, fresh_client):
    """A run written before the record was typed (no schema_version), read from a real catalog."""
    v1 = json.loads(FIXTURE.read_text())
    store = Store.open(fresh.home)
    run_id = store.runs.create("AUV-01", inputs=v1["inputs"], parameters=v1["parameters"])
    store.runs.finish(run_id, "succeeded", metrics=v1["metrics"], gates=[], version=None)
    with duckdb.connect(str(Path(fresh.home) / "catalog.duckdb")) as con:  # as the old code wrote it (no codes)
        con.execute("UPDATE calibration_runs SET inputs = ? WHERE run_id = ?", [json.dumps(v1["inputs"]), run_id])
        for seq, step in enumerate(v1["steps"], start=1):  # untyped steps, as they were recorded then
            con.execute("INSERT INTO run_steps VALUES (?, ?, ?, ?, ?, ?, now())",
                        [run_id, seq, step["step"], json.dumps(step["inputs"]), json.dumps(step["outputs"]),
                         step["duration_s"]])
        for seq, p in enumerate(v1["passes"], start=1):
            con.execute("INSERT INTO backstep_passes VALUES (?, ?, ?)", [run_id, seq, json.dumps(p)])
        for i, gate in enumerate(v1["gates"], start=1):  # gates with threshold/reason, no code
            con.execute("INSERT INTO gate_results VALUES (?, ?, ?, ?, ?)",
                        [run_id, i, gate["name"], gate["passed"], json.dumps(gate)])
    assert "schema_version" not in store.runs.get(run_id)
    r = fresh_client.get(f"/v1/calibrations/{run_id}", headers=fresh.auth("engineer"))
    assert r.status_code == 200, r.text
    run = r.json()
    assert run["schema_version"] == 2 and run["inputs"] == v1["inputs"]
    assert [s["step"] for s in run["steps"]] == [s["step"] for s in v1["steps"]]
    assert run["steps"][6]["outputs"]["axis-aligned"] == v1["steps"][6]["outputs"]["axis-aligned"]
    assert run["headline"]["model"] == "full"
