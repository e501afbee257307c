"""Thruster-current compensation on the vehicle (issue 16): vehicle/apply.py and the C header
against the shared ``current_cases`` vectors, and the refusals when a current is missing."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from tests.vehicle.conftest import ROOT
from tests.vehicle.test_c_header import HEADER_DIR, _texts, require_cc
from vehicle import apply as va
from vehicle.client import load_public_keys, verify_document

PROGRAM = r"""
#define MAGCAL_APPLY_IMPLEMENTATION
#include "magcal_apply.h"
#include <stdio.h>
#include <string.h>

static char text[1 << 20];

int main(int argc, char **argv)
{
    FILE *f = fopen(argv[1], "rb");
    char tag[4], name[80];
    size_t n;
    int rc = MAGCAL_ERR_ARG, k, m, idx;
    magcal_coeffs c;
    magcal_output o;
    double raw[3], roll, pitch, cur[MAGCAL_MAX_CURRENTS], v;
    if (argc != 2 || f == NULL) return 2;
    while (fscanf(f, "%3s", tag) == 1) {
        if (tag[0] == 'D') {
            if (fscanf(f, "%zu", &n) != 1 || n >= sizeof text || fgetc(f) != '\n') return 3;
            if (fread(text, 1, n, f) != n) return 4;
            rc = magcal_parse(text, n, &c);
            printf("P %d %d\n", rc, rc == MAGCAL_OK ? c.n_currents : -1);
        } else if (tag[0] == 'S') {
            if (fscanf(f, "%lf %lf %lf %lf %lf %d", &raw[0], &raw[1], &raw[2], &roll, &pitch, &m) != 6) return 5;
            for (k = 0; k < MAGCAL_MAX_CURRENTS; k++) cur[k] = 0.0;
            for (k = 0; k < m; k++) {
                if (fscanf(f, "%79s %lf", name, &v) != 2) return 6;
                idx = magcal_current_index(&c, name);
                if (idx < 0) return 9;
                cur[idx] = v;
            }
            printf("R %d\n", magcal_apply(&c, raw, roll, pitch, &o));
            rc = magcal_apply_currents(&c, raw, cur, m, roll, pitch, &o);
            if (rc != MAGCAL_OK) { printf("E %d\n", rc); continue; }
            printf("O %.17g %.17g %.17g %.17g %.17g %.17g\n", o.field_nT[0], o.field_nT[1], o.field_nT[2],
                   o.total_nT, o.heading_mag_deg, o.heading_deg);
        } else {
            return 8;
        }
    }
    fclose(f);
    return 0;
}
"""


def _heading_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def test_current_cases_are_there_and_move_the_heading(vectors):
    cases = vectors["current_cases"]
    assert {c["document"].get("model", "axis-aligned") for c in cases} == {"axis-aligned", "full"}
    assert sorted(len(c["document"]["current_comp"]) for c in cases) == [1, 2]
    for case in cases:
        assert len(case["samples"]) >= 50
        assert all(set(s["currents"]) == set(case["document"]["current_comp"]) for s in case["samples"])
        # Applied without the compensation the heading is off by up to degrees: the vectors test something.
        plain = {k: v for k, v in case["document"].items() if k not in ("current_comp", "signature")}
        worst = max(_heading_diff(va.heading_deg(plain, s["raw"], s["roll_deg"], s["pitch_deg"]), s["heading_deg"])
                    for s in case["samples"])
        assert worst > 0.5, case["name"]


def test_python_apply_reproduces_current_vectors(vectors):
    for case in vectors["current_cases"]:
        coeffs = va.coefficients_of(case["document"])
        assert [name for name, _, _ in coeffs.current_comp] == sorted(case["document"]["current_comp"])
        for s in case["samples"]:
            out = va.apply(coeffs, s["raw"], s["roll_deg"], s["pitch_deg"], currents=s["currents"])
            for got, want in zip(out.field_nT, s["field_nT"]):
                assert got == pytest.approx(want, rel=1e-9, abs=1e-9 * s["total_nT"]), case["name"]
            assert _heading_diff(out.heading_mag_deg, s["heading_mag_deg"]) < 1e-9
            assert _heading_diff(out.heading_deg, s["heading_deg"]) < 1e-9


def test_project_numerics_batch_reproduce_current_vectors(vectors):
    from calibration.coefficients import CoefficientSet
    for case in vectors["current_cases"]:
        cs = CoefficientSet.from_document(case["document"])
        raw = np.array([s["raw"] for s in case["samples"]])
        cur = {k: np.array([s["currents"][k] for s in case["samples"]]) for k in cs.current_channels}
        got = cs.heading_deg(raw, [s["roll_deg"] for s in case["samples"]],
                             [s["pitch_deg"] for s in case["samples"]], cur)
        assert max(_heading_diff(g, s["heading_deg"]) for g, s in zip(got, case["samples"])) < 1e-9


def test_python_refuses_to_apply_without_a_current(vectors):
    case = next(c for c in vectors["current_cases"] if len(c["document"]["current_comp"]) == 2)
    s = case["samples"][1]
    with pytest.raises(va.MissingCurrentError, match="current_stbd_a.*live current"):
        va.apply(case["document"], s["raw"], s["roll_deg"], s["pitch_deg"], currents={"current_port_a": 3.0})
    with pytest.raises(va.MissingCurrentError):
        va.heading_deg(case["document"], s["raw"], s["roll_deg"], s["pitch_deg"])
    from calibration.coefficients import CoefficientSet
    from calibration.current import MissingCurrentError
    with pytest.raises(MissingCurrentError, match="current_port_a, current_stbd_a"):
        CoefficientSet.from_document(case["document"]).field_nT(np.array([s["raw"]]), {})


def test_current_documents_verify_with_the_client_and_the_server(vectors):
    from services.signing import verify_document as server_verify
    keys = load_public_keys(vectors["public_key_pem"])
    for case in vectors["current_cases"]:
        body = json.dumps(case["document"]).encode()
        doc, coeffs = verify_document(body, keys, case["document"]["vehicle_id"])
        assert len(coeffs.current_comp) == len(case["document"]["current_comp"])
        assert server_verify(doc, vectors["public_key_pem"])


def test_current_refusals_in_the_shared_list(vectors):
    names = {r["name"] for r in vectors["refusals"]}
    assert {"current-comp-two-values", "current-comp-text", "current-comp-no-vector", "current-comp-list"} <= names
    for r in vectors["refusals"]:
        if r["name"].startswith("current-comp"):
            with pytest.raises(va.DocumentError):
                va.coefficients_of(r["document"])


@pytest.fixture(scope="module")
def program(tmp_path_factory):
    cc = require_cc()
    d = tmp_path_factory.mktemp("cc")
    (d / "t.c").write_text(PROGRAM)
    out = subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", f"-I{HEADER_DIR}",
                          str(d / "t.c"), "-o", str(d / "t"), "-lm"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return d / "t"


def _run(program, tmp_path, chunks):
    path = tmp_path / "input.txt"
    path.write_bytes(b"".join(chunks))
    out = subprocess.run([str(program), str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, (out.returncode, out.stderr)
    return [line.split() for line in out.stdout.splitlines()]


def test_c_header_applies_current_vectors_and_refuses_without_currents(program, tmp_path, vectors):
    chunks, expected = [], []
    for case in vectors["current_cases"]:
        for text in _texts(case["document"]):
            chunks.append(b"D %d\n" % len(text) + text + b"\n")
            expected.append(("P", case))
            for s in case["samples"]:
                cur = " ".join(f"{k} {v!r}" for k, v in reversed(list(s["currents"].items())))
                chunks.append(("S " + " ".join(repr(float(v)) for v in [*s["raw"], s["roll_deg"], s["pitch_deg"]])
                               + f" {len(s['currents'])} {cur}\n").encode())
                expected.append(("R", s))
                expected.append(("O", s))
    # A sample with one current too few: refused, not applied without it.
    two = next(c for c in vectors["current_cases"] if len(c["document"]["current_comp"]) == 2)
    text = _texts(two["document"])[0]
    chunks.append(b"D %d\n" % len(text) + text + b"\n")
    s = two["samples"][0]
    chunks.append(("S " + " ".join(repr(float(v)) for v in [*s["raw"], s["roll_deg"], s["pitch_deg"]])
                   + " 1 current_port_a 3.0\n").encode())
    lines = _run(program, tmp_path, chunks)
    assert lines[-3:] == [["P", "0", "2"], ["R", "-7"], ["E", "-7"]]
    lines = lines[:-3]
    assert len(lines) == len(expected)
    for line, (kind, want) in zip(lines, expected):
        assert line[0] == kind
        if kind == "P":
            assert line[1:] == ["0", str(len(want["document"]["current_comp"]))]
        elif kind == "R":
            assert line[1] == "-7"  # magcal_apply refuses a document that compensates currents
        else:
            got = [float(v) for v in line[1:]]
            for g, w in zip(got[:3], want["field_nT"]):
                assert abs(g - w) <= 1e-6 * max(abs(w), want["total_nT"])
            for g, w in zip(got[4:], (want["heading_mag_deg"], want["heading_deg"])):
                assert _heading_diff(g, w) < 1e-6


def test_c_header_refuses_malformed_current_comp(program, tmp_path):
    bad = [b'{"bias":[1,2,3],"scale":[1,1,1],"current_comp":{"current_a":{"raw_per_A":[1,2]}}}',
           b'{"bias":[1,2,3],"scale":[1,1,1],"current_comp":{"current_a":{"nominal_a":2}}}',
           b'{"bias":[1,2,3],"scale":[1,1,1],"current_comp":[[1,2,3]]}',
           b'{"bias":[1,2,3],"scale":[1,1,1],"current_comp":{"current_a":{"raw_per_A":[1,"2",3]}}}']
    dup = b'{"bias":[1,2,3],"scale":[1,1,1],"current_comp":{"current_a":{"raw_per_A":[1,2,3]},' \
          b'"current_a":{"raw_per_A":[1,2,3]}}}'
    ok = b'{"bias":[1,2,3],"scale":[1,1,1],"current_comp":null}'
    chunks = [b"D %d\n" % len(t) + t + b"\n" for t in bad + [dup, ok]]
    lines = _run(program, tmp_path, chunks)
    assert [line[1] for line in lines[:4]] != ["0"] * 4
    assert all(line[1] in ("-1", "-3") for line in lines[:4]), lines
    assert lines[4][1] == "-5"
    assert lines[5][1:] == ["0", "0"]


def test_example_program_takes_currents_and_refuses_without(tmp_path, vectors):
    cc = require_cc()
    exe = tmp_path / "example"
    out = subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", f"-I{HEADER_DIR}",
                          str(HEADER_DIR / "example.c"), "-o", str(exe), "-lm"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    case = next(c for c in vectors["current_cases"] if len(c["document"]["current_comp"]) == 2)
    doc = tmp_path / "doc.json"
    doc.write_text(json.dumps(case["document"]))
    s = case["samples"][5]
    args = [str(exe), str(doc), *map(repr, s["raw"]), repr(s["roll_deg"]), repr(s["pitch_deg"])]
    ok = subprocess.run(args + [f"{k}={v!r}" for k, v in s["currents"].items()], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    heading = float(ok.stdout.split("heading ")[-1].split()[0])
    assert _heading_diff(heading, s["heading_deg"]) < 1e-3
    short = subprocess.run(args + [f"current_port_a={s['currents']['current_port_a']!r}"], capture_output=True,
                           text=True)
    assert short.returncode == 1 and "refused" in short.stderr and "currents" in short.stderr
