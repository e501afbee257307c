"""Generate ``vehicle/test_vectors.json``: shared test vectors for every vehicle-side implementation.

``python tests/vehicle/make_vectors.py [--out PATH] [--check]``. Run on a workstation with magcal
installed. Each sample is built from a known field: the reference field (``FIELD_NED_NT``,
scaled by a small deterministic wobble) turned into the body frame at a chosen magnetic
heading, roll and pitch (``calibration.frames.nav_to_body``, eq. 2), then passed through the
*inverse* of the document's model (``raw = scale·H + bias`` or ``W⁻¹·H + bias``, plus each
thruster's field). The expected outputs are that truth, not any implementation's forward
computation (issue 27): ``field_nT`` is the body field the reading was built from,
``total_nT`` its norm, ``heading_mag_deg`` the magnetic heading it was built at, and
``heading_deg`` that heading plus the document's swing correction (eq. 19, 31) written out
here. So ``calibration.coefficients.CoefficientSet``, ``vehicle/apply.py`` and
``c/magcal_apply.h`` are each checked against what the reading means, not against each other.

Tolerances (``tolerance`` in the file): Python 1e-9 relative (field) and 1e-9° (headings),
C 1e-6. The truth and a correct implementation differ only by float64 rounding of the
inversion and of the trigonometry: the raw values (≤ ~6·10⁴ sensor units, W's condition
number < 2) carry ~10⁻¹¹ absolute rounding, i.e. ~10⁻¹⁵ relative in the field and ~10⁻¹³° in
heading — 10⁴ below the Python tolerance, while a wrong factor, sign or term is ≥ 10⁻⁶. The
C tolerance allows the header's single-pass parsing of decimal text (``strtod``) and libm.

The file holds:

- ``cases``: signed coefficient documents (the paper's Table 6/7 axis-aligned numbers; one
  without ``model`` and ``swing_rad``, which default to axis-aligned and 0; two ``full`` ones
  with a soft-iron matrix) with ~50 samples each — raw reading [sensor units], roll and pitch
  [deg] (edges ±60° and ±15° included, headings on both sides of the 0/360° wrap) and the
  expected field_nT [nT], total_nT [nT], heading_mag_deg and heading_deg [deg];
- ``current_cases`` (issue 16): documents with ``current_comp`` (thruster-current
  compensation, one channel on an axis-aligned document, two on a full one), whose samples
  also carry ``currents`` (channel name → live current [A]); an implementation applies them
  with the currents (``vehicle.apply.apply(..., currents=...)``, ``magcal_apply_currents``) and
  refuses to apply them without;
- ``refusals``: documents every implementation must refuse (``error``: ``model`` for an
  unknown model, ``invalid`` for a missing or invalid field);
- ``public_key_pem``: the key the documents are signed with — a TEST key derived from a fixed
  seed so the file is reproducible; never provision it on a vehicle.

Samples are deterministic (no random generator), so a regeneration gives the same file;
the test compares the committed file with a fresh one, floats to 1e-12 (libm may differ in
the last bit between machines).

May import: calibration, numpy, cryptography, vehicle.
"""

from __future__ import annotations

import argparse
import base64
import copy
import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from calibration.coefficients import CoefficientSet
from calibration.frames import nav_to_body
from calibration.swing import swing_correction_rad

FORMAT = "magcal-vehicle-test-vectors/1"
DEFAULT_PATH = Path(__file__).resolve().parents[2] / "vehicle" / "test_vectors.json"
N_SAMPLES = 50
#: docs/coefficient-document.md reference field (north, east, down) [nT]; declination 5.23°.
FIELD_NED_NT = (27338.0, 2502.0, 40289.0)
TEST_KEY_SEED = hashlib.sha256(b"magcal vehicle test vectors: NOT A REAL KEY").digest()

_REFERENCE_FIELD = {"model": "IGRF-14", "lat_deg": 36.61, "lon_deg": 49.79, "date": "2021-06-01",
                    "north_nT": 27338, "east_nT": 2502, "down_nT": 40289, "horizontal_nT": 27452,
                    "total_nT": 48752, "declination_deg": 5.23, "inclination_deg": 55.73}


