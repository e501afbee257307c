"""vehicle.apply against the shared vectors (1e-9), the refusals, and the vectors' freshness."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.coefficients import CoefficientSet

from vehicle import apply as va
from vehicle.client import load_public_keys, verify_document


def _heading_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def test_vectors_are_small_and_complete(vectors):
    from tests.vehicle.conftest import VECTORS_PATH
    assert VECTORS_PATH.stat().st_size < 300_000
    assert {c["document"].get("model", "axis-aligned") for c in vectors["cases"]} == {"axis-aligned", "full"}
    rolls = [s["roll_deg"] for c in vectors["cases"] for s in c["samples"]]
    pitches = [s["pitch_deg"] for c in vectors["cases"] for s in c["samples"]]
    assert max(rolls) == 60 and min(rolls) == -60 and max(pitches) == 15 and min(pitches) == -15
    for case in vectors["cases"]:
        assert len(case["samples"]) >= 50
        h = [s["heading_deg"] for s in case["samples"]]
        assert any(x < 0.001 for x in h) and any(x > 359.999 for x in h), case["name"]  # both sides of the wrap


def test_python_apply_reproduces_vectors(vectors):
    for case in vectors["cases"]:
        coeffs = va.coefficients_of(case["document"])
        for s in case["samples"]:
            out = va.apply(coeffs, s["raw"], s["roll_deg"], s["pitch_deg"])
            for got, want in zip(out.field_nT, s["field_nT"]):
                assert got == pytest.approx(want, rel=1e-9, abs=1e-9 * s["total_nT"]), case["name"]
            assert out.total_nT == pytest.approx(s["total_nT"], rel=1e-9)
            assert _heading_diff(out.heading_mag_deg, s["heading_mag_deg"]) < 1e-9, case["name"]
            assert _heading_diff(out.heading_deg, s["heading_deg"]) < 1e-9, case["name"]
            assert 0.0 <= out.heading_mag_deg < 360.0 and 0.0 <= out.heading_deg < 360.0
            # The one-quantity functions agree with apply() and take the plain document.
            assert va.heading_deg(case["document"], s["raw"], s["roll_deg"], s["pitch_deg"]) == out.heading_deg
            assert va.heading_mag_deg(coeffs, s["raw"], s["roll_deg"], s["pitch_deg"]) == out.heading_mag_deg
            assert va.field_nT(coeffs, s["raw"]) == out.field_nT


def test_python_apply_matches_project_numerics_batch(vectors):
    import numpy as np

    from calibration.coefficients import CoefficientSet
    for case in vectors["cases"]:
        cs = CoefficientSet.from_document(case["document"])
        raw = np.array([s["raw"] for s in case["samples"]])
        roll = np.array([s["roll_deg"] for s in case["samples"]])
        pitch = np.array([s["pitch_deg"] for s in case["samples"]])
        want = cs.heading_deg(raw, roll, pitch)
        got = [va.heading_deg(case["document"], r, a, b) for r, a, b in zip(raw, roll, pitch)]
        assert max(_heading_diff(g, w) for g, w in zip(got, want)) < 1e-9


def test_project_numerics_reproduce_the_truth_the_vectors_were_built_from(vectors):
    # The expected values are the field each reading was built from (make_vectors.py), not any
    # implementation's output: calibration's CoefficientSet is checked against them too.
    for case in vectors["cases"] + vectors["current_cases"]:
        cs = CoefficientSet.from_document(case["document"])
        for s in case["samples"]:
            cur = s.get("currents")
            field = cs.field_nT(np.asarray(s["raw"]), cur)
            np.testing.assert_allclose(field, s["field_nT"], rtol=0, atol=1e-9 * s["total_nT"], err_msg=case["name"])
            assert float(np.linalg.norm(field)) == pytest.approx(s["total_nT"], rel=1e-9)
            args = (np.asarray([s["raw"]]), np.array([s["roll_deg"]]), np.array([s["pitch_deg"]]), cur)
            assert _heading_diff(float(cs.heading_mag_deg(*args)[0]), s["heading_mag_deg"]) < 1e-9, case["name"]
            assert _heading_diff(float(cs.heading_deg(*args)[0]), s["heading_deg"]) < 1e-9, case["name"]


def test_refusals(vectors):
    for r in vectors["refusals"]:
        expected = va.UnknownModelError if r["error"] == "model" else va.DocumentError
        with pytest.raises(expected):
            va.coefficients_of(r["document"])
        if r["error"] == "invalid":
            with pytest.raises(va.DocumentError) as info:
                va.coefficients_of(r["document"])
            assert not isinstance(info.value, va.UnknownModelError), r["name"]


def test_unknown_model_message_is_clear():
    with pytest.raises(va.UnknownModelError, match="ellipsoid.*refusing"):
        va.heading_deg({"model": "ellipsoid", "bias": [0, 0, 0], "scale": [1, 1, 1]}, [1, 0, 0], 0, 0)


def test_vector_documents_verify_here_and_with_the_server_rules(vectors):
    from services.signing import verify_document as server_verify
    keys = load_public_keys(vectors["public_key_pem"])
    for case in vectors["cases"]:
        doc = case["document"]
        body = json.dumps(doc, ensure_ascii=False).encode()  # any serialisation: re-canonicalised
        parsed, coeffs = verify_document(body, keys, doc["vehicle_id"])
        assert parsed == doc and coeffs.version == doc["version"]
        assert server_verify(doc, vectors["public_key_pem"])


def test_committed_vectors_equal_a_fresh_generation(vectors):
    from make_vectors import generate
    fresh = json.loads(json.dumps(generate()))

    def same(a, b, where="$"):
        if isinstance(a, float) or isinstance(b, float):
            assert isinstance(a, (int, float)) and isinstance(b, (int, float)), where
            assert a == pytest.approx(b, rel=1e-12, abs=1e-9), where
        elif isinstance(a, dict):
            assert isinstance(b, dict) and a.keys() == b.keys(), where
            for k in a:
                same(a[k], b[k], f"{where}.{k}")
        elif isinstance(a, list):
            assert isinstance(b, list) and len(a) == len(b), where
            for i, (x, y) in enumerate(zip(a, b)):
                same(x, y, f"{where}[{i}]")
        else:
            assert a == b, where
    # Stale vectors: run `python tests/vehicle/make_vectors.py` and commit vehicle/test_vectors.json.
    same(vectors, fresh)
