"""The API's run lists are typed like the run in full (issue 14 item 1): the OpenAPI schema of
``GET /v1/calibrations`` and ``GET /v1/vehicles/{id}/calibrations`` names every field of a run's
inputs, parameters and metrics (no free-form object), and a listed run reads as the record does."""

from __future__ import annotations


def _resolve(schema: dict, spec: dict) -> dict:
    while "$ref" in schema:
        schema = spec["components"]["schemas"][schema["$ref"].rsplit("/", 1)[1]]
    return schema


def _untyped_objects(schema: dict, spec: dict, path: str, seen: set) -> list[str]:
    """Paths of objects in ``schema`` that say nothing of their fields (free-form)."""
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        if name in seen:
            return []
        seen = seen | {name}
        schema = _resolve(schema, spec)
    found = []
    for key in ("anyOf", "oneOf", "allOf"):
        for i, sub in enumerate(schema.get(key, [])):
            found += _untyped_objects(sub, spec, f"{path}[{key}{i}]", seen)
    if schema.get("type") == "array" and "items" in schema:
        found += _untyped_objects(schema["items"], spec, f"{path}[]", seen)
    if schema.get("type") == "object" or "properties" in schema:
        props = schema.get("properties")
        extra = schema.get("additionalProperties")
        if not props and not isinstance(extra, dict):
            found.append(path)
        for name, sub in (props or {}).items():
            found += _untyped_objects(sub, spec, f"{path}.{name}", seen)
        if isinstance(extra, dict):
            found += _untyped_objects(extra, spec, f"{path}{{}}", seen)
    return found


def _run_item_schema(spec: dict, route: str) -> dict:
    page = spec["paths"][route]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    return _resolve(page, spec)["properties"]["data"]["items"]


def test_the_run_lists_name_every_field_of_inputs_parameters_and_metrics(client):
    spec = client.app.openapi()
    for route in ("/v1/calibrations", "/v1/vehicles/{vehicle_id}/calibrations"):
        item = _run_item_schema(spec, route)
        run = _resolve(item, spec)
        assert {"inputs", "parameters", "metrics"} <= set(run["properties"])
        assert _untyped_objects(item, spec, "run", set()) == [], route
        # the metrics model lists the quality figures by name
        names = set(_resolve(next(s for s in run["properties"]["metrics"]["anyOf"] if "$ref" in s), spec)
                    ["properties"])
        assert {"validation_heading_rms_deg", "backstep_final_step_nT", "gates"} <= names


def test_a_listed_run_carries_the_typed_metrics_of_the_run_in_full(client, seeded):
    """A run listed and the same run in full give the same inputs, parameters and metrics."""
    headers = seeded.auth("engineer")
    listed = client.get("/v1/calibrations", headers=headers).json()["data"]
    assert listed, "the seeded store has a calibration run"
    for run in listed:
        full = client.get(f"/v1/calibrations/{run['run_id']}", headers=headers).json()
        for key in ("inputs", "parameters", "metrics"):
            assert run[key] == full[key], key
        assert run["metrics"]["validation_heading_rms_deg"] > 0