def test_key() -> Ed25519PrivateKey:
    return Ed25519PrivateKey.from_private_bytes(TEST_KEY_SEED)


def _sign(doc: dict, key: Ed25519PrivateKey) -> dict:
    from vehicle.client import canonical_bytes, key_id
    body = {k: v for k, v in doc.items() if k != "signature"}
    body["signature"] = {"alg": "Ed25519", "key_id": key_id(key.public_key()),
                         "value": base64.b64encode(key.sign(canonical_bytes(body))).decode("ascii")}
    return body


def _documents() -> list[tuple[str, dict]]:
    common = {"status": "published", "created_at": "2026-12-14T10:00:00Z", "gps_delay_s": 2.0,
              "reference_field": _REFERENCE_FIELD,
              "quality": {"gates": [{"name": "sphere_residual", "passed": True, "value": 41.2}],
                          "note": "nested \"text\" with escapes \\ and ünïcode", "skipped": None},
              "trials": {"calibration": "trl_0001", "out_and_back": "trl_0002", "validation": "trl_0003"}}
    paper = dict(common, vehicle_id="AUV-01", version=7, model="axis-aligned",
                 bias=[-1865.0, 1385.0, -5171.0], scale=[0.19947, 0.09181, 0.26142],  # Table 6
                 swing_rad={"A": 0.14199, "B": -0.01101, "C": 0.01071, "D": 0.0061, "E": 0.05528})  # Table 7
    legacy = dict(common, vehicle_id="AUV-02", version=1, bias=[120.5, -87.25, 33.0], scale=[1.02, 0.97, 1.005])
    w = [[0.98, 0.031, -0.012], [0.027, 1.043, 0.018], [-0.009, 0.022, 0.955]]
    scale = [float(v) for v in np.diag(np.linalg.inv(w)).round(6)]
    full = dict(common, vehicle_id="AUV-03", version=12, model="full", bias=[412.0, -233.5, 1290.25],
                scale=scale, soft_iron=w,
                swing_rad={"A": -0.0421, "B": 0.0083, "C": -0.0157, "D": 0.0042, "E": -0.0119})
    big = dict(common, vehicle_id="AUV-04", version=3, model="full", bias=[-50.0, 75.0, -12.5],
               scale=[0.5, 0.5, 0.5], soft_iron=[[2.0, 0.1, 0.0], [-0.05, 1.9, 0.08], [0.02, -0.03, 2.1]],
               swing_rad={"A": -0.31, "B": 0.05, "C": 0.04, "D": -0.02, "E": 0.03})
    return [("paper-table6-7-axis-aligned", paper), ("no-model-no-swing", legacy),
            ("full-soft-iron", full), ("full-large-swing", big)]


def _current_documents() -> list[tuple[str, dict]]:
    docs = dict(_documents())
    paper = dict(docs["paper-table6-7-axis-aligned"], vehicle_id="AUV-05", version=2,
                 current_comp={"current_a": {"raw_per_A": [10.97085, -3.6724, 31.3704], "nominal_a": 3.9}})
    full = dict(docs["full-soft-iron"], vehicle_id="AUV-06", version=4,
                current_comp={"current_port_a": {"raw_per_A": [12.5, -4.25, 20.0], "nominal_a": 4.5},
                              "current_stbd_a": {"raw_per_A": [-6.0, 8.5, 15.75], "nominal_a": 0.0}})
    return [("axis-aligned-one-current", paper), ("full-two-currents", full)]


def _currents_at(cs: CoefficientSet, k: int) -> dict:
    """Deterministic live currents [A] for sample k: 0 A to 20 A, at and away from nominal."""
    return {c.name: (c.nominal_a if k % 7 == 0 else 10.0 + 10.0 * math.sin(0.9 * k + j))
            for j, c in enumerate(cs.current_comp)}


def _wrap_targets(cs: CoefficientSet) -> list[float]:
    """Magnetic headings [deg] at which the corrected heading crosses 0/360 (fixed point of eq. 31)."""
    psi = 0.0
    for _ in range(100):
        psi = float(np.mod(-swing_correction_rad(np.array([psi]), cs.swing_rad)[0], 2 * np.pi))
    centre = math.degrees(psi)
    return [centre - 1e-4, centre + 1e-4, centre - 1e-7, centre + 1e-7]


