"""Leases of calibration runs: a run is 'running' only while a live process renews it.

The process that creates or claims a run (``Store.runs.create``, ``Store.runs.claim``, any step it
records) owns it: the run row carries the owner's host, pid and a lease expiry, and one daemon
thread per process renews the leases of the runs it holds every :func:`renew_every_s` seconds
until they finish. Any process that opens the store or lists runs marks a running run
``failed`` (abandoned) when its owner is a dead process of this host, or when its lease ran out
(the owner is on another host, or stopped renewing). A process that holds a run but has not
written to it for :data:`MAX_SILENT_S` stops renewing it (a run handed to a worker that never
took it does not stay running forever).

May import: the standard library.
"""

from __future__ import annotations

import os
import threading
import time

#: How long a run's lease lasts after each renewal [s]; ``MAGCAL_RUN_LEASE_S`` overrides it (tests).
RUN_LEASE_S = 120.0
#: A process stops renewing a run it has not written to for this long [s].
MAX_SILENT_S = 3600.0
#: A run made before leases existed (no lease recorded) counts as abandoned after this long [s].
LEGACY_RUN_STALE_S = 6 * 3600.0


def run_lease_s() -> float:
    """The lease length now in force [s] (``MAGCAL_RUN_LEASE_S``, else :data:`RUN_LEASE_S`)."""
    try:
        value = float(os.environ.get("MAGCAL_RUN_LEASE_S", RUN_LEASE_S))
    except ValueError:
        value = RUN_LEASE_S
    return value if value > 0 else RUN_LEASE_S


def renew_every_s() -> float:
    """Seconds between renewals: a quarter of the lease, so three renewals may be missed [s]."""
    return run_lease_s() / 4.0


class Heartbeat:
    """The runs this process holds, per store's run repository, renewed by one daemon thread."""

    def __init__(self):
        self._lock = threading.Lock()
        self._held: dict[str, tuple[object, float]] = {}  # run_id -> (run repository, last write [monotonic s])
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None

    def hold(self, runs, run_id: str) -> None:
        """Renew ``run_id`` of ``runs`` (a store's :class:`storage.repositories.runs.RunRepository`)
        from now on (called on every write of the run)."""
        with self._lock:
            self._held[run_id] = (runs, time.monotonic())
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._loop, name="magcal-run-lease", daemon=True)
                self._thread.start()

    def release(self, run_id: str) -> None:
        with self._lock:
            self._held.pop(run_id, None)

    def held(self) -> list[str]:
        with self._lock:
            return list(self._held)

    def _loop(self) -> None:
        while True:
            self._wake.wait(renew_every_s())
            self._wake.clear()
            now = time.monotonic()
            with self._lock:
                silent = [r for r, (_, at) in self._held.items() if now - at > MAX_SILENT_S]
                for run_id in silent:
                    del self._held[run_id]
                by_store: dict[int, tuple[object, list[str]]] = {}
                for run_id, (runs, _) in self._held.items():
                    by_store.setdefault(id(runs), (runs, []))[1].append(run_id)
                if not self._held:
                    self._thread = None
                    return
            for runs, run_ids in by_store.values():
                try:
                    kept = set(runs.renew_leases(run_ids))
                except Exception:  # a busy or unreachable catalog: try again at the next beat
                    continue
                with self._lock:
                    for run_id in run_ids:
                        if run_id not in kept:  # finished, or taken over by another process
                            self._held.pop(run_id, None)


HEARTBEAT = Heartbeat()
