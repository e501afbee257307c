"""The service's one document validator (calibration.document) and the vehicle's standard-library
copy (vehicle.apply.coefficients_of) accept and refuse the same documents: every shared vector,
and variants of them that break one rule each. The store and the API's schema refuse through the
service's validator, with its code and field."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from calibration.document import CoefficientDocumentError, DocumentProblem, UnknownModelError, check_coefficient_document
from vehicle import apply as va

VECTORS = json.loads((Path(__file__).resolve().parents[2] / "vehicle" / "test_vectors.json").read_text("utf-8"))
GOOD = [c["document"] for c in VECTORS["cases"] + VECTORS["current_cases"]]
BASE = next(c["document"] for c in VECTORS["current_cases"])
FULL = next(d for d in GOOD if d.get("model") == "full")


def _variant(base: dict, **changes) -> dict:
    doc = copy.deepcopy(base)
    for name, value in changes.items():
        if value is ...:
            doc.pop(name, None)
        else:
            doc[name] = value
    return doc


# One rule broken per document (name, document); the shared refusals come on top.
VARIANTS = [
    ("bool-in-bias", _variant(BASE, bias=[True, 0.0, 0.0])),
    ("nan-in-scale", _variant(BASE, scale=[1.0, float("nan"), 1.0])),
    ("inf-in-bias", _variant(BASE, bias=[1.0, float("inf"), 1.0])),
    ("scale-as-text", _variant(BASE, scale="1,1,1")),
    ("swing-as-list", _variant(BASE, swing_rad=[0.1, 0, 0, 0, 0])),
    ("swing-term-null", _variant(BASE, swing_rad={"A": None})),
    ("swing-extra-term-ignored", _variant(BASE, swing_rad={"A": 0.1, "Z": "ignored"})),
    ("soft-iron-nan", _variant(FULL, soft_iron=[[1, 0, 0], [0, float("nan"), 0], [0, 0, 1]])),
    ("soft-iron-on-axis-aligned", _variant(BASE, soft_iron=[[1, 0, 0], [0, 1, 0], [0, 0, 1]])),
    ("raw-units-empty", _variant(BASE, raw_units=" ")),
    ("raw-units-number", _variant(BASE, raw_units=5)),
    ("raw-units-named", _variant(BASE, raw_units="mG")),
    ("nine-current-channels", _variant(BASE, current_comp={f"current_{i}": {"raw_per_A": [0, 0, 0]} for i in range(9)})),
    ("eight-current-channels", _variant(BASE, current_comp={f"current_{i}": {"raw_per_A": [0, 0, 0]} for i in range(8)})),
    ("current-nominal-text", _variant(BASE, current_comp={"current_a": {"raw_per_A": [0, 0, 0], "nominal_a": "9"}})),
    ("current-comp-null", _variant(BASE, current_comp=None)),
    ("model-null", _variant(BASE, model=None)),
    ("no-model", _variant(BASE, model=...)),
    ("not-an-object", [1, 2, 3]),
    # issue 25: coefficients no sensor can have, refused even when signed
    ("scale-condition-101", _variant(BASE, scale=[1.0, 1.0, 101.0])),
    ("scale-condition-99", _variant(BASE, scale=[1.0, 1.0, 99.0])),
    ("soft-iron-singular", _variant(FULL, soft_iron=[[1, 0, 0], [0, 1, 0], [1, 0, 0]])),
    ("soft-iron-condition-200", _variant(FULL, soft_iron=[[1, 0, 0], [0, 1, 0], [0, 0, 0.005]])),
    ("soft-iron-huge", _variant(FULL, soft_iron=[[1e308, 0, 0], [0, 1, 0], [0, 0, 1]])),
    ("bias-1e308", _variant(BASE, bias=[1e308, 0.0, 0.0])),
    ("bias-101-fields", _variant(BASE, bias=[101 * 48752 * max(BASE["scale"]), 0.0, 0.0],
                                 reference_field={"total_nT": 48752})),
    ("bias-99-fields", _variant(BASE, bias=[99 * 48752 * max(BASE["scale"]), 0.0, 0.0],
                                reference_field={"total_nT": 48752})),
    ("full-bias-beyond-w", _variant(FULL, bias=[101 * 48752 / 0.5, 0.0, 0.0],
                                    soft_iron=[[0.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5]])),
    ("swing-beyond-pi", _variant(BASE, swing_rad={"A": 3.2})),
]
CASES = ([(f"vector:{i}", d) for i, d in enumerate(GOOD)]
         + [(f"refusal:{r['name']}", r["document"]) for r in VECTORS["refusals"]] + VARIANTS)


def _vehicle_verdict(document) -> str:
    try:
        va.coefficients_of(document)
    except va.UnknownModelError:
        return "unknown model"
    except va.DocumentError:
        return "refused"
    return "accepted"


def _service_verdict(document) -> str:
    try:
        check_coefficient_document(document, strict=True)
    except UnknownModelError:
        return "unknown model"
    except CoefficientDocumentError:
        return "refused"
    return "accepted"


@pytest.mark.parametrize("name,document", CASES, ids=[n for n, _ in CASES])
def test_both_validators_give_the_same_verdict(name, document):
    assert _service_verdict(document) == _vehicle_verdict(document), name


def test_the_cases_cover_acceptance_and_every_kind_of_refusal():
    verdicts = [_service_verdict(d) for _, d in CASES]
    assert verdicts.count("accepted") == len(GOOD) + 8  # the vectors and eight variants a vehicle accepts
    assert "unknown model" in verdicts and verdicts.count("refused") >= len(VECTORS["refusals"]) + 10


def test_a_refusal_names_its_code_and_field():
    with pytest.raises(CoefficientDocumentError) as info:
        check_coefficient_document(_variant(BASE, bias=[1.0, float("nan"), 1.0]), strict=True)
    assert (info.value.code, info.value.field) == (DocumentProblem.FIELD_INVALID, "bias")
    with pytest.raises(CoefficientDocumentError) as info:
        check_coefficient_document(_variant(FULL, soft_iron=...), strict=True)
    assert (info.value.code, info.value.field) == (DocumentProblem.FIELD_MISSING, "soft_iron")
    with pytest.raises(CoefficientDocumentError) as info:
        check_coefficient_document(_variant(BASE, current_comp={"current_a": {"raw_per_A": [0, 0]}}), strict=True)
    assert info.value.field == "current_comp.current_a.raw_per_A"
    with pytest.raises(UnknownModelError) as info:
        check_coefficient_document(_variant(BASE, model="ellipsoid"), strict=True)
    assert (info.value.code, info.value.field) == ("unknown_model", "model")
    with pytest.raises(CoefficientDocumentError) as info:
        check_coefficient_document(_variant(FULL, soft_iron=[[1, 0, 0], [0, 1, 0], [0, 0, 0.001]]), strict=True)
    assert (info.value.code, info.value.field) == (DocumentProblem.IMPLAUSIBLE, "soft_iron")
    assert "1000" in str(info.value)  # the condition number, σ_max/σ_min = 1/0.001
    check_coefficient_document({"error": "no fit"}, strict=False)  # a rejected version need only be an object
    with pytest.raises(CoefficientDocumentError) as info:
        check_coefficient_document("no fit", strict=False)
    assert info.value.code == DocumentProblem.NOT_AN_OBJECT


def test_the_store_and_the_api_schema_refuse_through_the_one_validator(tmp_path):
    from pydantic import ValidationError

    from services.schemas import CoefficientDocument
    from storage import InvalidDocumentError
    from storage.store import Store
    store = Store.open(tmp_path / "home")
    bad = _variant(FULL, soft_iron=[[1, 0, 0], [0, 1, 0]])  # the old store check let this through
    with pytest.raises(InvalidDocumentError) as info:
        store.versions.add("AUV-01", bad, status="published")
    assert (info.value.code, info.value.field) == ("document_field_invalid", "soft_iron")
    assert store.versions.latest_published("AUV-01") is None
    with pytest.raises(ValidationError, match="soft_iron"):
        CoefficientDocument.model_validate(bad)
    served = CoefficientDocument.model_validate(FULL)
    assert served.model == "full" and served.bias == FULL["bias"]
