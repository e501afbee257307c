"""Key custody (issue 25, item 3): which keys sign, and never a key invented in place of a lost one.

The catalog records the public keys in service (``store.signing_keys``, migration 014); each home
holds the private keys as PEM files: the configured ``signing_key_file`` (default
``<home>/keys/signing.pem``) and, beside it, ``signing-<key id>.pem`` for each key ``magcal keys
rotate`` made. :func:`load_signing_keys` is the one way a server or a command gets keys to sign
with, and it refuses (one line, :class:`KeyCustodyError`, code first):

- ``signing_key_lost`` — the catalog has a key in service this home has no file for (or, in a
  store from before keys were recorded, the key folder ``<home>/keys`` is there but empty: a key
  was made and is gone): a new key would make every vehicle pinned to the old one refuse every
  document, so none is made;
- ``signing_key_mismatch`` — this home's key is not the catalog's (two API servers on one
  catalog must sign with one key: copy the key file, do not let each home make its own).

A key is created only for a store that never had one (no key recorded in the catalog, no key
folder left behind), and recorded at once, so the next server on the same catalog must use it. During a rotation's
overlap the oldest key in service stays the primary (the ``signature`` every vehicle pinned to it
checks) and the newer signs beside it (``signature.also``); when the overlap ends the newer is
the primary alone.

May import: services.signing, storage (through the store given), the standard library.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

from services.signing import SigningKeys, key_id, load_or_create_key, public_key_pem
from storage.errors import StoreError

class KeyCustodyError(StoreError):
    """A store that may not sign: a lost key or another home's key (the message starts with the code)."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code


def signing_key_path(settings, home: Path) -> Path:
    """The configured key file: ``signing_key_file``, default ``<home>/keys/signing.pem``."""
    return Path(settings.signing_key_file).expanduser() if settings.signing_key_file else home / "keys" / "signing.pem"


def key_files(primary_path: Path) -> dict:
    """The private keys this home holds, by key id: ``primary_path`` and ``signing-*.pem`` beside it."""
    found = {}
    for path in [primary_path, *sorted(primary_path.parent.glob("signing-*.pem"))]:
        if path.is_file():
            key = load_or_create_key(path)  # exists: loaded, never created
            found.setdefault(key_id(key), key)
    return found


def _emptied_key_folder(settings, home: Path) -> bool:
    """The default layout's ``<home>/keys`` exists (a key was made there) but holds no key."""
    return not settings.signing_key_file and (Path(home) / "keys").is_dir()


def load_signing_keys(store, settings, *, now: _dt.datetime | None = None) -> SigningKeys:
    """The keys this home signs with for ``store`` (module docstring), or :class:`KeyCustodyError`."""
    path = signing_key_path(settings, store.home)
    held = key_files(path)
    recorded = store.signing_keys.in_service(now)
    if not recorded:
        if not held:
            if store.signing_keys.recorded() or _emptied_key_folder(settings, store.home):
                raise KeyCustodyError("signing_key_lost", f"the store at {store.home} had a signing key and it is gone "
                                      f"from {path} (its key id was never recorded: the store predates magcal "
                                      "recording keys); restore the key file from a backup — a new key would make "
                                      "every vehicle pinned to the old one refuse every document")
            held = {None: load_or_create_key(path)}  # a store that never had a key: its first
        first = next(iter(held.values()))
        recorded = store.signing_keys.record_first(key_id(first), public_key_pem(first))
    missing = [r["key_id"] for r in recorded if r["key_id"] not in {key_id(k) for k in held.values()}]
    if missing:
        ours = ", ".join(sorted(key_id(k) for k in held.values())) or "none"
        code = "signing_key_mismatch" if held and len(missing) == len(recorded) else "signing_key_lost"
        raise KeyCustodyError(code, f"the catalog's signing key {', '.join(missing)} is not in {path.parent} "
                              f"(this home holds: {ours}); copy that key's file here from the server that has it "
                              "— a new key would make every vehicle pinned to it refuse every document")
    by_id = {key_id(k): k for k in held.values()}
    ordered = [by_id[r["key_id"]] for r in recorded]
    return SigningKeys(ordered[0], tuple(ordered[1:]))


def rotate(store, settings, overlap_h: float) -> tuple[str, list[dict]]:
    """Make a new key beside the configured one (``signing-<id>.pem``, mode 0600), put it in
    service and keep the current keys signing beside it for ``overlap_h`` [h]; returns the new
    key id and the keys in service."""
    if not overlap_h >= 0:
        raise KeyCustodyError("usage", f"overlap_h must be >= 0, got {overlap_h}")
    load_signing_keys(store, settings)  # refuses a lost or mismatched key first
    path = signing_key_path(settings, store.home)
    tmp = path.with_name("signing-new.pem.tmp")
    tmp.unlink(missing_ok=True)
    key = load_or_create_key(tmp)
    new_id = key_id(key)
    final = path.with_name(f"signing-{new_id}.pem")
    tmp.rename(final)
    return new_id, store.signing_keys.rotate(new_id, public_key_pem(key), overlap_h * 3600.0)


def check_keys(home, in_service: list[dict], settings) -> list[tuple[str, str, str]]:
    """``store check``'s findings about the keys of the store at ``home`` with the catalog's keys
    ``in_service``: (code, path, detail) for each key in service without its file, or for a store
    whose key folder is left empty (a key made and lost before keys were recorded)."""
    path = signing_key_path(settings, Path(home))
    try:
        held = {key_id(k) for k in key_files(path).values()} if path.parent.exists() else set()
    except ValueError as e:
        return [("signing_key_unreadable", str(path), str(e))]
    if not in_service:
        return [("signing_key_lost", str(path), "the key folder is there but holds no signing key (none recorded "
                 "in the catalog): serving and signing are refused; restore it from a backup")] \
            if not held and _emptied_key_folder(settings, Path(home)) else []
    return [("signing_key_lost", str(path.parent), f"signing key {r['key_id']} is in service (catalog) but no key "
             "file in this home holds it: serving and signing are refused; restore it from a backup")
            for r in in_service if r["key_id"] not in held]


__all__ = ["KeyCustodyError", "check_keys", "key_files", "load_signing_keys", "rotate",
           "signing_key_path"]
