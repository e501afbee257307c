"""Helpers shared by the services tests (import them as ``from service_helpers import …``;
never ``from conftest import``: several test folders have a conftest.py).

A seeded store (:class:`Seed`), copies of it, an in-process API client, the installed
``magcal`` command run as a user runs it, and a real ``magcal up`` (:func:`up_running`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from storage.store import Store

REPO = Path(__file__).resolve().parents[2]
MAGCAL = REPO / ".venv" / "bin" / "magcal"


@dataclass
class Seed:
    """What a seeded store holds: token secrets by name, ids, the trial files."""

    home: Path
    tokens: dict[str, str] = field(default_factory=dict)
    token_ids: dict[str, str] = field(default_factory=dict)
    trial_ids: dict[str, str] = field(default_factory=dict)
    run_id: str = ""
    files: dict[str, Path] = field(default_factory=dict)

    def auth(self, name: str) -> dict:
        return {"Authorization": f"Bearer {self.tokens[name]}"}


def copy_seed(template: Seed, dest: Path) -> Seed:
    shutil.copytree(template.home, dest)
    return dataclasses.replace(template, home=Store.open(dest).home)


def make_client(seed: Seed, **settings):
    from fastapi.testclient import TestClient

    from config.settings import MagcalSettings
    from services.app import create_app

    app = create_app(MagcalSettings(home=seed.home, **settings))
    return TestClient(app, raise_server_exceptions=False)


def magcal(*args, home=None, check=None, timeout=180):
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    if home is not None:
        env["MAGCAL_HOME"] = str(home)
    command = [str(MAGCAL)] if MAGCAL.exists() else [sys.executable, "-m", "services.cli"]
    proc = subprocess.run(command + [str(a) for a in args], capture_output=True, text=True, env=env, cwd=REPO,
                          timeout=timeout)
    if check is not None:
        assert proc.returncode == check, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    return proc


def one_line_error(proc, code=2) -> str:
    assert proc.returncode == code, (proc.returncode, proc.stdout, proc.stderr)
    lines = [l for l in proc.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("magcal: error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


def process_cmdline(pid: int) -> str:
    """A process' command line from /proc ("" once it is gone)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def process_alive(pid: int) -> bool:
    """Whether a process runs (a zombie, ended but not yet reaped, does not), from /proc."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"



def free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def up_running(home: Path, log: Path, *, extra_env: dict | None = None, start_timeout_s: float = 600):
    """``magcal up`` on ``home`` as a real subprocess (its Prefect server, the worker, the API,
    the inbox watcher) for the block: yields ``(process, service info, API base URL)``; SIGTERM
    at the end (SIGKILL to its group if it does not stop)."""
    import json
    import signal
    import time

    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    env.update(MAGCAL_HOME=str(home), **(extra_env or {}))
    command = [str(MAGCAL)] if MAGCAL.exists() else [sys.executable, "-m", "services.cli"]
    api_port = free_port()
    with open(log, "wb") as out:
        up = subprocess.Popen(command + ["up", "--port", str(api_port), "--no-prefect-ui", "--interval", "1"],
                              env=env, cwd=REPO, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        service = Path(home) / "up" / "service.json"
        try:
            deadline = time.monotonic() + start_timeout_s
            while not service.exists():
                assert up.poll() is None, log.read_text()[-3000:]
                assert time.monotonic() < deadline, log.read_text()[-3000:]
                time.sleep(1)
            yield up, json.loads(service.read_text()), f"http://127.0.0.1:{api_port}"
        finally:
            if up.poll() is None:
                up.send_signal(signal.SIGTERM)
                try:
                    up.wait(timeout=120)
                except subprocess.TimeoutExpired:
                    os.killpg(up.pid, signal.SIGKILL)
                    up.wait()
