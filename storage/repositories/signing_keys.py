"""The document-signing keys in service, as the catalog records them (issue 25, migration 014).

Owns the ``signing_keys`` table: one row per public key ever in service (``key_id`` as
``services.signing.key_id`` computes it, its PEM, when it was added; ``overlap_until`` when a
newer key replaced it: until then it still signs beside the newer one; ``retired_at`` once it signs
nothing more). The private keys stay in each home's key files: the catalog says which ids every
server on it must sign with, so two servers on one catalog never sign with different keys, and a
home that lost its key cannot silently make a new one (``services.keyring``).

May import: storage's helper modules, the standard library.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

from storage.catalog import transaction
from storage.errors import ConflictError
from storage.rows import fetch_dicts, iso_utc, utc_now


def _row(r: dict) -> dict:
    return {"key_id": r["key_id"], "public_key_pem": r["public_key_pem"], "added_at": iso_utc(r["added_at"]),
            "overlap_until": iso_utc(r["overlap_until"]), "retired_at": iso_utc(r["retired_at"])}


def keys_in_service(rows: list[dict], now: _dt.datetime) -> list[dict]:
    """Of the ``signing_keys`` rows (oldest first), those that sign at ``now``: the newest key not
    retired, and each older one whose rotation overlap has not ended — the one rule."""
    live = [r for r in rows if r["retired_at"] is None]
    return [_row(r) for i, r in enumerate(live)
            if i == len(live) - 1 or (r["overlap_until"] is not None and r["overlap_until"] > now)]


class SigningKeyRepository:
    """The ``signing_keys`` rows of a store's ``catalog`` (holds no connection)."""

    def __init__(self, home: Path, catalog):
        self.home = home
        self._catalog = catalog

    def in_service(self, now: _dt.datetime | None = None) -> list[dict]:
        """The keys that sign now, oldest first: the newest key, and each older one whose
        rotation overlap has not ended (``now`` default: the current UTC time)."""
        with self._catalog.shared() as con:
            rows = fetch_dicts(con.execute("SELECT * FROM signing_keys ORDER BY added_at, key_id"))
        return keys_in_service(rows, utc_now() if now is None else now)

    def recorded(self) -> list[dict]:
        """Every key ever recorded, oldest first."""
        with self._catalog.shared() as con:
            return [_row(r) for r in fetch_dicts(con.execute("SELECT * FROM signing_keys ORDER BY added_at, key_id"))]

    def record_first(self, key_id: str, public_key_pem: str) -> list[dict]:
        """Record ``key_id`` as the key in service if the catalog records none yet (the first
        server or command that signs); return the keys in service (another's, if it was first)."""
        with self._catalog.exclusive() as con:
            with transaction(con):
                if con.execute("SELECT count(*) FROM signing_keys").fetchone()[0] == 0:
                    con.execute("INSERT INTO signing_keys (key_id, public_key_pem, added_at) VALUES (?, ?, ?)",
                                [key_id, public_key_pem, utc_now()])
        return self.in_service()

    def rotate(self, key_id: str, public_key_pem: str, overlap_s: float) -> list[dict]:
        """Put ``key_id`` in service as the newest key; the keys in service so far sign beside it
        for ``overlap_s`` [s] more, then retire. Returns the keys in service."""
        now = utc_now()
        with self._catalog.exclusive() as con:
            with transaction(con):
                if con.execute("SELECT count(*) FROM signing_keys WHERE key_id = ?", [key_id]).fetchone()[0]:
                    raise ConflictError(f"signing key {key_id} is recorded already")
                con.execute("UPDATE signing_keys SET overlap_until = ? WHERE retired_at IS NULL AND "
                            "(overlap_until IS NULL OR overlap_until > ?)",
                            [now + _dt.timedelta(seconds=float(overlap_s)), now])
                con.execute("UPDATE signing_keys SET retired_at = ? WHERE retired_at IS NULL AND overlap_until <= ?",
                            [now, now])
                con.execute("INSERT INTO signing_keys (key_id, public_key_pem, added_at) VALUES (?, ?, ?)",
                            [key_id, public_key_pem, now])
        return self.in_service()


__all__ = ["SigningKeyRepository", "keys_in_service"]
