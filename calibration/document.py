"""The one check of a coefficient document (docs/coefficient-document.md) on the service side.

The store (a version added or published), the API (its ``CoefficientDocument`` schema) and
:meth:`calibration.coefficients.CoefficientSet.from_document` call
:func:`check_coefficient_document`; its rules are the ones a vehicle applies, so a document the
service accepts is one every vehicle can apply. ``vehicle/apply.py`` keeps its own
standard-library copy of these rules on purpose (it imports no project package); the shared
vectors (``vehicle/test_vectors.json``) are run through both and must be accepted and refused
alike (tests/vehicle/test_document_validators_agree.py).

Rules (``strict``, for a document that may be served): ``model`` absent means ``axis-aligned``,
any other value not in :data:`calibration.names.MODELS` is refused; ``bias`` and ``scale`` are 3
finite numbers each, every scale > 0; ``soft_iron`` is required for ``full`` and wherever
present 3 rows of 3 finite numbers; ``swing_rad``, when present, is an object whose terms A..E
are finite numbers (absent terms are 0); ``raw_units``, when present, is a unit name;
``current_comp``, when present, is an object of at most :data:`MAX_CURRENTS` channels, each
``{"raw_per_A": [3 finite numbers], "nominal_a": finite number (absent: 0)}``. Not strict (a
rejected version, never served): only "a JSON object".

Plausibility (issue 25, code ``document_implausible``: coefficients no sensor can have, refused
even when signed): the condition number of the scale (max/min) and of ``soft_iron`` (2-norm,
σ_max/σ_min) at most :data:`MAX_CONDITION`; the bias's length at most :data:`MAX_BIAS_FIELDS`
times the document's reference field in sensor units (``reference_field.total_nT`` × max scale,
or ÷ σ_min(W) for ``full``; :data:`STRONGEST_FIELD_NT` when the document has no reference
field); every swing term within ±π.

May import: calibration.errors, calibration.names, calibration.reasons, the standard library.
"""

from __future__ import annotations

import math
from enum import StrEnum

from calibration.errors import CalibrationError
from calibration.names import AXIS_ALIGNED, FULL, MODELS, SWING_TERMS
from calibration.reasons import ReasonCode
#: At most this many current channels in a document (the vehicle's ``MAX_CURRENTS``, the C header's
#: ``MAGCAL_MAX_CURRENTS``).
MAX_CURRENTS = 8


class DocumentProblem(StrEnum):
    """Stable codes of a refused coefficient document (besides ``unknown_model``)."""

    NOT_AN_OBJECT = "document_not_object"
    FIELD_MISSING = "document_field_missing"
    FIELD_INVALID = "document_field_invalid"
    IMPLAUSIBLE = "document_implausible"


#: Largest condition number of the scale or soft-iron matrix a sensor can have [-].
MAX_CONDITION = 100.0
#: Largest bias, in reference fields (in sensor units) [-].
MAX_BIAS_FIELDS = 100.0
#: The reference field when a document has none: above the strongest geomagnetic field (~67,000
#: nT near the south magnetic pole) [nT].
STRONGEST_FIELD_NT = 70_000.0


class CoefficientDocumentError(CalibrationError, ValueError):
    """A coefficient document a vehicle could not apply; ``code`` says which rule, ``field``
    names the offending field (``bias``, ``soft_iron[1][2]``, ``current_comp.current_a``…; None
    for the document as a whole)."""

    code = DocumentProblem.FIELD_INVALID

    def __init__(self, message: str, *, field: str | None = None, code: str | None = None):
        super().__init__(message)
        self.field = field
        if code is not None:
            self.code = code


class UnknownModelError(CoefficientDocumentError):
    """The coefficient document's ``model`` is not one this code can apply."""

    code = ReasonCode.UNKNOWN_MODEL


def _finite_number(value) -> bool:
    # bool is an int in Python, but true is not a coefficient.
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _check_vector3(document: dict, name: str) -> None:
    if name not in document:
        raise CoefficientDocumentError(f"coefficient document has no {name!r} field", field=name,
                                       code=DocumentProblem.FIELD_MISSING)
    values = document[name]
    if not isinstance(values, (list, tuple)) or len(values) != 3 or not all(_finite_number(v) for v in values):
        raise CoefficientDocumentError(f"coefficient document field {name!r} must be 3 finite numbers, got {values!r}",
                                       field=name)


