"""``magcal token create | revoke | list``: API tokens; ``create`` makes one whose secret reaches
only its owner.

With ``--output FILE`` the secret is written alone — one line, mode 0600, a new file (an
existing one is never overwritten) — and not printed: ``magcal token create --role vehicle
--vehicle AUV-01 --output token`` makes exactly the file ``magcal vehicle-sync --token-file``
reads. Without it the secret is printed once on stdout (``--json``: in the object). A vehicle
token for a vehicle the store does not know needs ``--allow-unknown-vehicle``. ``--sensor ID``
limits a vehicle token to one magnetometer of its vehicle (issue 17): the API then answers it only
``/coefficients…?sensor=ID`` (403 otherwise).

May import: services.cli (common, exits, output), storage (through the store), the standard library.
"""

from __future__ import annotations

import os
from pathlib import Path

from services.cli import common
from services.cli.exits import EXIT_OK, CliError
from services.cli.output import table
from storage.errors import UnknownVehicleError


def write_secret_file(path: Path, secret: str) -> None:
    """Write ``secret`` and a newline to a new file ``path`` with mode 0600 (created so, never
    widened first); refuse an existing file."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise FileExistsError(f"{path} exists already; refusing to overwrite it (remove it or choose another "
                              "--output)") from None
    except OSError as e:
        raise OSError(f"cannot create {path}: {e.strerror}") from None
    with os.fdopen(fd, "w") as fh:
        fh.write(secret + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.chmod(path, 0o600)  # a umask cannot have narrowed 0600 further, but be explicit


def create_token(args, out) -> int:
    """Create the token asked for (see the module's docstring); exit code."""
    if args.role == "vehicle" and not args.vehicle:
        raise CliError("a vehicle token needs --vehicle ID")
    if args.role != "vehicle" and args.vehicle:
        raise CliError(f"only a vehicle token names a vehicle; drop --vehicle for a {args.role} token")
    sensor = getattr(args, "sensor", None)
    if sensor is not None and args.role != "vehicle":
        raise CliError(f"only a vehicle token may be limited to a sensor; drop --sensor for a {args.role} token")
    output = Path(args.output) if args.output else None
    if output is not None and output.exists():  # before anything is created
        raise FileExistsError(f"{output} exists already; refusing to overwrite it (remove it or choose another "
                              "--output)")
    if args.role == "vehicle" and not args.allow_unknown_vehicle:
        store = common.open_existing_store(args.home_path)
        try:
            common.known_vehicle(store, args.vehicle)
        except UnknownVehicleError as e:
            raise UnknownVehicleError(f"{e}; a token for a vehicle not in the store yet needs --allow-unknown-vehicle",
                                      vehicle_id=e.value, suggestion=e.suggestion) from None
    else:
        store = common.writable_store(args, out)
    token_id, secret = store.tokens.create(args.role, vehicle_id=args.vehicle, label=args.label, sensor_id=sensor)
    who = f"{args.role}{' ' + args.vehicle if args.vehicle else ''}{', sensor ' + sensor if sensor else ''}"
    if output is not None:
        try:
            write_secret_file(output, secret)
        except OSError:
            store.tokens.revoke(token_id)  # a secret nobody holds must not stay valid
            raise
        out.result({"token_id": token_id, "role": args.role, "vehicle_id": args.vehicle, "sensor_id": sensor,
                    "secret_file": str(output.absolute())},
                   f"token {token_id} ({who}): secret written to {output} (mode 0600)")
        return EXIT_OK
    out.result({"token_id": token_id, "secret": secret, "role": args.role, "vehicle_id": args.vehicle,
                "sensor_id": sensor},
               f"token {token_id} ({who})\n{secret}\n"
               "the secret is shown only now: keep it (or use --output FILE to write it to a file alone)")
    return EXIT_OK


def cmd_token(args, out) -> int:
    """``magcal token create | revoke ID | list``."""
    if args.token_command == "create":
        return create_token(args, out)
    store = common.existing_store(args)
    if args.token_command == "revoke":
        store.tokens.revoke(args.token_id)
        out.result({"token_id": args.token_id, "revoked": True}, f"token {args.token_id} revoked")
    else:
        tokens = store.tokens.list()
        out.result(tokens, table(tokens, ["token_id", "role", "vehicle_id", "sensor_id", "label", "created_at",
                                          "active"]))
    return EXIT_OK


__all__ = ["cmd_token", "create_token", "write_secret_file"]
