"""Issue 15, item 2: ``magcal demo`` without a terminal says what it stages on purpose (AUV-03's
rejection, AUV-02's drift flag), prints magcal's progress as it goes, and none of Prefect's INFO
lines, tracebacks (AUV-03's spin test is refused inside a task) or library warnings."""

import os
import re
import subprocess
import sys

import pytest

from service_helpers import MAGCAL, REPO

pytestmark = pytest.mark.slow


def test_demo_tells_what_is_staged_and_stays_quiet(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_API", "MAGCAL_"))}
    command = [str(MAGCAL)] if MAGCAL.exists() else [sys.executable, "-m", "services.cli"]
    proc = subprocess.run(command + ["demo", "--home", str(tmp_path / "demo")], capture_output=True, text=True,
                          env=env, cwd=tmp_path, timeout=900, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-3000:]
    err = proc.stderr.splitlines()
    # Said before the work starts, and again in the summary.
    staged = [l for l in err if l.startswith("magcal: staged on purpose: ")]
    assert len(staged) == 2 and "AUV-03" in staged[0] and "REJECTED" in staged[0]
    assert "AUV-02" in staged[1] and "FLAGGED" in staged[1]
    assert err.index(staged[0]) < next(i for i, l in enumerate(err) if "processing the inbox" in l)
    assert "Staged on purpose (the demo's point, not a fault):" in proc.stdout
    # Progress without a terminal: each file, each calibration step, the gates.
    assert sum(l.startswith("magcal: processed ") for l in err) == 11
    assert any(l.startswith("magcal: backstep: pass 0: step ") for l in err)
    assert any("sphere_fit: refused" in l and "z axis" in l for l in err)
    # Nothing else: every line is magcal's, no Prefect line, no traceback, no warning.
    assert all(l.startswith("magcal: ") for l in err if l.strip()), [l for l in err if not l.startswith("magcal: ")][:10]
    assert not any(re.match(r"\d\d:\d\d:\d\d\.\d{3} \| ", l) for l in err)
    assert "Traceback" not in proc.stderr and "Warning" not in proc.stderr
