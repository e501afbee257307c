"""API replicas on several hosts: follow the PostgreSQL catalog's changes into the served files.

Each ``magcal serve`` serves published documents and token hashes from files in its home
(``published/<id>.json``, ``auth/tokens.json``, read from memory; see services/cache.py). With
a DuckDB catalog one host writes them. With a PostgreSQL catalog another host may publish, roll
back or revoke; a trigger in the catalog (PostgreSQL migration 005) counts those changes in
``catalog_changes`` and sends ``NOTIFY magcal_catalog_changes`` when the change commits.

:class:`CatalogChangeWatcher` (a daemon thread of the serving process) listens on that channel
and reads the counter at least every ``MAGCAL_CATALOG_POLL_S`` seconds (default 1); when the
counter moves it rewrites, under the writers' lock, the published documents and the token
snapshot that differ from the catalog. The next request then serves the new bytes. So a
publication or roll-back made through any replica is served by every other within one
notification round trip plus one refresh (milliseconds; measured in
tests/storage/test_postgres_replicas.py), and at worst ``MAGCAL_CATALOG_POLL_S`` plus one refresh
when a notification is lost (a dropped connection is re-opened and the counter re-read).

The listening session is the catalog's own (:meth:`storage.catalog_pg.PostgresCatalog.listen`): this
module, imported by the API at its start, never imports the driver.

May import: storage, the standard library.
"""

from __future__ import annotations

import logging
import os
import threading

log = logging.getLogger("magcal.catalog_watch")

CHANNEL = "magcal_catalog_changes"
POLL_ENV = "MAGCAL_CATALOG_POLL_S"
DEFAULT_POLL_S = 1.0


def catalog_poll_s() -> float:
    """Longest time between two reads of the change counter [s] (``MAGCAL_CATALOG_POLL_S``)."""
    try:
        value = float(os.environ.get(POLL_ENV, DEFAULT_POLL_S))
    except ValueError:
        return DEFAULT_POLL_S
    return value if value > 0 else DEFAULT_POLL_S


def refresh_served_files(store) -> int:
    """Rewrite the published documents and the token snapshot of ``store``'s home that differ
    from its catalog (under the writers' lock, so never behind a writer's own files); return
    the number of (vehicle, sensor) with a published version."""
    with store._catalog.exclusive() as con:
        published = store.versions.materialise_every_published(con)
        store.tokens.write_snapshot(con, only_if_stale=True)
    return published


class CatalogChangeWatcher:
    """A daemon thread that keeps a home's served files in step with a PostgreSQL catalog."""

    def __init__(self, store, poll_s: float | None = None):
        self.store = store
        self.poll_s = catalog_poll_s() if poll_s is None else float(poll_s)
        self.refreshes = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> "CatalogChangeWatcher":
        self._thread = threading.Thread(target=self._run, name="magcal-catalog-watch", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _run(self) -> None:
        seen = None
        while not self._stop.is_set():
            try:
                with self.store._catalog.listen(CHANNEL) as conn:
                    while not self._stop.is_set():
                        counter = conn.execute("SELECT n FROM catalog_changes WHERE id = 1").fetchone()[0]
                        if counter != seen:
                            refresh_served_files(self.store)
                            self.refreshes += 1
                            seen = counter
                        for _ in conn.notifies(timeout=self.poll_s, stop_after=1):
                            pass  # woken early: read the counter again
            except Exception as e:  # an unreachable catalog: keep serving the files we have, retry
                log.warning("catalog watch: %s: %s; retrying in %.1f s", type(e).__name__,
                            str(e).strip().splitlines()[0] if str(e).strip() else "", self.poll_s)
                self._stop.wait(self.poll_s)


def start_catalog_watch(store) -> CatalogChangeWatcher | None:
    """Start following the catalog's changes when it is in PostgreSQL; None for a DuckDB catalog."""
    if getattr(store, "catalog_dialect", "duckdb") != "postgres":
        return None
    return CatalogChangeWatcher(store).start()


__all__ = ["CatalogChangeWatcher", "refresh_served_files", "start_catalog_watch", "catalog_poll_s"]
