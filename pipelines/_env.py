"""Prefect's environment defaults for this machine, set before anything imports prefect.

The ephemeral server takes 10-16 s to start here, against Prefect's default start-up timeout
of 20 s; telemetry cannot reach its endpoint on a closed network. Values the user has set win.
May import: the standard library only.
"""

from __future__ import annotations

import os

DEFAULTS = {
    "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "90",
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "DO_NOT_TRACK": "1",
}


def prefect_defaults() -> None:
    for name, value in DEFAULTS.items():
        os.environ.setdefault(name, value)


def mode() -> str:
    """'server <url>' when PREFECT_API_URL is set, else 'ephemeral'."""
    url = os.environ.get("PREFECT_API_URL")
    return f"server {url}" if url else "ephemeral"


prefect_defaults()
