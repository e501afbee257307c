"""Issue 15, items 2 and 3 with Prefect: a whole day of commands, as a fleet engineer runs them.

One module fixture runs the day once — ingest, ``ingest --process``, ``calibrate`` (published,
then rejected by a strict gate), ``token create --output``, ``keys public``, a real ``magcal
serve`` (uvicorn on 127.0.0.1) and ``vehicle-sync`` against it with a good token file, the
three-line file ``token create > token`` used to make, a wrong token and a token with a space —
and keeps every output. The tests grep those outputs (and the server's log) for the secrets and
for Authorization values, and check what the flow commands print: a short summary on stdout,
magcal's progress on stderr, none of Prefect's INFO lines, no warning, no traceback.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from service_helpers import MAGCAL, REPO

pytestmark = pytest.mark.slow

VEHICLE = "AUV-D1"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Day:
    """Every command of the day, with its output."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.home = folder / "home"
        self.env = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_API", "MAGCAL_"))}
        self.env["MAGCAL_HOME"] = str(self.home)
        self.runs: dict[str, subprocess.CompletedProcess] = {}

    def __call__(self, name: str, *args, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
        command = [str(MAGCAL)] if MAGCAL.exists() else [sys.executable, "-m", "services.cli"]
        proc = subprocess.run(command + [str(a) for a in args], capture_output=True, text=True, cwd=self.folder,
                              env=dict(self.env, **(env or {})), timeout=timeout)
        self.runs[name] = proc
        return proc

    def all_output(self) -> str:
        return "\n".join(p.stdout + "\n" + p.stderr for p in self.runs.values())


@pytest.fixture(scope="module")
def day(tmp_path_factory):
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv

    folder = tmp_path_factory.mktemp("day")
    d = Day(folder)
    sims = simulate_fleet_vehicle(VEHICLE, seed=8)
    for kind, sim in zip(("calibration", "out_and_back", "validation"), sims):
        write_trial_csv(folder / f"{kind}.csv", sim.trial)

    d("ingest_spin", "ingest", "calibration.csv", "--vehicle", VEHICLE, "--kind", "calibration")
    d("ingest_process", "ingest", "out_and_back.csv", "--vehicle", VEHICLE, "--kind", "out_and_back", "--process")
    d("ingest_validation", "ingest", "validation.csv", "--vehicle", VEHICLE, "--kind", "validation")
    d("calibrate", "calibrate", "--vehicle", VEHICLE)
    d("calibrate_strict", "calibrate", "--vehicle", VEHICLE, env={"MAGCAL_GATE_MAX_HEADING_RMS_DEG": "0.01"})

    d("token_vehicle", "token", "create", "--role", "vehicle", "--vehicle", VEHICLE, "--output", "token")
    d("token_admin", "token", "create", "--role", "admin", "--output", "admin-token", "--json")
    d.secrets = [(folder / "token").read_text().strip(), (folder / "admin-token").read_text().strip()]
    keys = d("keys", "keys", "public")
    (folder / "signing-public.pem").write_text(keys.stdout)
    (folder / "token-3-lines").write_text(d("token_printed", "token", "create", "--role", "vehicle", "--vehicle",
                                            VEHICLE).stdout)
    d.secrets.append(d.runs["token_printed"].stdout.splitlines()[1])
    # The printed secret is the one output that must hold a secret: it is told apart below.
    d.printed = d.runs.pop("token_printed")
    (folder / "token-wrong").write_text(d.secrets[0] + "x\n")

    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    log = open(folder / "server.log", "wb")
    server = subprocess.Popen([str(MAGCAL), "serve", "--host", "127.0.0.1", "--port", str(port)], cwd=folder,
                              env=d.env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while True:
            assert server.poll() is None, (folder / "server.log").read_text()[-3000:]
            try:
                if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "magcal serve did not answer /healthz"
            time.sleep(0.2)
        sync = ["vehicle-sync", "--url", url, "--vehicle", VEHICLE, "--public-key", "signing-public.pem",
                "--cache", "cache", "--timeout", "10"]
        d("sync_good", *sync, "--token-file", "token")
        d("sync_three_lines", *sync, "--token-file", "token-3-lines")
        d("sync_wrong", *sync, "--token-file", "token-wrong")
        d("sync_space", *sync, "--token", d.secrets[0] + " extra")
        # A client sending a bad Authorization value: the server's log must not keep it.
        d.bad_header = httpx.get(f"{url}/v1/vehicles/{VEHICLE}/coefficients/latest",
                                 headers={"Authorization": f"Bearer {d.secrets[0]}x"}, timeout=10)
        d.good_header = httpx.get(f"{url}/v1/vehicles/{VEHICLE}/coefficients/latest",
                                  headers={"Authorization": f"Bearer {d.secrets[0]}"}, timeout=10)
    finally:
        server.terminate()
        try:
            server.wait(15)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
        log.close()
    d.server_log = (folder / "server.log").read_text()
    d("history", "history", "--vehicle", VEHICLE)
    d("fleet", "fleet")
    return d


def test_the_day_ran_as_expected(day):
    codes = {name: p.returncode for name, p in day.runs.items()}
    assert codes == {"ingest_spin": 0, "ingest_process": 0, "ingest_validation": 0, "calibrate": 0,
                     "calibrate_strict": 1, "token_vehicle": 0, "token_admin": 0, "keys": 0, "sync_good": 0,
                     "sync_three_lines": 2, "sync_wrong": 1, "sync_space": 2, "history": 0, "fleet": 0}, \
        {n: p.stderr[-1500:] for n, p in day.runs.items() if p.returncode}
    assert day.good_header.status_code == 200 and day.bad_header.status_code == 401
    processing = day.runs["ingest_process"].stdout
    assert "processing: calibrated, version 1 published" in processing


def test_no_secret_and_no_authorization_value_in_any_output(day):
    texts = {name: p.stdout + p.stderr for name, p in day.runs.items()}
    texts["server log"] = day.server_log
    texts["inbox and store logs"] = "\n".join(p.read_text(errors="replace") for p in day.home.rglob("*.log"))
    for name, text in texts.items():
        for secret in day.secrets:
            assert secret not in text, f"a secret in the output of {name}"
            assert secret[:12] not in text, f"part of a secret in the output of {name}"
        assert not re.search(r"(?i)bearer\s+(?!<token>)\S", text), f"an Authorization value in {name}: {text[-800:]}"
    # The bad files were refused with a clear reason, not blamed on the network.
    three = day.runs["sync_three_lines"].stderr
    assert "holds 3 non-empty lines" in three and "--output" in three and "connection" not in three
    assert "token refused (HTTP 401)" in day.runs["sync_wrong"].stderr
    assert "spaces, line breaks" in day.runs["sync_space"].stderr
    # token create --output: the secret went to the file only.
    assert "secret written to token (mode 0600)" in day.runs["token_vehicle"].stdout
    assert oct((day.folder / "token").stat().st_mode & 0o777) == "0o600"
    # Without --output the secret is printed once on stdout, and nowhere else.
    assert day.secrets[2] in day.printed.stdout and day.secrets[2] not in day.printed.stderr


def _prefect_lines(text: str) -> list[str]:
    return [l for l in text.splitlines() if re.match(r"\d\d:\d\d:\d\d\.\d{3} \| ", l) or "Finished in state" in l]


@pytest.mark.parametrize("name", ["ingest_process", "calibrate", "calibrate_strict"])
def test_flow_commands_are_quiet_and_show_magcals_progress(day, name):
    err = day.runs[name].stderr
    assert _prefect_lines(err) == [], err[-2000:]
    assert "Traceback" not in err and "Warning" not in err and "warning" not in err.lower(), err[-2000:]
    lines = err.splitlines()
    assert all(l.startswith("magcal: ") for l in lines if l.strip()), err[-2000:]
    assert any(re.fullmatch(r"magcal: backstep: pass 0: step -?\d+\.\d nT \(starting coefficients\)", l)
               for l in lines), err[-2000:]
    assert any(l.startswith("magcal: gates: ") for l in lines)
    assert any(l.startswith("magcal: sphere_fit: ") for l in lines)


def test_calibrate_prints_a_short_summary(day):
    out = day.runs["calibrate"].stdout
    lines = out.strip().splitlines()
    assert 3 <= len(lines) <= 20, out
    assert lines[0].startswith(f"{VEHICLE}: calibration PUBLISHED as version 2 (run run_")
    assert re.search(r"^  model: (full|axis-aligned)$", out, re.M)
    assert re.search(r"^  validation heading RMS: \d\.\d+ deg", out, re.M)
    run_id = re.search(r"\(run (run_[0-9a-f]{16})\)", lines[0]).group(1)
    assert f"  report: magcal report {run_id} -o {run_id}.html --home {day.home}" in lines
    assert "{" not in out  # no JSON document


def test_a_rejected_calibration_lists_each_failed_gate_with_value_and_limit(day):
    proc = day.runs["calibrate_strict"]
    out = proc.stdout
    lines = out.strip().splitlines()
    assert len(lines) <= 20 and lines[0].startswith(f"{VEHICLE}: calibration REJECTED as version 3"), out
    gate = next(l for l in lines if "heading_rms" in l and l.startswith("  - "))
    value = float(re.search(r": (\d+\.?\d*) \(limit 0\.01\)", gate).group(1))
    assert 0.01 < value < 2.0, gate
    assert f"keeps its published version" in out
    # the vehicle keeps getting version 2
    assert json.loads(day("after", "coefficients", "--vehicle", VEHICLE, "--json").stdout)["version"] == 2
