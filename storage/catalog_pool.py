"""A bounded pool of PostgreSQL connections for the catalog (``MAGCAL_CATALOG_POOL_SIZE``).

Opening a PostgreSQL session costs a TCP (or socket) handshake, authentication and a backend
process start — a few ms on loopback, more across hosts — and every store call opens one
(:class:`storage.catalog_pg.PostgresCatalog`). With a pool each process keeps up to N sessions
open (psycopg_pool's ``ConnectionPool``: checked before being handed out, replaced when broken)
and hands them out in turn; past N, a caller waits (up to the connect timeout) instead of
opening more, so a fleet of workers and API replicas stays within ``max_connections``.
``MAGCAL_CATALOG_POOL_SIZE=0`` opens a session per call (the behaviour before the pool).

One pool per process and URL (the last MAX_POOLS URLs used): a forked child never reuses its
parent's sessions. The pools are closed at the process' exit (``atexit``), before the
interpreter tears its modules down: left to ``ConnectionPool.__del__`` then, the pool's
scheduler printed "Exception ignored in ConnectionPool.__del__" and a traceback at the end of
every ``calibrate`` on PostgreSQL (issue 25 item 7).

Imported by :mod:`storage.catalog_pg` alone, so only a PostgreSQL catalog loads the driver.

May import: psycopg, psycopg_pool, the standard library.
"""

from __future__ import annotations

import atexit
import os
import threading

import psycopg
from psycopg_pool import ConnectionPool

#: The environment variable bounding the pool (see config.settings ``catalog_pool_size``).
POOL_SIZE_ENV = "MAGCAL_CATALOG_POOL_SIZE"
DEFAULT_POOL_SIZE = 4
#: Pools a process keeps at most (one per catalog URL; a process normally has one): the oldest closes.
MAX_POOLS = 4
#: How long closing a pool waits for its sessions to be handed back [s].
CLOSE_TIMEOUT_S = 5.0

_pools: dict[tuple[int, str], object] = {}
_lock = threading.Lock()


def pool_size_from_env() -> int:
    """The pool's bound; 0 = no pool. A value that is no integer ≥ 0 is refused by config.settings."""
    text = os.environ.get(POOL_SIZE_ENV, "").strip()
    return DEFAULT_POOL_SIZE if not text else max(0, int(text))


def catalog_pool(url: str, size: int, configure, timeout_s: float):
    """The process' pool for ``url`` (made on first use, ``size`` sessions at most)."""
    key = (os.getpid(), url)
    with _lock:
        pool = _pools.pop(key, None)
        if pool is None:
            pool = ConnectionPool(url, min_size=1, max_size=size, timeout=timeout_s, open=True,
                                  kwargs={"autocommit": True, "cursor_factory": psycopg.ClientCursor,
                                          "connect_timeout": int(timeout_s)},
                                  configure=configure, check=ConnectionPool.check_connection,
                                  name=f"magcal-catalog-{os.getpid()}")
            if not _pools:  # the first of this process: closed at its exit (once registered, per process)
                _register_close_at_exit()
        _pools[key] = pool  # most recently used last
        for old in [k for k in _pools if k != key][:max(0, len(_pools) - MAX_POOLS)]:
            _pools.pop(old).close(timeout=1.0)
        return pool


def return_connection(pool, raw) -> None:
    """Hand ``raw`` back: rolled back if a transaction is open; a broken one is dropped by the pool."""
    try:
        if not raw.closed and raw.info.transaction_status != 0:
            raw.rollback()
    except Exception:  # noqa: BLE001 — broken: close it, the pool then replaces it
        raw.close()
    pool.putconn(raw)


def close_pools() -> None:
    """Close every pool of this process (at its exit; tests, benchmarks)."""
    with _lock:
        for key in [k for k in _pools if k[0] == os.getpid()]:
            _pools.pop(key).close(timeout=CLOSE_TIMEOUT_S)


_registered_in: set[int] = set()


def _register_close_at_exit() -> None:
    """:func:`close_pools` at this process' exit, registered once per process (a forked child
    inherits its parent's registration list but none of its pools)."""
    if os.getpid() not in _registered_in:
        _registered_in.add(os.getpid())
        atexit.register(close_pools)


__all__ = ["POOL_SIZE_ENV", "DEFAULT_POOL_SIZE", "pool_size_from_env", "catalog_pool", "return_connection",
           "close_pools"]