def _attitudes(cs: CoefficientSet) -> list[tuple[float, float, float]]:
    """(ψ_mag target, roll, pitch) [deg]: edges first, then a deterministic spread."""
    edges = [(0.0, 0.0, 0.0), (1e-6, 60.0, 15.0), (359.999999, -60.0, -15.0), (0.05, 60.0, -15.0),
             (359.95, -60.0, 15.0), (90.0, 30.0, 5.0), (180.0, -45.0, -10.0), (270.0, 55.0, 10.0)]
    edges += [(t, r, p) for t, (r, p) in zip(_wrap_targets(cs), [(0.0, 0.0), (60.0, -15.0), (-60.0, 15.0),
                                                               (10.0, 2.0)])]
    out = list(edges)
    k = 0
    while len(out) < N_SAMPLES:
        out.append(((k * 37.7 + 3.1) % 360.0, 60.0 * math.sin(0.7 * k + 0.3), 15.0 * math.cos(1.3 * k)))
        k += 1
    return out


def _raw_of(cs: CoefficientSet, field_b: np.ndarray) -> np.ndarray:
    """Invert the model: raw = H·scale + bias, or W⁻¹·H + bias [sensor units]."""
    if cs.model == "full":
        return np.linalg.solve(np.asarray(cs.soft_iron), field_b) + np.asarray(cs.bias)
    return field_b * np.asarray(cs.scale) + np.asarray(cs.bias)


def _swing_rad(terms: dict, heading_mag_rad: float) -> float:
    """The document's heading correction A + B sin ψ + C cos ψ + D sin 2ψ + E cos 2ψ (eq. 19) [rad]."""
    t = {k: float(terms.get(k, 0.0)) for k in "ABCDE"}
    psi = heading_mag_rad
    return (t["A"] + t["B"] * math.sin(psi) + t["C"] * math.cos(psi)
            + t["D"] * math.sin(2 * psi) + t["E"] * math.cos(2 * psi))  # (eq. 19)


def _samples(cs: CoefficientSet) -> list[dict]:
    decl = math.degrees(math.atan2(FIELD_NED_NT[1], FIELD_NED_NT[0]))
    samples = []
    for k, (target, roll, pitch) in enumerate(_attitudes(cs)):
        # A small deterministic disturbance (not noise: no generator) so readings are not ideal.
        wobble = 1.0 + 0.01 * math.sin(2.3 * k)
        h_b = nav_to_body(np.asarray(FIELD_NED_NT) * wobble, np.radians(target + decl), np.radians(pitch),
                          np.radians(roll))
        raw = _raw_of(cs, h_b)
        cur = _currents_at(cs, k) if cs.current_comp else None
        for c in cs.current_comp:  # the thrusters' field, as the sensor sees it
            raw = raw + np.asarray(c.raw_per_A) * (cur[c.name] - c.nominal_a)
        raw = [float(v) for v in raw]
        heading_mag = target % 360.0  # the magnetic heading the field was turned to
        sample = {
            "raw": raw, "roll_deg": float(roll), "pitch_deg": float(pitch),
            "field_nT": [float(v) for v in h_b], "total_nT": float(np.linalg.norm(FIELD_NED_NT) * wobble),
            "heading_mag_deg": float(heading_mag),
            "heading_deg": float((heading_mag + math.degrees(_swing_rad(cs.swing_rad, math.radians(heading_mag))))
                                 % 360.0),
        }
        if cur is not None:
            sample["currents"] = {k2: float(v) for k2, v in cur.items()}
        samples.append(sample)
    return samples


