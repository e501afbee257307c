"""The service file of a running ``magcal up`` (``<home>/up/service.json``): where it is, what it
says, and a flow command adopting that service's Prefect server.

``magcal up`` (:mod:`services.cli.up`) writes the file once every part answers and removes it when
it stops; a flow command run in its own process with PREFECT_API_URL unset uses the Prefect server
it names (:func:`adopt_running_service`, from :func:`services.cli.prefect_setup.prepare_prefect`)
instead of starting a temporary one (10-16 s). Only a live ``up`` whose Prefect server answers is
adopted.

May import: the standard library only (it runs before Prefect is imported).
"""

from __future__ import annotations

import json
import os
import urllib.error
import urllib.request
from pathlib import Path

STATE_DIR = "up"
SERVICE_FILE = "service.json"


def state_dir(home) -> Path:
    return Path(home) / STATE_DIR


def service_file(home) -> Path:
    """``<home>/up/service.json``: where a running ``magcal up`` says what it runs."""
    return state_dir(home) / SERVICE_FILE


def _pid_alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except (ProcessLookupError, ValueError, TypeError):
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def http_ok(url: str, timeout_s: float = 2.0) -> bool:
    """True when ``url`` answers 2xx within ``timeout_s`` [s]."""
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as r:
            return 200 <= r.status < 300
    except (OSError, urllib.error.URLError, ValueError):
        return False


def read_running_service(home) -> dict | None:
    """The service file's contents when its ``up`` process is alive and its Prefect server
    answers ``/health``; None otherwise (no file, a stale file, a server not answering)."""
    path = service_file(home)
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(info, dict) or not _pid_alive(info.get("pid")):
        return None
    url = info.get("prefect_api_url")
    if not isinstance(url, str) or not http_ok(url.rstrip("/") + "/health"):
        return None
    return info


def adopt_running_service(home, progress=None) -> str | None:
    """Point PREFECT_API_URL at the Prefect server of a running ``magcal up`` on this store,
    when PREFECT_API_URL is unset; return the URL used (None: nothing adopted)."""
    if os.environ.get("PREFECT_API_URL"):
        return None
    info = read_running_service(home)
    if info is None:
        return None
    os.environ["PREFECT_API_URL"] = info["prefect_api_url"]
    if progress is not None:
        progress(f"using the Prefect server of `magcal up` (pid {info['pid']}) at {info['prefect_api_url']}")
    return info["prefect_api_url"]


__all__ = ["STATE_DIR", "SERVICE_FILE", "state_dir", "service_file", "read_running_service", "adopt_running_service",
           "http_ok"]
