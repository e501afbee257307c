"""Issue 15 item 5 on the vehicle: a document says its raw units (``raw_units``); readings in
another physical unit are converted exactly first, counts are never converted."""

from __future__ import annotations

import json
import subprocess

import pytest

import vehicle.apply as va
from tests.vehicle.test_c_header import HEADER_DIR, PROGRAM, require_cc

DOC = {"model": "axis-aligned", "bias": [-18650.0, 13850.0, -51710.0], "scale": [0.99, 1.02, 1.01],
       "swing_rad": {"A": 0.01}, "raw_units": "nT"}


def test_documents_with_raw_units_are_accepted():
    assert va.coefficients_of(DOC).raw_units == "nT"
    assert va.coefficients_of({k: v for k, v in DOC.items() if k != "raw_units"}).raw_units is None


@pytest.mark.parametrize("units, per_nT", [("mG", 0.01), ("uT", 1e-3), ("µT", 1e-3), ("G", 1e-5), ("nT", 1.0)])
def test_readings_in_another_physical_unit_are_converted(units, per_nT):
    raw_nT = (-1200.0, 25000.0, -8000.0)
    raw = tuple(v * per_nT for v in raw_nT)
    expected = va.apply(DOC, raw_nT, 5.0, -3.0)
    got = va.apply(DOC, raw, 5.0, -3.0, raw_units=units)
    assert got.field_nT == pytest.approx(expected.field_nT, rel=1e-12)
    assert got.heading_deg == pytest.approx(expected.heading_deg, abs=1e-9)
    assert va.heading_mag_deg(DOC, raw, 5.0, -3.0, raw_units=units) == pytest.approx(expected.heading_mag_deg,
                                                                                      abs=1e-9)


def test_counts_are_never_converted():
    counts_doc = dict(DOC, raw_units="counts")
    assert va.field_nT(counts_doc, (1.0, 2.0, 3.0), raw_units="counts") == va.field_nT(counts_doc, (1.0, 2.0, 3.0))
    with pytest.raises(va.DocumentError, match="readings in mG cannot be applied to a document fitted on counts"):
        va.field_nT(counts_doc, (1.0, 2.0, 3.0), raw_units="mG")
    with pytest.raises(va.DocumentError, match="does not say its raw units"):
        va.field_nT({k: v for k, v in DOC.items() if k != "raw_units"}, (1.0, 2.0, 3.0), raw_units="mG")


def test_a_malformed_raw_units_is_refused():
    with pytest.raises(va.DocumentError, match="raw_units"):
        va.coefficients_of(dict(DOC, raw_units=7))


def test_the_c_header_skips_raw_units(tmp_path):
    """A document with ``raw_units`` parses in C and gives what Python gives for the same readings."""
    cc = require_cc()
    (tmp_path / "t.c").write_text(PROGRAM)
    out = subprocess.run([cc, "-std=c99", "-O2", f"-I{HEADER_DIR}", str(tmp_path / "t.c"), "-o", str(tmp_path / "t"),
                          "-lm"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    doc = dict(DOC, vehicle_id="AUV-01", version=3)
    text = json.dumps(doc).encode()
    raw_mG = (-12.0, 250.0, -80.0)
    factor = va.raw_unit_factor(doc, "mG")  # what the firmware multiplies by: 100
    sample = " ".join(repr(v * factor) for v in raw_mG) + " 5.0 -3.0\n"
    (tmp_path / "in.txt").write_bytes(b"D %d\n" % len(text) + text + b"\nS " + sample.encode())
    lines = subprocess.run([str(tmp_path / "t"), str(tmp_path / "in.txt")], capture_output=True, text=True,
                           timeout=60).stdout.splitlines()
    assert factor == 100.0 and lines[0].split() == ["P", "0", "AUV-01", "3"]
    expected = va.apply(doc, raw_mG, 5.0, -3.0, raw_units="mG")
    got = [float(v) for v in lines[1].split()[1:]]
    assert got[3] == pytest.approx(expected.total_nT, rel=1e-12) and got[5] == pytest.approx(expected.heading_deg, abs=1e-9)
