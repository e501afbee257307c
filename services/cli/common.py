"""What the ``magcal`` commands share: finding the store and the vehicle, and who acts.

- **The store.** A command that only reads opens the store with :func:`existing_store`: no
  store at the home is a refusal (``no store at PATH (set MAGCAL_HOME or --home)``), and nothing
  is created. Only a writing command (ingest, watch, demo, serve, worker, token create) creates
  one, with :func:`writable_store`, and says so when it does.
- **The vehicle.** Every ``--vehicle`` of an existing vehicle goes through
  :func:`storage.vehicles.known_vehicle`, the one check the API makes too: an unknown id is one
  answer everywhere, :class:`storage.errors.UnknownVehicleError` (code ``unknown_vehicle``) with
  "did you mean AUV-01?" for a case difference or a near miss (difflib).
- **Preconditions of the flow commands** (:func:`services.cli.calibrate.level_preconditions`) are
  checked with the store alone, before Prefect is imported: a simple mistake answers in a second,
  in one line. Exit codes and refusals: :mod:`services.cli.exits`.

May import: storage, services.cli.exits, the standard library.
"""

from __future__ import annotations

import getpass
import socket
from pathlib import Path

from services.cli.exits import NoStoreError
from storage.errors import UnknownVehicleError
from storage.paths import check_vehicle_id
from storage.store import Store
from storage.units import check_trial_units as units_of_the_fit
from storage.vehicles import check_new_vehicle_id, known_vehicle

CATALOG_FILE = "catalog.duckdb"


# --------------------------------------------------------------------------------------------
# The store


#: Folders only a store has: a home holding one of them is a store even when its catalog is
#: missing (``Store.open`` then refuses with ``catalog_missing`` and the repair advice).
STORE_FOLDERS = ("trials", "published", "versions", "auth")


def store_exists(home: Path) -> bool:
    """True when ``home`` holds a store: its catalog file, or data folders a store writes."""
    home = Path(home)
    return (home / CATALOG_FILE).is_file() or any((home / name).is_dir() for name in STORE_FOLDERS)


def open_existing_store(home: Path):
    """The store at ``home`` for a command that reads; :class:`NoStoreError` when there is none
    (nothing is created)."""
    home = Path(home)
    if not store_exists(home):
        raise NoStoreError(f"no store at {home} (set MAGCAL_HOME or --home)")
    return Store.open(home)


def open_store_for_writing(home: Path, note=None):
    """The store at ``home``, created when missing (a writing command); ``note(text)`` is told
    when a new store is created, so a mistyped home does not go unnoticed."""
    home = Path(home)
    created = not store_exists(home)
    store = Store.open(home)
    if created and note is not None:
        note(f"created a new store at {home}")
    return store


def existing_store(args):
    """The existing store of a command that reads (``args.home_path``; no store: a one-line
    refusal, nothing created)."""
    return open_existing_store(args.home_path)


def writable_store(args, out):
    """The store of a command that writes (``args.home_path``), created (and ``out`` told) when
    missing."""
    return open_store_for_writing(args.home_path, note=out.note)


def cli_actor() -> str:
    """The audit log's actor for a command run here: ``<user>@<host> (cli)``."""
    try:
        user = getpass.getuser()
    except (KeyError, OSError):  # no passwd entry and no LOGNAME/USER (containers)
        user = "unknown"
    return f"{user}@{socket.gethostname()} (cli)"


# --------------------------------------------------------------------------------------------
# Vehicles


def vehicle_to_write(store, vehicle_id: str, *, new_vehicle: bool = False) -> str | None:
    """Check ``vehicle_id`` for a command that may add a vehicle (ingest); return None for a
    known id, else the note to tell once the write succeeded ("new vehicle …"). A new id that
    differs from a known one only in case is refused: nobody means to run AUV-01 and auv-01
    side by side; one within one edit of a known one (AUV-022 beside AUV-02) is refused unless
    ``new_vehicle`` (``--new-vehicle``: :func:`storage.vehicles.check_new_vehicle_id`)."""
    check_vehicle_id(vehicle_id)
    known = [v["vehicle_id"] for v in store.list_vehicles()]
    if vehicle_id in known:
        return None
    same = [k for k in known if k.casefold() == vehicle_id.casefold()]
    if same:
        raise UnknownVehicleError(f"no vehicle {vehicle_id} in the store at {store.home} (did you mean {same[0]}?); "
                                  "vehicle ids differ in case only by mistake: use the known id",
                                  vehicle_id=vehicle_id, suggestion=same[0])
    check_new_vehicle_id(vehicle_id, known, new_vehicle=new_vehicle, how="--new-vehicle")
    if not known:
        return f"new vehicle {vehicle_id}"
    return (f"new vehicle {vehicle_id} (the store knew {len(known)}: {', '.join(known[:8])}"
            f"{' …' if len(known) > 8 else ''})")


# --------------------------------------------------------------------------------------------
# Preconditions of the flow commands (no Prefect)


def check_trial_units(store, trials: dict[str, str]) -> str:
    """A precondition of ``ingest --process``: the trials' magnetometer units agree.

    trials : ``{kind: trial_id}``. Looks the trials up in the store and calls the one check,
    :func:`storage.units.check_trial_units` (the same the flows and the API run): a spin in
    ``counts`` with an out-and-back in ``mG`` raises its :class:`storage.errors.UnitsMismatchError`
    (one line, naming both units and trials). Returns the units the fit works in.
    """
    return units_of_the_fit({kind: store.trials.get(trial_id) for kind, trial_id in trials.items()})


__all__ = ["store_exists", "open_existing_store", "open_store_for_writing", "existing_store", "writable_store",
           "cli_actor", "known_vehicle", "vehicle_to_write",
           "check_trial_units"]
