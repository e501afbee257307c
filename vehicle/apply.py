"""Applying a coefficient document to raw magnetometer readings on the vehicle (docs/coefficient-document.md).

Pure Python (``math`` only), one sample at a time, so it runs on any companion computer:

- thruster-current compensation when the document has ``current_comp`` (issue 16):
  ``raw_c = raw − Σₖ cₖ (Iₖ − I₀ₖ)`` with cₖ = ``current_comp[name].raw_per_A`` [sensor units
  A⁻¹], I₀ₖ = ``nominal_a`` [A] and Iₖ the live current of channel ``name`` [A]; applying such
  a document without a current it names raises :class:`MissingCurrentError`;
- field ``H = (raw − bias) / scale`` per axis (eq. 18, model ``axis-aligned``) or
  ``H = W · (raw − bias)`` (model ``full``, ``W = soft_iron``) [nT];
- tilt-compensated magnetic heading ψ_mag (eq. 7-8) [deg, 0-360);
- swing-corrected true heading ψ = ψ_mag + A + B sin ψ_mag + C cos ψ_mag + D sin 2ψ_mag
  + E cos 2ψ_mag (eq. 31) [deg, 0-360).

A document says the units its raw readings must be in (``raw_units``: ``nT`` when it was fitted
on trials in a physical unit, else ``counts``; older documents have none). A vehicle whose
sensor reports mG, µT or G passes ``raw_units=`` and its readings are converted exactly to the
document's units first; counts are never converted (their scale is what the fit found).

It reproduces ``calibration.coefficients.CoefficientSet`` (the project's numerics) to ~1e-15;
``vehicle/test_vectors.json`` holds the shared expected values. Degrees at the edges, radians
inside. A document whose ``model`` is not one of :data:`MODELS` raises
:class:`UnknownModelError`; a missing or malformed field raises :class:`DocumentError`; readings
that cannot be applied raise :class:`ReadingError` (:class:`MissingCurrentError` for a current
channel the document names). Each has a stable ``code``, as magcal's own errors do.

May import: the standard library only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

AXIS_ALIGNED = "axis-aligned"
FULL = "full"
MODELS = (AXIS_ALIGNED, FULL)
SWING_TERMS = ("A", "B", "C", "D", "E")
TWO_PI = 2.0 * math.pi
#: Exact factors to nT [nT per unit] (the same as ``storage.units``; µT is accepted for uT).
NT_PER_UNIT = {"nT": 1.0, "uT": 1e3, "µT": 1e3, "μT": 1e3, "mG": 1e2, "G": 1e5}


#: Plausibility limits (calibration/document.py's, issue 25): coefficients no sensor can have are
#: refused even when signed. Largest condition number of scale / soft iron [-]; largest bias in
#: reference fields [-]; the reference field when a document has none [nT].
MAX_CONDITION = 100.0
MAX_BIAS_FIELDS = 100.0
STRONGEST_FIELD_NT = 70_000.0


class DocumentError(ValueError):
    """A coefficient document is missing a field the vehicle needs, or holds an invalid value."""

    code = "document_invalid"


class UnknownModelError(DocumentError):
    """The document's ``model`` is not one this code can apply: refuse it, never guess."""

    code = "unknown_model"


class ReadingError(ValueError):
    """Readings given to :func:`apply` that it cannot use (``raw`` not 3 values…)."""

    code = "reading_invalid"


class MissingCurrentError(ReadingError):
    """The document compensates a current channel the caller did not give a value for."""

    code = "missing_current_channel"


