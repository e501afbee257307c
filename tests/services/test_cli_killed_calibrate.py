"""Issue 25 item 7: a SIGKILLed ``magcal calibrate`` leaves no Prefect temporary server running.

A real ``magcal calibrate`` on simulated trials, through Prefect's temporary server (no
PREFECT_API_URL): once the server process is up it is SIGKILLed, and the server (≈200 MB) must
end within seconds instead of running on with parent 1. Processes are found in ``/proc``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from service_helpers import magcal, process_alive, process_cmdline
from tests.real_components import require_component

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[2]


def _children(pid: int) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry))
    return found


def test_a_killed_calibrate_takes_prefects_temporary_server_with_it(tmp_path):
    require_component("/proc (Linux)", os.path.isdir("/proc"), "run the test on Linux")
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv

    home = tmp_path / "home"
    sims = simulate_fleet_vehicle("AUV-K1", seed=8)
    for kind, sim in zip(("calibration", "out_and_back"), sims):
        path = tmp_path / f"{kind}.csv"
        write_trial_csv(path, sim.trial)
        magcal("ingest", path, "--vehicle", "AUV-K1", "--kind", kind, "--home", home, check=0)

    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    env.update(PYTHONPATH=str(REPO), PREFECT_HOME=str(tmp_path / "prefect"))
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "calibrate", "--vehicle", "AUV-K1", "--home",
                             str(home)], env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    server = None
    try:
        deadline = time.monotonic() + 180
        while server is None:
            assert proc.poll() is None, "calibrate ended before its Prefect server was seen"
            assert time.monotonic() < deadline, "no Prefect server process appeared within 180 s"
            servers = [p for p in _children(proc.pid) if "prefect.server.api.server" in process_cmdline(p)]
            server = servers[0] if servers else None
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)

        deadline = time.monotonic() + 30
        while process_alive(server) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not process_alive(server), f"Prefect's server {server} still runs after its command was killed"
    finally:
        if proc.poll() is None:
            proc.kill()
        if server is not None and process_alive(server):
            os.kill(server, signal.SIGKILL)
