"""API tokens: their catalog rows and the snapshot file the API authenticates from.

Owns the ``tokens`` table and ``<home>/auth/tokens.json`` (SHA-256 of each active secret →
token id, role, vehicle id, and the sensor of a vehicle token limited to one magnetometer —
issue 17, migration 013; the key is absent for a token that is not), rewritten atomically on every create and revoke, and on open when
a crash left it behind the catalog. Only the secret's SHA-256 is ever stored.

May import: storage's helper modules, the standard library.
"""

from __future__ import annotations

import hashlib
import json
import secrets
from pathlib import Path

from storage.atomic import atomic_write_bytes
from storage.catalog import transaction
from storage.errors import NotFoundError, StoreError
from storage.names import TOKEN_ROLES
from storage.paths import check_vehicle_id
from storage.rows import fetch_dicts, iso_utc, utc_now
from storage.sensors import check_sensor_id

TOKEN_PREFIX = "mc_"


def hash_secret(secret: str) -> str:
    """The SHA-256 (hex) under which a token secret is stored and looked up."""
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


def snapshot_entry(row: dict) -> dict:
    """One active token as the snapshot file holds it, from its ``tokens`` row (``sensor_id`` only
    when the token is limited to one magnetometer, so older snapshots read the same)."""
    entry = {"token_id": row["token_id"], "role": row["role"], "vehicle_id": row["vehicle_id"]}
    if row.get("sensor_id") is not None:
        entry["sensor_id"] = row["sensor_id"]
    return entry


def snapshot_of_rows(rows: list[dict]) -> dict:
    """The snapshot file's content from the ``tokens`` rows of the active tokens (also what
    :mod:`storage.repair` compares the file with)."""
    return {"tokens": {r["secret_sha256"]: snapshot_entry(r) for r in rows}}


def active_token_rows(con) -> list[dict]:
    """The active tokens' rows (every column: a catalog not yet migrated has no ``sensor_id``), by token id."""
    return fetch_dicts(con.execute("SELECT * FROM tokens WHERE revoked_at IS NULL ORDER BY token_id"))


class TokenRepository:
    """The API tokens of the store at ``home`` (built by :class:`storage.store.Store` as ``store.tokens``)."""

    def __init__(self, home: Path, catalog):
        self.home = home
        self._catalog = catalog

    def create(self, role: str, vehicle_id: str | None = None, label: str | None = None,
               sensor_id: str | None = None) -> tuple[str, str]:
        """Create an API token; return (token_id, secret). Only the secret's SHA-256 is stored:
        the secret cannot be shown again. ``sensor_id`` (a vehicle token only) limits it to the
        coefficients of that magnetometer of its vehicle (issue 17); None: the whole vehicle."""
        if role not in TOKEN_ROLES:
            raise StoreError(f"token role must be one of {', '.join(TOKEN_ROLES)}, got {role!r}")
        if (role == "vehicle") != (vehicle_id is not None):
            raise StoreError("a vehicle token needs a vehicle_id, and only a vehicle token may have one")
        if vehicle_id is not None:
            check_vehicle_id(vehicle_id)
        if sensor_id is not None:
            if role != "vehicle":
                raise StoreError(f"only a vehicle token may be limited to a sensor, not a {role} token")
            check_sensor_id(sensor_id)
        token_id = "tok_" + secrets.token_hex(6)
        secret = TOKEN_PREFIX + secrets.token_urlsafe(32)
        with self._catalog.exclusive() as con:
            with transaction(con, analytics=False):  # the analytics copy holds no token
                con.execute("INSERT INTO tokens (token_id, role, vehicle_id, secret_sha256, created_at, revoked_at, "
                            "label, sensor_id) VALUES (?, ?, ?, ?, ?, NULL, ?, ?)",
                            [token_id, role, vehicle_id, hash_secret(secret), utc_now(), label, sensor_id])
            self.write_snapshot(con)
        return token_id, secret

    def revoke(self, token_id: str) -> None:
        with self._catalog.exclusive() as con:
            with transaction(con, analytics=False):  # the analytics copy holds no token
                row = con.execute("SELECT revoked_at FROM tokens WHERE token_id = ?", [token_id]).fetchone()
                if row is None:
                    raise NotFoundError(f"no token {token_id!r}")
                if row[0] is None:
                    con.execute("UPDATE tokens SET revoked_at = ? WHERE token_id = ?", [utc_now(), token_id])
            self.write_snapshot(con)

    def list(self) -> list[dict]:
        """Every token (no secrets, no hashes), newest first."""
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT token_id, role, vehicle_id, sensor_id, label, created_at, revoked_at "
                                           "FROM tokens ORDER BY created_at DESC, token_id"))
        return [dict(r, created_at=iso_utc(r["created_at"]), revoked_at=iso_utc(r["revoked_at"]),
                     active=r["revoked_at"] is None) for r in rows]

    @property
    def snapshot_path(self) -> Path:
        return self.home / "auth" / "tokens.json"

    def read_snapshot(self) -> dict:
        """``{"tokens": {sha256: {"token_id", "role", "vehicle_id"[, "sensor_id"]}}}`` of the active tokens, from
        the snapshot file (no catalog access); empty when there are none."""
        try:
            return json.loads(self.snapshot_path.read_bytes())
        except FileNotFoundError:
            return {"tokens": {}}

    def write_snapshot(self, con, only_if_stale: bool = False) -> None:
        """Write the snapshot file from the catalog on ``con`` (under the exclusive lock);
        ``only_if_stale``: leave a file that already holds the same bytes."""
        data = json.dumps(snapshot_of_rows(active_token_rows(con)), sort_keys=True, indent=1).encode()
        path = self.snapshot_path
        if only_if_stale and path.exists() and path.read_bytes() == data:
            return
        atomic_write_bytes(path, data)


__all__ = ["TokenRepository", "hash_secret", "TOKEN_PREFIX", "snapshot_entry", "snapshot_of_rows", "active_token_rows"]
