"""vehicle/c/magcal_apply.h compiled with cc (C99, -Wall -Werror -pedantic) against the vectors (1e-6).

The test writes the documents (as served: compact, sorted keys; and re-formatted: indented,
keys in reverse order) and the samples to a plain text file; a small C program parses each
document with magcal_parse, applies it with magcal_apply and prints the results, which are
compared here. Skipped when there is no C compiler (a failure under CI=true).
"""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest

from tests.real_components import require_component
from tests.vehicle.conftest import ROOT

HEADER_DIR = ROOT / "vehicle" / "c"
CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


def require_cc() -> str:
    """The C compiler, or a skip that says what to install (a failure under CI=true)."""
    return require_component("a C compiler (cc, gcc or clang)", CC, "apt-get install gcc (scripts/test.sh does so as root)")

PROGRAM = r"""
#define MAGCAL_APPLY_IMPLEMENTATION
#define MAGCAL_APPLY_STATIC
#include "magcal_apply.h"
#include <stdio.h>

static char text[1 << 20];

int main(int argc, char **argv)
{
    FILE *f = fopen(argv[1], "rb");
    char tag[4];
    size_t n;
    int rc = MAGCAL_ERR_ARG;
    magcal_coeffs c;
    magcal_output o;
    double raw[3], roll, pitch;
    if (argc != 2 || f == NULL) return 2;
    while (fscanf(f, "%3s", tag) == 1) {
        if (tag[0] == 'D') {
            if (fscanf(f, "%zu", &n) != 1 || n >= sizeof text || fgetc(f) != '\n') return 3;
            if (fread(text, 1, n, f) != n) return 4;
            rc = magcal_parse(text, n, &c);
            printf("P %d %s %ld\n", rc, rc == MAGCAL_OK ? c.vehicle_id : "-", rc == MAGCAL_OK ? c.version : 0L);
        } else if (tag[0] == 'S') {
            if (fscanf(f, "%lf %lf %lf %lf %lf", &raw[0], &raw[1], &raw[2], &roll, &pitch) != 5) return 5;
            if (rc != MAGCAL_OK) return 6;
            if (magcal_apply(&c, raw, roll, pitch, &o) != MAGCAL_OK) return 7;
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


def _reordered(doc):
    if isinstance(doc, dict):
        return {k: _reordered(doc[k]) for k in reversed(list(doc))}
    if isinstance(doc, list):
        return [_reordered(v) for v in doc]
    return doc


def _texts(doc: dict) -> list[bytes]:
    compact = json.dumps(doc, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
    pretty = json.dumps(_reordered(doc), indent=2, ensure_ascii=False).replace("\n", "\r\n").encode()
    return [compact, b" \t\n" + pretty + b"\n"]


@pytest.fixture(scope="module")
def program(tmp_path_factory):
    require_cc()
    d = tmp_path_factory.mktemp("c")
    (d / "t.c").write_text(PROGRAM)
    exe = d / "t"
    for source in (d / "t.c", HEADER_DIR / "example.c"):
        out = subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic",
                              f"-I{HEADER_DIR}", str(source), "-o", str(d / source.stem), "-lm"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
    return exe


def _run(program, tmp_path, chunks: list[bytes]) -> list[list[str]]:
    path = tmp_path / "input.txt"
    path.write_bytes(b"".join(chunks))
    out = subprocess.run([str(program), str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, (out.returncode, out.stderr)
    return [line.split() for line in out.stdout.splitlines()]


def test_c_header_reproduces_vectors(program, tmp_path, vectors):
    chunks, expected = [], []
    for case in vectors["cases"]:
        for text in _texts(case["document"]):
            chunks.append(b"D %d\n" % len(text) + text + b"\n")
            expected.append(("P", case))
            for s in case["samples"]:
                chunks.append(("S " + " ".join(repr(float(v)) for v in [*s["raw"], s["roll_deg"], s["pitch_deg"]])
                               + "\n").encode())
                expected.append(("O", s))
    lines = _run(program, tmp_path, chunks)
    assert len(lines) == len(expected)
    worst = 0.0
    for line, (kind, want) in zip(lines, expected):
        assert line[0] == kind
        if kind == "P":
            assert line[1:] == ["0", want["document"]["vehicle_id"], str(want["document"]["version"])], want["name"]
            continue
        got = [float(v) for v in line[1:]]
        for g, w in zip(got[:3], want["field_nT"]):
            assert abs(g - w) <= 1e-6 * max(abs(w), want["total_nT"])
        assert got[3] == pytest.approx(want["total_nT"], rel=1e-6)
        for g, w in zip(got[4:], (want["heading_mag_deg"], want["heading_deg"])):
            assert 0.0 <= g < 360.0
            d = abs((g - w + 180.0) % 360.0 - 180.0)
            worst = max(worst, d)
            assert d < 1e-6
    assert worst < 1e-9  # double precision throughout: far inside the 1e-6 contract


def test_c_header_refuses_what_python_refuses(program, tmp_path, vectors):
    codes = {"model": {"-4"}, "invalid": {"-2", "-3"}}
    chunks, expected = [], []
    for r in vectors["refusals"]:
        for text in _texts(r["document"]):
            chunks.append(b"D %d\n" % len(text) + text + b"\n")
            expected.append(r)
    extra = [(b'{"bias":[1,2,3],"scale":[1,1,1],"bias":[1,2,3]}', "-5"),  # duplicate key
             (b'{"bias":[1,2,3],"scale":[1,1,1]', "-1"),  # truncated (half-downloaded)
             (b'{"bias":[1,2,3],"scale":[1,1,1]} x', "-1"),  # trailing bytes
             (b'{"bias":[1,2,NaN],"scale":[1,1,1]}', "-1"),
             (b'{"bias":[1,2,1e999],"scale":[1,1,1]}', "-3"),  # overflows to infinity
             (b'[1,2,3]', "-1"), (b'', "-1"),
             (b'{"model":"axis-aligned","bias":[1,2,3],"scale":[1,1,1],"q":[[[{"a":"\\"]"}]]]}', "0")]
    for text, _ in extra:
        chunks.append(b"D %d\n" % len(text) + text + b"\n")
    lines = _run(program, tmp_path, chunks)
    for line, r in zip(lines, expected):
        assert line[1] in codes[r["error"]], (r["name"], line)
    assert [line[1] for line in lines[len(expected):]] == [code for _, code in extra]