def _check_soft_iron(document: dict, model: str) -> None:
    soft = document.get("soft_iron")
    if soft is None:
        if model == FULL:
            raise CoefficientDocumentError("coefficient document of model 'full' has no 'soft_iron' matrix",
                                           field="soft_iron", code=DocumentProblem.FIELD_MISSING)
        return
    if (not isinstance(soft, (list, tuple)) or len(soft) != 3
            or not all(isinstance(row, (list, tuple)) and len(row) == 3 for row in soft)):
        raise CoefficientDocumentError(f"coefficient document field 'soft_iron' must be 3 rows of 3 numbers, "
                                       f"got {soft!r}", field="soft_iron")
    for i, row in enumerate(soft):
        for j, v in enumerate(row):
            if not _finite_number(v):
                raise CoefficientDocumentError(f"coefficient document field soft_iron[{i}][{j}] must be a finite "
                                               f"number, got {v!r}", field=f"soft_iron[{i}][{j}]")


def _check_swing(document: dict) -> None:
    swing = document.get("swing_rad", {})
    if not isinstance(swing, dict):
        raise CoefficientDocumentError(f"coefficient document field 'swing_rad' must be an object, got {swing!r}",
                                       field="swing_rad")
    for term in SWING_TERMS:
        if term in swing and not _finite_number(swing[term]):
            raise CoefficientDocumentError(f"coefficient document field swing_rad.{term} must be a finite number "
                                           f"[rad], got {swing[term]!r}", field=f"swing_rad.{term}")


def _check_current_comp(value) -> None:
    if value is None:
        return
    if not isinstance(value, dict):
        raise CoefficientDocumentError(f"coefficient document field 'current_comp' must be an object, got {value!r}",
                                       field="current_comp")
    if len(value) > MAX_CURRENTS:
        raise CoefficientDocumentError(f"coefficient document field 'current_comp' has {len(value)} channels, at "
                                       f"most {MAX_CURRENTS} are supported", field="current_comp")
    for name in sorted(value):
        entry = value[name]
        where = f"current_comp.{name}"
        if not name or len(name) > 63:
            raise CoefficientDocumentError(f"coefficient document field 'current_comp' has an invalid channel name "
                                           f"{name!r}", field="current_comp")
        if not isinstance(entry, dict):
            raise CoefficientDocumentError(f"coefficient document field {where} must be an object, got {entry!r}",
                                           field=where)
        vec = entry.get("raw_per_A")
        if not isinstance(vec, (list, tuple)) or len(vec) != 3 or not all(_finite_number(v) for v in vec):
            raise CoefficientDocumentError(f"coefficient document field {where}.raw_per_A must be 3 finite numbers "
                                           f"[sensor units A⁻¹], got {vec!r}", field=f"{where}.raw_per_A")
        if not _finite_number(entry.get("nominal_a", 0.0)):
            raise CoefficientDocumentError(f"coefficient document field {where}.nominal_a must be a finite number "
                                           f"[A], got {entry.get('nominal_a')!r}", field=f"{where}.nominal_a")


def check_coefficient_document(document, *, strict: bool) -> None:
    """Refuse a coefficient document a vehicle could not apply (the rules: this module's docstring).

    Parameters
    ----------
    document : the document (a dict as stored or served)
    strict : True for a document that may be served (published, candidate); False for a
        rejected version's record, which need only be a JSON object

    Raises :class:`CoefficientDocumentError` (``code``, ``field``), or its subclass
    :class:`UnknownModelError` for a ``model`` this code does not know.
    """
    if not isinstance(document, dict):
        raise CoefficientDocumentError(f"a coefficient document must be a JSON object, got {type(document).__name__}",
                                       field=None, code=DocumentProblem.NOT_AN_OBJECT)
    if not strict:
        return
    model = document.get("model", AXIS_ALIGNED)
    if model not in MODELS:
        raise UnknownModelError(f"coefficient document model {model!r} is not one of {', '.join(MODELS)}; "
                                "refusing to apply it", field="model")
    _check_vector3(document, "bias")
    _check_vector3(document, "scale")
    if not all(v > 0 for v in document["scale"]):
        raise CoefficientDocumentError(f"coefficient document field 'scale' must be > 0 on every axis, got "
                                       f"{document['scale']!r}", field="scale")
    _check_soft_iron(document, model)
    _check_swing(document)
    raw_units = document.get("raw_units")
    if raw_units is not None and (not isinstance(raw_units, str) or not raw_units.strip()):
        raise CoefficientDocumentError(f"coefficient document field 'raw_units' must be a unit name, got {raw_units!r}",
                                       field="raw_units")
    _check_current_comp(document.get("current_comp"))
    _check_plausible(document, model)


