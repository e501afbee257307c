"""The vehicles table: the one row every other resource of a vehicle hangs on.

A vehicle exists once its first trial, run, version or drift check is stored; the
repositories (:mod:`storage.repositories`) call :func:`ensure_vehicle` inside their own
transaction rather than each other.

A vehicle id the store does not know is one answer everywhere (:func:`known_vehicle`, the one
check, for every command and route that names an existing vehicle):
:class:`storage.errors.UnknownVehicleError`, code ``unknown_vehicle``, "no vehicle AUV-1 in the
store at HOME (did you mean AUV-01?)" — the same id in another case or the closest by difflib.

A new vehicle id within one edit of a known one (``AUV-022`` beside ``AUV-02``) is a typo until
the caller says otherwise (:func:`check_new_vehicle_id`, issue 27): ``magcal ingest`` and the
API's upload refuse it unless told the vehicle is new (``--new-vehicle``, ``new_vehicle=true``).

May import: storage.rows, storage.errors, storage.paths, the standard library.
"""

from __future__ import annotations

import difflib

from storage.errors import ConflictError, UnknownVehicleError
from storage.paths import check_vehicle_id
from storage.rows import fetch_dicts, iso_utc, utc_now


class NearVehicleIdError(ConflictError):
    """A new vehicle id within one edit of a known one, not declared new."""

    code = "vehicle_id_near_known"


def suggest_vehicle(vehicle_id: str, known: list[str]) -> str | None:
    """The known vehicle id ``vehicle_id`` was probably meant to be: the same id in another case,
    else the closest by difflib (ratio ≥ 0.6, compared case-folded); None when nothing is close."""
    folded = {k.casefold(): k for k in known}
    if vehicle_id.casefold() in folded:
        return folded[vehicle_id.casefold()]
    close = difflib.get_close_matches(vehicle_id.casefold(), list(folded), n=1, cutoff=0.6)
    return folded[close[0]] if close else None


def unknown_vehicle_error(vehicle_id: str, known: list[str], home) -> UnknownVehicleError:
    """The one answer to an unknown vehicle id: "did you mean …?", else the known ids (the first 8)."""
    guess = suggest_vehicle(vehicle_id, known)
    hint = f"did you mean {guess}?" if guess else ("known: " + ", ".join(known[:8]) + (" …" if len(known) > 8 else "")
                                                   if known else "the store holds no vehicle yet")
    return UnknownVehicleError(f"no vehicle {vehicle_id} in the store at {home} ({hint})", vehicle_id=vehicle_id,
                               suggestion=guess)


def known_vehicle(store, vehicle_id: str) -> str:
    """``vehicle_id`` if ``store`` knows it (it has trials, runs or versions), else
    :class:`~storage.errors.UnknownVehicleError` (:func:`unknown_vehicle_error`); an id that is
    not a valid id is refused first (:class:`~storage.errors.InvalidIdentifierError`)."""
    check_vehicle_id(vehicle_id)
    known = [v["vehicle_id"] for v in store.list_vehicles()]
    if vehicle_id not in known:
        raise unknown_vehicle_error(vehicle_id, known, store.home)
    return vehicle_id


def within_one_edit(a: str, b: str) -> bool:
    """Whether ``b`` is ``a`` with one character inserted, deleted or replaced (Levenshtein
    distance 1) — except a digit replaced by a digit or a letter by a letter: AUV-03 beside
    AUV-02, AUV-C1 beside AUV-B1 are a fleet's next vehicles, not typos (AUV-022, AUV02 and
    AUV-O2 are). Equal strings are not."""
    if a == b or abs(len(a) - len(b)) > 1:
        return False
    if len(a) > len(b):
        a, b = b, a
    i = next((k for k in range(len(a)) if a[k] != b[k]), len(a))  # the first difference
    if len(a) == len(b):
        same_class = (a[i].isdigit() and b[i].isdigit()) or (a[i].isalpha() and b[i].isalpha())
        return a[i + 1:] == b[i + 1:] and not same_class
    return a[i:] == b[i + 1:]


def near_vehicle_ids(vehicle_id: str, known) -> list[str]:
    """The known ids within one edit of a new ``vehicle_id`` (none when it is known), sorted."""
    known = set(known)
    return [] if vehicle_id in known else sorted(k for k in known if within_one_edit(vehicle_id, k))


def check_new_vehicle_id(vehicle_id: str, known, *, new_vehicle: bool, how: str) -> None:
    """Refuse a new ``vehicle_id`` within one edit of a known one unless ``new_vehicle``;
    ``how`` says how the caller declares a vehicle new (``--new-vehicle``)."""
    near = near_vehicle_ids(vehicle_id, known)
    if near and not new_vehicle:
        raise NearVehicleIdError(f"no vehicle {vehicle_id} in the store, and it is one edit from the known "
                                 f"{', '.join(near)}: use that id, or say {vehicle_id} is a new vehicle with {how}")


def ensure_vehicle(con, vehicle_id: str) -> None:
    """Add the vehicle's row if it is not there yet (call inside the writer's transaction)."""
    con.execute("INSERT INTO vehicles VALUES (?, ?) ON CONFLICT DO NOTHING", [vehicle_id, utc_now()])


def vehicle_rows(con) -> list[dict]:
    """Every vehicle, ``{"vehicle_id", "created_at"}`` (ISO UTC), by id."""
    rows = fetch_dicts(con.execute("SELECT vehicle_id, created_at FROM vehicles ORDER BY vehicle_id"))
    return [{"vehicle_id": r["vehicle_id"], "created_at": iso_utc(r["created_at"])} for r in rows]


__all__ = ["ensure_vehicle", "vehicle_rows", "NearVehicleIdError", "within_one_edit", "near_vehicle_ids",
           "check_new_vehicle_id", "suggest_vehicle", "unknown_vehicle_error", "known_vehicle"]
