"""API replicas on one PostgreSQL catalog: what one serves, the other serves within a bound.

Two real ``magcal serve`` processes with different homes (as on two hosts, each with its own
published/ and auth/ files) share one catalog URL and one signing key. A roll-back made through
replica A, a version published by a third process and a token revoked are served by replica B
once its catalog watch (storage/catalog_watch.py: LISTEN/NOTIFY plus a 1 s poll of the change
counter) has rewritten its files. The delays are measured and printed (no timing assertion).
"""

from __future__ import annotations

import os
import time

import httpx
import pytest

from storage_helpers import document
from storage.store import Store
from tests.deploy.processes import free_port, start_logged, stop, venv_script, wait_http

pytestmark = pytest.mark.timeout(300)


def _served_version(client: httpx.Client, base: str, token: str) -> int | None:
    r = client.get(f"{base}/v1/vehicles/AUV-7/coefficients/latest", headers={"Authorization": f"Bearer {token}"})
    return r.json()["version"] if r.status_code == 200 else r.status_code


def _until(predicate, timeout_s: float = 30.0) -> float:
    """Seconds until ``predicate()`` held (polled every 5 ms); fails after ``timeout_s``."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            pytest.fail(f"not served by the other replica within {timeout_s:.0f} s")
        time.sleep(0.005)
    return time.monotonic() - t0


def test_a_rollback_through_one_replica_is_served_by_the_other(tmp_path, catalog_backend):
    assert catalog_backend == "postgres"
    home_a, home_b = tmp_path / "host-a", tmp_path / "host-b"
    store = Store.open(home_a)
    store.versions.add("AUV-7", document(bias=(1, 0, 0)), status="published")
    store.versions.add("AUV-7", document(bias=(2, 0, 0)), status="published")
    _, engineer = store.tokens.create("engineer", label="replica test")
    vehicle_id, vehicle = store.tokens.create("vehicle", "AUV-7")
    key = tmp_path / "signing.pem"
    env = dict(os.environ, MAGCAL_SIGNING_KEY_FILE=str(key), MAGCAL_CATALOG_POLL_S="1")
    env.pop("MAGCAL_TEST_HOOK", None)
    procs, bases = [], []
    try:
        for name, home in (("a", home_a), ("b", home_b)):
            port = free_port()
            log = tmp_path / f"serve-{name}.log"
            procs.append(start_logged([venv_script("magcal"), "serve", "--host", "127.0.0.1", "--port", str(port)],
                                      log, dict(env, MAGCAL_HOME=str(home))))
            bases.append(f"http://127.0.0.1:{port}")
            wait_http(f"{bases[-1]}/readyz", 90, procs[-1], log)
        a, b = bases
        assert not (home_a / "catalog.duckdb").exists() and not (home_b / "catalog.duckdb").exists()
        with httpx.Client(timeout=10) as client:
            assert _served_version(client, b, vehicle) == 2  # B's files were written at its start
            r = client.post(f"{a}/v1/vehicles/AUV-7/coefficients/rollback",
                            headers={"Authorization": f"Bearer {engineer}"},
                            json={"to_version": 1, "reason": "replica test"})
            assert r.status_code == 200, r.text
            assert _served_version(client, a, vehicle) == 1  # A wrote its own file in the request
            rollback_s = _until(lambda: _served_version(client, b, vehicle) == 1)
            # A third writer (a worker on another host) publishes version 3.
            Store.open(tmp_path / "host-c").versions.add("AUV-7", document(bias=(3, 0, 0)), status="published")
            publish_s = _until(lambda: _served_version(client, b, vehicle) == 3)
            assert _served_version(client, a, vehicle) == 3 or _until(lambda: _served_version(client, a, vehicle) == 3)
            store.tokens.revoke(vehicle_id)
            revoke_s = _until(lambda: _served_version(client, b, vehicle) == 401)
        print(f"\nserved by the other replica after: rollback {rollback_s * 1000:.0f} ms, "
              f"publish {publish_s * 1000:.0f} ms, token revocation {revoke_s * 1000:.0f} ms")
    finally:
        for p in procs:
            stop(p)
