"""The ``?sensor=`` of the coefficient routes (issue 17): a document is for one magnetometer."""

from __future__ import annotations

import re

from services.cache import SensorRequired
from services.errors import Problem, ProblemCode
from storage.sensors import InvalidSensorIdError, SensorRequiredError

_SENSOR = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


def check_sensor_parameter(asked: str) -> None:
    """422 for a malformed sensor id (read from the query directly on the hot path)."""
    if not _SENSOR.fullmatch(asked):
        raise Problem(422, f"sensor {asked!r} is not a sensor id: use 1-64 letters, digits, '.', '_' or '-'",
                      code=InvalidSensorIdError.code, value=asked)


def refuse_other_sensor(vehicle_id: str, asked: str, documents) -> None:
    """404 when the vehicle has no published document for the sensor asked, naming the
    sensors it has one for."""
    try:
        served = documents.get(vehicle_id)
        others = [] if served is None else [served.sensor_id]
    except SensorRequired as e:
        others = e.sensors
    made_for = f" (the published version was made for {', '.join(others)})" if others else ""
    raise Problem(404, f"vehicle {vehicle_id} has no published coefficients for magnetometer {asked}{made_for}",
                  code=ProblemCode.NO_PUBLISHED_VERSION, value=asked, type_="/problems/no-published-version",
                  title="No published coefficients")


def refuse_several_sensors(vehicle_id: str, sensors) -> None:
    """409 when the vehicle has published documents for several magnetometers and none was named."""
    raise Problem(409, f"vehicle {vehicle_id} has published coefficients for several magnetometers "
                       f"({', '.join(sensors)}): name one with ?sensor=ID", code=SensorRequiredError.code,
                  type_="/problems/sensor-required", title="Sensor required")