@dataclass(frozen=True)
class Coefficients:
    """The numbers a vehicle needs from a coefficient document (docs/coefficient-document.md), checked.

    model : "axis-aligned" or "full"; bias : (3,) [sensor units]; scale : (3,) [sensor units nT⁻¹];
    soft_iron : 3×3 W [nT per sensor unit] or None; swing_rad : A..E [rad];
    vehicle_id, version : from the document (None where absent);
    current_comp : ((name, (cx, cy, cz), nominal_a), ...) — per channel [sensor units A⁻¹], [A].
    raw_units : the units raw readings must be in (``nT``, ``counts``…; None in older documents).
    """

    model: str
    bias: tuple
    scale: tuple
    soft_iron: tuple | None
    swing_rad: tuple
    vehicle_id: str | None = None
    version: int | None = None
    current_comp: tuple = ()
    raw_units: str | None = None


@dataclass(frozen=True)
class Output:
    """One sample's result: field_nT (3,) [nT], total_nT [nT], heading_mag_deg and heading_deg [deg, 0-360)."""

    field_nT: tuple
    total_nT: float
    heading_mag_deg: float
    heading_deg: float


def _number(value, where: str) -> float:
    # bool is an int in Python, but true is not a coefficient.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DocumentError(f"coefficient document field {where} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise DocumentError(f"coefficient document field {where} must be finite, got {value!r}")
    return x


def _vector3(doc: dict, name: str) -> tuple:
    if name not in doc:
        raise DocumentError(f"coefficient document has no {name!r} field")
    values = doc[name]
    if not isinstance(values, (list, tuple)) or len(values) != 3:
        raise DocumentError(f"coefficient document field {name!r} must be 3 numbers, got {values!r}")
    return tuple(_number(v, f"{name}[{i}]") for i, v in enumerate(values))


def coefficients_of(doc) -> Coefficients:
    """The checked :class:`Coefficients` of a coefficient document (docs/coefficient-document.md) (a dict; a Coefficients is returned as is).

    Rules (the same in ``c/magcal_apply.h``): ``model`` absent means ``axis-aligned`` (documents
    older than the ``full`` model); any other unknown value is refused. ``bias`` and ``scale``
    are required, 3 finite numbers each, every scale > 0. ``soft_iron`` is required for
    ``full`` and, wherever present, must be 3 rows of 3 finite numbers. ``swing_rad`` terms
    that are absent are 0 (the swing fit leaves undetermined terms at 0). Plausibility
    (:func:`check_plausible`): condition numbers of scale and soft iron ≤ 100, bias ≤ 100
    reference fields in sensor units, swing terms within ±π.
    """
    if isinstance(doc, Coefficients):
        return doc
    if not isinstance(doc, dict):
        raise DocumentError(f"a coefficient document must be a JSON object, got {type(doc).__name__}")
    model = doc.get("model", AXIS_ALIGNED)
    if model not in MODELS:
        raise UnknownModelError(f"coefficient document model {model!r} is not one of {', '.join(MODELS)}; "
                                "refusing to apply it")
    bias = _vector3(doc, "bias")
    scale = _vector3(doc, "scale")
    if not all(s > 0 for s in scale):
        raise DocumentError(f"coefficient document field 'scale' must be > 0 on every axis, got {list(scale)!r}")
    soft = doc.get("soft_iron")
    if soft is not None:
        if not isinstance(soft, (list, tuple)) or len(soft) != 3 or not all(
                isinstance(row, (list, tuple)) and len(row) == 3 for row in soft):
            raise DocumentError(f"coefficient document field 'soft_iron' must be 3 rows of 3 numbers, got {soft!r}")
        soft = tuple(tuple(_number(v, f"soft_iron[{i}][{j}]") for j, v in enumerate(row))
                     for i, row in enumerate(soft))
    elif model == FULL:
        raise DocumentError("coefficient document of model 'full' has no 'soft_iron' matrix")
    swing = doc.get("swing_rad", {})
    if not isinstance(swing, dict):
        raise DocumentError(f"coefficient document field 'swing_rad' must be an object, got {swing!r}")
    terms = tuple(_number(swing.get(k, 0.0), f"swing_rad.{k}") for k in SWING_TERMS)
    version = doc.get("version")
    vehicle_id = doc.get("vehicle_id")
    raw_units = doc.get("raw_units")
    if raw_units is not None and (not isinstance(raw_units, str) or not raw_units.strip()):
        raise DocumentError(f"coefficient document field 'raw_units' must be a unit name, got {raw_units!r}")
    check_plausible(model, bias, scale, soft, terms, doc.get("reference_field"))
    return Coefficients(model, bias, scale, soft, terms,
                        vehicle_id if isinstance(vehicle_id, str) else None,
                        version if isinstance(version, int) and not isinstance(version, bool) else None,
                        _current_comp(doc.get("current_comp")), raw_units)


