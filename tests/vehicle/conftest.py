"""Fixtures for the vehicle-side tests: the repository root on sys.path (``vehicle`` is not yet
packaged), the shared vectors, and a real ``magcal serve`` on loopback."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

VECTORS_PATH = ROOT / "vehicle" / "test_vectors.json"


@pytest.fixture(autouse=True)
def _no_proxy(monkeypatch):
    # urllib honours *_proxy from the environment; loopback must not go through one.
    for name in ("http_proxy", "https_proxy", "HTTP_PROXY", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(name, raising=False)


@pytest.fixture(scope="session")
def vectors() -> dict:
    return json.loads(VECTORS_PATH.read_text(encoding="utf-8"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``python -m services.server`` in a subprocess on a temporary home; start/stop at will."""

    def __init__(self, home: Path):
        self.home = home
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc = None
        self.log = home / "server.log"

    def start(self) -> None:
        env = dict(os.environ, MAGCAL_HOME=str(self.home), PYTHONPATH=str(ROOT))
        env.pop("MAGCAL_SIGNING_KEY_FILE", None)
        with open(self.log, "ab") as fh:
            self.proc = subprocess.Popen([sys.executable, "-m", "services.server", "--home", str(self.home),
                                          "--host", "127.0.0.1", "--port", str(self.port), "--workers", "1",
                                          "--no-access-log"], cwd=ROOT, env=env, stdout=fh, stderr=fh)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"magcal serve exited: {self.log.read_text()[-2000:]}")
            try:
                with urllib.request.urlopen(self.url + "/v1/keys/signing", timeout=1) as r:
                    self.key = json.loads(r.read())
                    return
            except OSError:
                time.sleep(0.2)
        raise RuntimeError(f"magcal serve did not start: {self.log.read_text()[-2000:]}")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.proc = None


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("magcal-home"))
    srv.start()
    yield srv
    srv.stop()
