"""Serving the API with uvicorn: what ``magcal serve`` calls.

uvloop + httptools (``uvicorn[standard]``) roughly double the throughput of the hot path. The
access log shows method, path and status only — never headers, so never a token; the app logs
no request headers either.

May import: services.app, services.keyring, storage, config.settings, uvicorn, the standard library.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import uvicorn
from config.settings import get_settings
from services.keyring import load_signing_keys
from storage.store import Store

LOG_CONFIG = {
    "version": 1,
    "disable_existing_loggers": False,
    "formatters": {
        "default": {"()": "uvicorn.logging.DefaultFormatter", "fmt": "%(asctime)s %(levelprefix)s %(name)s: %(message)s"},
        "access": {"()": "uvicorn.logging.AccessFormatter",
                   "fmt": '%(asctime)s %(levelprefix)s %(client_addr)s "%(request_line)s" %(status_code)s'},
    },
    "handlers": {
        "default": {"formatter": "default", "class": "logging.StreamHandler", "stream": "ext://sys.stderr"},
        "access": {"formatter": "access", "class": "logging.StreamHandler", "stream": "ext://sys.stdout"},
    },
    "loggers": {
        "uvicorn": {"handlers": ["default"], "level": "INFO", "propagate": False},
        "uvicorn.error": {"level": "INFO"},
        "uvicorn.access": {"handlers": ["access"], "level": "INFO", "propagate": False},
        "magcal": {"handlers": ["default"], "level": "INFO", "propagate": False},
    },
}


def prepare(home: Path) -> Path:
    """Open the store once (migrations, recovery) and load the signing keys (created only for a
    store that never signed: services.keyring) before any worker starts, so workers never race on
    either. Returns the resolved home."""

    store = Store.open(home)
    load_signing_keys(store, get_settings(fresh=True))  # a lost or another home's key: one line, no start
    return store.home


def serve(home: Path, host: str, port: int, workers: int, *, access_log: bool = True) -> None:
    """Serve the API on ``host:port`` with ``workers`` uvicorn processes until interrupted."""

    os.environ["MAGCAL_HOME"] = str(Path(home).expanduser().absolute())
    resolved = prepare(Path(os.environ["MAGCAL_HOME"]))
    os.environ["MAGCAL_HOME"] = str(resolved)

    # httptools has no cap on a request's headers: services.limits' protocol adds one (431).
    max_head = get_settings(fresh=True).max_header_kb * 1024
    uvicorn.run("services.app:create_app", factory=True, host=host, port=int(port), workers=int(workers),
                loop="uvloop", http="services.limits:BoundedHttpToolsProtocol", h11_max_incomplete_event_size=max_head,
                log_config=LOG_CONFIG, access_log=access_log,
                proxy_headers=False, server_header=False, date_header=True)


def main(argv=None) -> None:
    """``python -m services.server --home H --host 127.0.0.1 --port 8000 --workers 1`` (tests, bench)."""


    s = get_settings()
    p = argparse.ArgumentParser(prog="python -m services.server")
    p.add_argument("--home", type=Path, default=s.resolved_home())
    p.add_argument("--host", default=s.api_host)
    p.add_argument("--port", type=int, default=s.api_port)
    p.add_argument("--workers", type=int, default=s.api_workers)
    p.add_argument("--no-access-log", action="store_true")
    a = p.parse_args(argv)
    serve(a.home, a.host, a.port, a.workers, access_log=not a.no_access_log)


if __name__ == "__main__":
    main()
