"""Vehicle ids one edit from a known one (issue 27): a typo until the caller says the vehicle is new."""

from __future__ import annotations

import pytest

from storage.vehicles import NearVehicleIdError, check_new_vehicle_id, near_vehicle_ids, within_one_edit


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