def symmetric_eigenvalues_3x3(a) -> tuple[float, float, float]:
    """The eigenvalues, largest first, of a symmetric 3×3 matrix ``a`` (rows of numbers).

    Notes: the trigonometric closed form of the cubic's roots (O. K. Smith, "Eigenvalues of a
    symmetric 3 × 3 matrix", Comm. ACM 4(4), 1961): with q = tr(a)/3, p = √(‖a − qI‖²_F / 6) and
    B = (a − qI)/p, the eigenvalues are q + 2p cos(φ + 2πk/3), φ = acos(det(B)/2)/3. Pure Python
    on purpose: ``vehicle/apply.py`` holds the same lines (the two validators must agree).
    """
    p1 = a[0][1] ** 2 + a[0][2] ** 2 + a[1][2] ** 2
    q = (a[0][0] + a[1][1] + a[2][2]) / 3.0
    p2 = (a[0][0] - q) ** 2 + (a[1][1] - q) ** 2 + (a[2][2] - q) ** 2 + 2.0 * p1
    if p2 == 0.0:
        return q, q, q
    p = math.sqrt(p2 / 6.0)
    b = [[(a[i][j] - (q if i == j else 0.0)) / p for j in range(3)] for i in range(3)]
    det_b = (b[0][0] * (b[1][1] * b[2][2] - b[1][2] * b[2][1]) - b[0][1] * (b[1][0] * b[2][2] - b[1][2] * b[2][0])
             + b[0][2] * (b[1][0] * b[2][1] - b[1][1] * b[2][0]))
    phi = math.acos(max(-1.0, min(1.0, det_b / 2.0))) / 3.0  # the clip: rounding can put |det/2| past 1
    largest = q + 2.0 * p * math.cos(phi)
    smallest = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return largest, 3.0 * q - largest - smallest, smallest


def singular_value_range_3x3(m) -> tuple[float, float]:
    """(σ_max, σ_min) of a 3×3 matrix ``m``: square roots of the extreme eigenvalues of mᵀm."""
    size = max(abs(v) for row in m for v in row)
    if size == 0.0:
        return 0.0, 0.0
    m = [[v / size for v in row] for row in m]  # scaled to 1: m of 1e308 must not overflow mᵀm
    mtm = [[sum(m[k][i] * m[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    largest, _, smallest = symmetric_eigenvalues_3x3(mtm)
    return size * math.sqrt(max(largest, 0.0)), size * math.sqrt(max(smallest, 0.0))


def _implausible(message: str, field: str) -> CoefficientDocumentError:
    return CoefficientDocumentError(message, field=field, code=DocumentProblem.IMPLAUSIBLE)


def _check_plausible(document: dict, model: str) -> None:
    """Refuse coefficients no sensor can have (this module's docstring, "Plausibility")."""
    scale = [float(v) for v in document["scale"]]
    if max(scale) > MAX_CONDITION * min(scale):
        raise _implausible(f"coefficient document field 'scale' has condition number {max(scale) / min(scale):.4g}, "
                           f"over {MAX_CONDITION:g}: no sensor has such axes", "scale")
    field_units = max(scale)  # sensor units per nT of the most sensitive axis
    soft = document.get("soft_iron")
    if soft is not None:
        largest, smallest = singular_value_range_3x3([[float(v) for v in row] for row in soft])
        if not smallest > 0.0 or largest > MAX_CONDITION * smallest:
            cond = "infinite (singular)" if not smallest > 0.0 else f"{largest / smallest:.4g}"
            raise _implausible(f"coefficient document field 'soft_iron' has condition number {cond}, over "
                               f"{MAX_CONDITION:g}: no sensor has such a matrix", "soft_iron")
        if model == FULL:
            field_units = 1.0 / smallest  # ‖W⁻¹‖₂: sensor units per nT at most
    reference = document.get("reference_field")
    total = reference.get("total_nT") if isinstance(reference, dict) else None
    total_nT = float(total) if _finite_number(total) and total > 0 else STRONGEST_FIELD_NT
    limit = MAX_BIAS_FIELDS * total_nT * field_units
    length = math.hypot(*(float(v) for v in document["bias"]))  # hypot: a bias of 1e308 must not overflow
    if length > limit:
        raise _implausible(f"coefficient document field 'bias' has length {length:.4g} sensor units, over "
                           f"{MAX_BIAS_FIELDS:g} times the reference field ({limit:.4g} sensor units)", "bias")
    swing = document.get("swing_rad", {})
    for term in SWING_TERMS:
        if term in swing and abs(swing[term]) > math.pi:
            raise _implausible(f"coefficient document field swing_rad.{term} is {swing[term]!r} rad, beyond ±π",
                               f"swing_rad.{term}")


__all__ = ["check_coefficient_document", "CoefficientDocumentError", "UnknownModelError", "DocumentProblem",
           "MAX_CURRENTS",
           "MAX_CONDITION", "MAX_BIAS_FIELDS", "STRONGEST_FIELD_NT", "symmetric_eigenvalues_3x3",
           "singular_value_range_3x3"]