def _refusals(base: dict) -> list[tuple[str, dict, str]]:
    def variant(**changes):
        doc = copy.deepcopy(base)
        for k, v in changes.items():
            if v is None:
                doc.pop(k, None)
            else:
                doc[k] = v
        return doc
    return [
        ("unknown-model", variant(model="ellipsoid-v2"), "model"),
        ("missing-bias", variant(bias=None), "invalid"),
        ("missing-scale", variant(scale=None), "invalid"),
        ("two-bias-values", variant(bias=[1.0, 2.0]), "invalid"),
        ("four-scale-values", variant(scale=[1.0, 1.0, 1.0, 1.0]), "invalid"),
        ("zero-scale", variant(scale=[0.19947, 0.0, 0.26142]), "invalid"),
        ("negative-scale", variant(scale=[0.19947, -0.09181, 0.26142]), "invalid"),
        ("text-bias", variant(bias=["-1865", 1385.0, -5171.0]), "invalid"),
        ("full-without-soft-iron", variant(model="full"), "invalid"),
        ("soft-iron-2x3", variant(model="full", soft_iron=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), "invalid"),
        ("swing-term-text", variant(swing_rad={"A": "0.1"}), "invalid"),
        ("current-comp-two-values", variant(current_comp={"current_a": {"raw_per_A": [1.0, 2.0]}}), "invalid"),
        ("current-comp-text", variant(current_comp={"current_a": {"raw_per_A": [1.0, "2", 3.0]}}), "invalid"),
        ("current-comp-no-vector", variant(current_comp={"current_a": {"nominal_a": 3.0}}), "invalid"),
        ("current-comp-list", variant(current_comp=[[1.0, 2.0, 3.0]]), "invalid"),
        # issue 25: coefficients no sensor can have, refused even when signed
        ("scale-condition-over-100", variant(scale=[0.001, 0.09181, 0.26142]), "invalid"),
        ("soft-iron-singular", variant(soft_iron=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]), "invalid"),
        ("soft-iron-condition-over-100", variant(model="full", soft_iron=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                                                                          [0.0, 0.0, 0.005]]), "invalid"),
        ("bias-1e308", variant(bias=[1e308, 0.0, 0.0]), "invalid"),
        ("bias-over-100-reference-fields", variant(bias=[101 * 48752 * 0.26142, 0.0, 0.0]), "invalid"),
        ("swing-beyond-pi", variant(swing_rad={"A": -3.2}), "invalid"),
    ]


def generate() -> dict:
    key = test_key()
    cases = []
    for name, doc in _documents():
        cs = CoefficientSet.from_document(doc)
        cases.append({"name": name, "document": _sign(doc, key), "samples": _samples(cs)})
    current_cases = []
    for name, doc in _current_documents():
        cs = CoefficientSet.from_document(doc)
        current_cases.append({"name": name, "document": _sign(doc, key), "samples": _samples(cs)})
    refusals = [{"name": n, "document": _sign(d, key), "error": e} for n, d, e in _refusals(_documents()[0][1])]
    pem = key.public_key().public_bytes(serialization.Encoding.PEM,
                                        serialization.PublicFormat.SubjectPublicKeyInfo).decode("ascii")
    return {
        "format": FORMAT,
        "generated_by": "python tests/vehicle/make_vectors.py (expected values: the field each reading was built from)",
        "units": {"raw": "sensor units", "roll_deg": "deg", "pitch_deg": "deg", "field_nT": "nT",
                  "total_nT": "nT", "heading_mag_deg": "deg, [0, 360)", "heading_deg": "deg, [0, 360)"},
        "tolerance": {"python_relative": 1e-9, "c_relative": 1e-6,
                      "headings": "compare modulo 360 with an absolute tolerance in deg",
                      "why": "the expected values are the truth the readings were built from; a correct "
                             "implementation differs from it by float64 rounding only (~1e-15 relative)"},
        "public_key_pem": pem,
        "public_key_note": "TEST key from a fixed seed, for these vectors only: never provision it",
        "cases": cases,
        "current_cases": current_cases,
        "refusals": refusals,
    }


def dumps(vectors: dict) -> str:
    return json.dumps(vectors, indent=1, ensure_ascii=False, allow_nan=False) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python tests/vehicle/make_vectors.py", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=DEFAULT_PATH)
    a = p.parse_args(argv)
    text = dumps(generate())
    a.out.write_text(text, encoding="utf-8")
    print(f"wrote {a.out} ({len(text.encode()):,} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
