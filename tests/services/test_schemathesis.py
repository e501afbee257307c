"""The OpenAPI schema against the running app: schemathesis fuzzes every operation over HTTP.

Bounded: a few examples per operation and a time budget. The report endpoints are left out
(each example renders matplotlib figures for seconds); their auth and errors are covered in
test_live.py. No request may get a 500, and every answer must match the documented status
codes, content types and schemas.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.real_components import require_component

CHECKS = "not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance"


def _schemathesis() -> list[str]:
    exe = Path(sys.executable).with_name("schemathesis")
    if exe.exists():
        return [str(exe)]
    return require_component("the schemathesis command", ["schemathesis"] if shutil.which("schemathesis") else None,
                             "pip install -c constraints.txt -e '.[test]' (scripts/test.sh does so)")


@pytest.mark.parametrize("role", ["engineer", "vehicle1"])
def test_schemathesis_finds_no_server_error_and_no_schema_mismatch(live, role, tmp_path):
    seed, server = live
    cmd = _schemathesis() + [
        "run", f"{server.url}/openapi.json", "--checks", CHECKS,
        "-H", f"Authorization: Bearer {seed.tokens[role]}",
        "--max-examples", "5", "--max-time", "25", "--request-timeout", "20", "--seed", "1",
        "--exclude-path-regex", "report", "--suppress-health-check", "all", "--phases", "examples,coverage,fuzzing",
        "--no-color",
    ]
    # Every valid request to this one starts a real calibration process in the background:
    # fuzzing it would start dozens. tests/services/test_api.py covers it with real runs.
    cmd += ["--exclude-name", "POST /v1/vehicles/{vehicle_id}/calibrations"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=150, cwd=tmp_path)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-6000:]
    assert "500" not in [line.split()[-1] for line in out.splitlines() if line.strip().startswith("[")]
