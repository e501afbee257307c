"""``magcal keys public | rotate | create``: the document-signing keys (issue 25, item 3).

``public`` prints every key in service (PEM blocks; ``--json``: ``keys`` with each id), the
primary first — give them all to vehicles, whose client accepts any pinned key. It never invents
a key for a store that has signed (services.keyring refuses a lost one in one line).
``rotate`` makes a new key, puts it in service and keeps the current key signing beside it for
``--overlap-hours`` (default 168): documents carry both signatures meanwhile; re-provision the
vehicles with the new public key in that time. ``create PATH`` writes a new private key file for a
deployment (refuses an existing file).

May import: services.keyring, services.signing, services.cli (common, exits), config.settings, storage
(through the store), the standard library.
"""

from __future__ import annotations

from pathlib import Path

from config.settings import get_settings
from services import keyring
from services.cli import common
from services.cli.exits import EXIT_OK, CliError, NoStoreError
from services.signing import key_id, load_or_create_key, load_public_key_pem, public_key_pem


def cmd_keys(args, out) -> int:
    """``magcal keys public | rotate | create``; exit code."""
    if args.keys_command == "create":
        path = Path(args.path)
        if path.exists():
            raise FileExistsError(f"{path} exists already; refusing to overwrite a signing key")
        key = load_or_create_key(path)
        out.result({"path": str(path), "key_id": key_id(key)}, f"created {path} (key id {key_id(key)})")
        return EXIT_OK
    if args.keys_command == "public" and args.key_file:
        path = Path(args.key_file)
        if not path.is_file():  # a key is never invented: create one with `magcal keys create`
            raise CliError(f"no signing key file {path} (make one with `magcal keys create {path}`)")
        key = load_or_create_key(path)
        pem = public_key_pem(key)
        out.result({"key_id": key_id(key), "public_key_pem": pem, "keys": [{"key_id": key_id(key),
                                                                           "public_key_pem": pem}]}, pem.rstrip("\n"))
        return EXIT_OK
    if not common.store_exists(args.home_path):
        raise NoStoreError(f"no store at {args.home_path} (set MAGCAL_HOME or --home)")
    store = common.writable_store(args, out)
    settings = get_settings()
    if args.keys_command == "rotate":
        new_id, _ = keyring.rotate(store, settings, args.overlap_hours)
        out.status(f"new signing key {new_id}; the current key(s) sign beside it for {args.overlap_hours:g} h")
    keys = keyring.load_signing_keys(store, settings)
    every = [{"key_id": key_id(k), "public_key_pem": public_key_pem(k)} for k in keys.in_service]
    for entry in every:
        load_public_key_pem(entry["public_key_pem"])  # well-formed, as vehicles will read it
    text = "".join(e["public_key_pem"] for e in every).rstrip("\n")
    out.result({"key_id": every[0]["key_id"], "public_key_pem": every[0]["public_key_pem"], "keys": every}, text)
    return EXIT_OK


__all__ = ["cmd_keys"]
