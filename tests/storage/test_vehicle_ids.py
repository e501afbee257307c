"""Vehicle ids one edit from a known one (issue 27): a typo until the caller says the vehicle is new."""

from __future__ import annotations

import pytest

from storage.errors import InvalidIdentifierError, NotFoundError, UnknownVehicleError
from storage.store import Store
from storage.vehicles import (NearVehicleIdError, check_new_vehicle_id, known_vehicle, near_vehicle_ids,
                              suggest_vehicle, unknown_vehicle_error, within_one_edit)


@pytest.mark.parametrize("a, b, near", [
    ("AUV-02", "AUV-022", True),   # a character typed twice
    ("AUV-022", "AUV-02", True),   # one left out
    ("AUV-02", "AUV02", True),
    ("AUV-02", "AUV-O2", True),    # letter O for zero
    ("AUV-02", "AUV_02", True),
    ("AUV-B1", "AUV-C1", False),   # lettered fleets too
    ("AUV-02", "AUV-03", False),   # a fleet's next number
    ("AUV-02", "AUV-12", False),
    ("AUV-02", "AUV-02", False),   # the same id
    ("AUV-02", "AVU-02", False),   # two edits
    ("AUV-02", "AUV-123", False),
])
def test_within_one_edit(a, b, near):
    assert within_one_edit(a, b) is near
    assert within_one_edit(b, a) is near


def test_a_new_id_near_a_known_one_is_refused_unless_declared_new():
    known = ["AUV-01", "AUV-02", "GLIDER-7"]
    assert near_vehicle_ids("AUV-022", known) == ["AUV-02"]
    assert near_vehicle_ids("AUV-012", known) == ["AUV-01", "AUV-02"]
    assert near_vehicle_ids("AUV-02", known) == []  # known: nothing to ask
    with pytest.raises(NearVehicleIdError, match=r"one edit from the known AUV-02: .* with --new-vehicle") as info:
        check_new_vehicle_id("AUV-022", known, new_vehicle=False, how="--new-vehicle")
    assert info.value.code == "vehicle_id_near_known"
    check_new_vehicle_id("AUV-022", known, new_vehicle=True, how="--new-vehicle")
    check_new_vehicle_id("AUV-03", known, new_vehicle=False, how="--new-vehicle")


# ---- one answer to an unknown vehicle (issue 26 item 6; moved from tests/services/test_cli_first_day.py) ----

def test_suggestions():
    known = ["AUV-01", "AUV-02", "glider-7"]
    assert suggest_vehicle("auv-02", known) == "AUV-02"
    assert suggest_vehicle("AUV-2", known) == "AUV-02"
    assert suggest_vehicle("glidr-7", known) == "glider-7"
    assert suggest_vehicle("ZZ-9000", known) is None


def test_an_unknown_vehicle_is_one_coded_error_with_the_suggestion():
    error = unknown_vehicle_error("auv-02", ["AUV-01", "AUV-02"], "/data/fleet")
    assert isinstance(error, NotFoundError) and isinstance(error, LookupError)
    assert (error.code, error.value, error.suggestion) == ("unknown_vehicle", "auv-02", "AUV-02")
    assert str(error) == "no vehicle auv-02 in the store at /data/fleet (did you mean AUV-02?)"
    far = unknown_vehicle_error("ZZ-9000", [f"AUV-{i:02d}" for i in range(1, 11)], "/data/fleet")
    assert far.suggestion is None
    assert str(far) == ("no vehicle ZZ-9000 in the store at /data/fleet (known: AUV-01, AUV-02, AUV-03, AUV-04, "
                        "AUV-05, AUV-06, AUV-07, AUV-08 …)")


def test_known_vehicle_checks_the_id_then_the_store(tmp_path):
    store = Store.open(tmp_path / "home")
    with pytest.raises(InvalidIdentifierError):
        known_vehicle(store, "../etc")
    with pytest.raises(UnknownVehicleError) as info:
        known_vehicle(store, "AUV-01")
    assert str(info.value) == f"no vehicle AUV-01 in the store at {store.home} (the store holds no vehicle yet)"
    assert (info.value.code, info.value.value) == ("unknown_vehicle", "AUV-01")
