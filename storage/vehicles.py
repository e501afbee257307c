"""The vehicles table: the one row every other resource of a vehicle hangs on.

A vehicle exists once its first trial, run, version or drift check is stored; the
repositories (:mod:`storage.repositories`) call :func:`ensure_vehicle` inside their own
transaction rather than each other.

A new vehicle id within one edit of a known one (``AUV-022`` beside ``AUV-02``) is a typo until
the caller says otherwise (:func:`check_new_vehicle_id`, issue 27): ``magcal ingest`` and the
API's upload refuse it unless told the vehicle is new (``--new-vehicle``, ``new_vehicle=true``).

May import: storage.rows, storage.errors, the standard library.
"""

from __future__ import annotations

from storage.errors import ConflictError
from storage.rows import fetch_dicts, iso_utc, utc_now


class NearVehicleIdError(ConflictError):
    """A new vehicle id within one edit of a known one, not declared new."""

    code = "vehicle_id_near_known"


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
           "check_new_vehicle_id"]
