"""The ``?sensor=`` of the coefficient routes (issue 17): a document is for one magnetometer."""

from __future__ import annotations

import re

from services.errors import Problem

_SENSOR = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


def refuse_other_sensor(vehicle_id: str, asked: str, made_for: str) -> None:
    """422 for a malformed sensor id; 404 when the published version is another sensor's."""
    if not _SENSOR.fullmatch(asked):
        raise Problem(422, f"sensor {asked!r} is not a sensor id: use 1-64 letters, digits, '.', '_' or '-'")
    raise Problem(404, f"vehicle {vehicle_id} has no published coefficients for magnetometer {asked} (the published "
                       f"version was made for {made_for})", type_="/problems/no-published-version",
                  title="No published coefficients")