def symmetric_eigenvalues_3x3(a) -> tuple:
    """Eigenvalues, largest first, of a symmetric 3×3 matrix: Smith's trigonometric closed form
    (Comm. ACM 4(4), 1961), the same lines as calibration/document.py's."""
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


def singular_value_range_3x3(m) -> tuple:
    """(σ_max, σ_min) of a 3×3 matrix: square roots of the extreme eigenvalues of mᵀm."""
    size = max(abs(v) for row in m for v in row)
    if size == 0.0:
        return 0.0, 0.0
    m = [[v / size for v in row] for row in m]  # scaled to 1: m of 1e308 must not overflow mᵀm
    mtm = [[sum(m[k][i] * m[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    largest, _, smallest = symmetric_eigenvalues_3x3(mtm)
    return size * math.sqrt(max(largest, 0.0)), size * math.sqrt(max(smallest, 0.0))


def check_plausible(model: str, bias: tuple, scale: tuple, soft, swing: tuple, reference_field) -> None:
    """Refuse coefficients no sensor can have (issue 25): condition number of the scale (max/min)
    or of ``soft_iron`` (σ_max/σ_min) over :data:`MAX_CONDITION`; a bias longer than
    :data:`MAX_BIAS_FIELDS` reference fields in sensor units (total_nT × max scale, or ÷ σ_min(W)
    for ``full``); a swing term beyond ±π [rad]."""
    if max(scale) > MAX_CONDITION * min(scale):
        raise DocumentError(f"coefficient document field 'scale' has condition number {max(scale) / min(scale):.4g}, "
                            f"over {MAX_CONDITION:g}: no sensor has such axes")
    field_units = max(scale)
    if soft is not None:
        largest, smallest = singular_value_range_3x3(soft)
        if not smallest > 0.0 or largest > MAX_CONDITION * smallest:
            cond = "infinite (singular)" if not smallest > 0.0 else f"{largest / smallest:.4g}"
            raise DocumentError(f"coefficient document field 'soft_iron' has condition number {cond}, over "
                                f"{MAX_CONDITION:g}: no sensor has such a matrix")
        if model == FULL:
            field_units = 1.0 / smallest
    total = reference_field.get("total_nT") if isinstance(reference_field, dict) else None
    finite = isinstance(total, (int, float)) and not isinstance(total, bool) and math.isfinite(total) and total > 0
    limit = MAX_BIAS_FIELDS * (float(total) if finite else STRONGEST_FIELD_NT) * field_units
    length = math.hypot(*bias)  # hypot: a bias of 1e308 must not overflow
    if length > limit:
        raise DocumentError(f"coefficient document field 'bias' has length {length:.4g} sensor units, over "
                            f"{MAX_BIAS_FIELDS:g} times the reference field ({limit:.4g} sensor units)")
    for name, term in zip(SWING_TERMS, swing):
        if abs(term) > math.pi:
            raise DocumentError(f"coefficient document field swing_rad.{name} is {term!r} rad, beyond ±π")


#: At most this many current channels in a document (the C header's MAGCAL_MAX_CURRENTS).
MAX_CURRENTS = 8


def _current_comp(value) -> tuple:
    """``current_comp``: absent or null is none; else an object of channel → {raw_per_A, nominal_a}."""
    if value is None:
        return ()
    if not isinstance(value, dict):
        raise DocumentError(f"coefficient document field 'current_comp' must be an object, got {value!r}")
    if len(value) > MAX_CURRENTS:
        raise DocumentError(f"coefficient document field 'current_comp' has {len(value)} channels, at most "
                            f"{MAX_CURRENTS} are supported")
    out = []
    for name in sorted(value):
        entry = value[name]
        where = f"current_comp.{name}"
        if not name or len(name) > 63:
            raise DocumentError(f"coefficient document field 'current_comp' has an invalid channel name {name!r}")
        if not isinstance(entry, dict):
            raise DocumentError(f"coefficient document field {where} must be an object, got {entry!r}")
        vec = entry.get("raw_per_A")
        if not isinstance(vec, (list, tuple)) or len(vec) != 3:
            raise DocumentError(f"coefficient document field {where}.raw_per_A must be 3 numbers, got {vec!r}")
        c = tuple(_number(v, f"{where}.raw_per_A[{i}]") for i, v in enumerate(vec))
        out.append((name, c, _number(entry.get("nominal_a", 0.0), f"{where}.nominal_a")))
    return tuple(out)


def compensated_raw(doc, raw, currents=None) -> tuple:
    """``raw − Σₖ cₖ (Iₖ − I₀ₖ)`` [sensor units]; raw itself when the document has no ``current_comp``.

    currents : mapping channel name → live current [A]
    """
    c = coefficients_of(doc)
    r = _raw3(raw)
    if not c.current_comp:
        return r
    currents = {} if currents is None else currents
    missing = [name for name, _, _ in c.current_comp if name not in currents]
    if missing:
        raise MissingCurrentError(f"the coefficient document compensates current channel(s) {', '.join(missing)}; "
                                  f"give their live current [A] (have: {', '.join(sorted(currents)) or 'none'})")
    x, y, z = r
    for name, k, nominal in c.current_comp:
        i = float(currents[name])
        if not math.isfinite(i):
            raise MissingCurrentError(f"current {name} must be finite, got {currents[name]!r}")
        x, y, z = x - k[0] * (i - nominal), y - k[1] * (i - nominal), z - k[2] * (i - nominal)
    return (x, y, z)


def _raw3(raw) -> tuple:
    if len(raw) != 3:
        raise ReadingError(f"raw must be 3 values (x, y, z) [sensor units], got {len(raw)}")
    return float(raw[0]), float(raw[1]), float(raw[2])


def raw_unit_factor(doc, raw_units: str | None) -> float:
    """The factor that turns readings in ``raw_units`` into the document's ``raw_units`` [-].

    1 when ``raw_units`` is None (the readings are taken to be in the document's units) or the
    same; the exact ratio of powers of ten between two physical units (1 mG = 100 nT,
    1 µT = 1000 nT, 1 G = 10⁵ nT). Counts against a physical unit, two different counts, or a
    physical unit against a document that does not say its units raise :class:`DocumentError`.
    """
    c = coefficients_of(doc)
    if raw_units is None or raw_units == c.raw_units:
        return 1.0
    if c.raw_units is None:
        raise DocumentError(f"the coefficient document does not say its raw units, so readings in {raw_units} "
                            "cannot be converted; apply it to the readings it was fitted on")
    if raw_units in NT_PER_UNIT and c.raw_units in NT_PER_UNIT:
        return NT_PER_UNIT[raw_units] / NT_PER_UNIT[c.raw_units]
    raise DocumentError(f"readings in {raw_units} cannot be applied to a document fitted on {c.raw_units}: "
                        "counts are a sensor's own units and convert to nothing")


def field_nT(doc, raw, currents=None, *, raw_units: str | None = None) -> tuple:
    """Calibrated body-frame field (eq. 18, or ``W·(raw − bias)`` for ``full``) [nT].

    doc : a coefficient document (docs/coefficient-document.md) (dict) or :class:`Coefficients`; raw : (3,) [the document's
    ``raw_units``, or ``raw_units``: converted first, see :func:`raw_unit_factor`];
    currents : channel name → live current [A], needed when the document has ``current_comp``
    (compensated after the unit conversion: ``raw_per_A`` is in the document's raw units).
    """
    c = coefficients_of(doc)
    r = _raw3(raw)
    k = raw_unit_factor(c, raw_units)
    if k != 1.0:
        r = (r[0] * k, r[1] * k, r[2] * k)
    r = compensated_raw(c, r, currents)
    d = (r[0] - c.bias[0], r[1] - c.bias[1], r[2] - c.bias[2])
    if c.model == FULL:
        w = c.soft_iron
        return tuple(w[i][0] * d[0] + w[i][1] * d[1] + w[i][2] * d[2] for i in range(3))
    return (d[0] / c.scale[0], d[1] / c.scale[1], d[2] / c.scale[2])  # (eq. 18)


def _heading_mag_rad(h, roll_deg: float, pitch_deg: float) -> float:
    phi, theta = math.radians(float(roll_deg)), math.radians(float(pitch_deg))
    cph, sph, cth, sth = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    m2 = cph * h[1] - sph * h[2]  # (eq. 8, M2)
    m1 = cth * h[0] + sth * (sph * h[1] + cph * h[2])  # (eq. 7, M1)
    # |M| does not change the angle, so the field is not normalised.
    return math.atan2(-m2, m1) % TWO_PI  # (eq. 8)


def _corrected_rad(psi_mag: float, swing: tuple) -> float:
    a, b, c, d, e = swing
    return (psi_mag + a + b * math.sin(psi_mag) + c * math.cos(psi_mag)
            + d * math.sin(2 * psi_mag) + e * math.cos(2 * psi_mag)) % TWO_PI  # (eq. 31)


def heading_mag_deg(doc, raw, roll_deg: float, pitch_deg: float, currents=None, *, raw_units: str | None = None) -> float:
    """Tilt-compensated magnetic heading ψ_mag (eq. 7-8) [deg, 0-360).

    raw : (3,) [sensor units, or ``raw_units``]; roll_deg φ, pitch_deg θ : AHRS attitude [deg];
    currents [A].
    """
    return math.degrees(_heading_mag_rad(field_nT(doc, raw, currents, raw_units=raw_units), roll_deg, pitch_deg))


def heading_deg(doc, raw, roll_deg: float, pitch_deg: float, currents=None, *, raw_units: str | None = None) -> float:
    """Swing-corrected true heading ψ (eq. 31) [deg, 0-360)."""
    c = coefficients_of(doc)
    psi_mag = _heading_mag_rad(field_nT(c, raw, currents, raw_units=raw_units), roll_deg, pitch_deg)
    return math.degrees(_corrected_rad(psi_mag, c.swing_rad)) % 360.0


def apply(doc, raw, roll_deg: float, pitch_deg: float, currents=None, *, raw_units: str | None = None) -> Output:
    """Everything for one sample: field [nT], |H| [nT], ψ_mag and ψ [deg]. Parse the document once
    with :func:`coefficients_of` and pass the result when applying it to many samples.
    currents : channel name → live current [A] (documents with ``current_comp``); ``raw_units``
    names the units of ``raw`` when they are not the document's (mG, µT…)."""
    c = coefficients_of(doc)
    h = field_nT(c, raw, currents, raw_units=raw_units)
    psi_mag = _heading_mag_rad(h, roll_deg, pitch_deg)
    return Output(h, math.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]), math.degrees(psi_mag),
                  math.degrees(_corrected_rad(psi_mag, c.swing_rad)) % 360.0)


__all__ = ["AXIS_ALIGNED", "FULL", "MODELS", "SWING_TERMS", "MAX_CURRENTS", "NT_PER_UNIT", "Coefficients",
           "DocumentError", "MissingCurrentError", "Output", "ReadingError", "UnknownModelError", "apply", "coefficients_of",
           "compensated_raw", "field_nT", "heading_deg", "heading_mag_deg", "raw_unit_factor"]
