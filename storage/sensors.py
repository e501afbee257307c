"""Which magnetometer a trial comes from (issue 17): its sensor id.

A vehicle may carry several magnetometers (ArduPilot logs up to three compasses, each with a
``COMPASS_DEV_ID``); coefficients are valid for one sensor only. A trial's sensor id is kept in
its metadata (``sensor_id``): given at ingest (``--sensor ID``), or for an ArduPilot log the
chosen compass's ``COMPASS_DEV_ID`` / ``_DEV_ID2`` / ``_DEV_ID3`` (``instance-N`` when the log
has no id for it). A trial without one belongs to the vehicle's default sensor.

May import: storage.errors, the standard library.
"""

from __future__ import annotations

import re

from storage.errors import StoreError

#: The sensor of a trial ingested without a sensor id (a vehicle with one magnetometer).
DEFAULT_SENSOR = "default"

SENSOR_ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


class InvalidSensorIdError(StoreError, ValueError):
    """A sensor id that is not a safe identifier (code ``invalid_sensor_id``)."""

    code = "invalid_sensor_id"


def check_sensor_id(sensor_id) -> str:
    """Return ``sensor_id`` if it is 1-64 letters, digits, '.', '_' or '-', else raise."""
    if not isinstance(sensor_id, str) or not SENSOR_ID_PATTERN.fullmatch(sensor_id):
        raise InvalidSensorIdError(f"sensor id {sensor_id!r} is not allowed: use 1-64 letters, digits, '.', '_' "
                                   "or '-', starting with a letter or digit")
    return sensor_id


def ardupilot_sensor_id(params: dict, instance: int) -> str:
    """The sensor id of ArduPilot compass ``instance`` (0-based): its ``COMPASS_DEV_ID``
    (``COMPASS_DEV_ID2``, ``COMPASS_DEV_ID3`` for the second and third) as an integer string,
    or ``instance-N`` when the log holds no (or a zero) id for it."""
    name = "COMPASS_DEV_ID" if instance == 0 else f"COMPASS_DEV_ID{instance + 1}"
    value = (params or {}).get(name)
    try:
        number = int(value)
    except (TypeError, ValueError):
        number = 0
    return str(number) if number > 0 else f"instance-{int(instance)}"


def trial_sensor_id(record) -> str:
    """The sensor id of a catalogued trial (a TrialRecord)."""
    found = (record.metadata or {}).get("sensor_id")
    return found if isinstance(found, str) and found else DEFAULT_SENSOR


def document_sensor_id(document: dict) -> str:
    """The sensor a coefficient document was made for (the default sensor when it says none)."""
    found = (document or {}).get("sensor_id")
    return found if isinstance(found, str) and found else DEFAULT_SENSOR


class MixedSensorsError(StoreError):
    """A calibration's trials come from two different named magnetometers (code ``mixed_sensors``)."""

    code = "mixed_sensors"


def sensor_of_records(records: dict) -> str:
    """The one sensor of a calibration's trials (``{kind: TrialRecord}``).

    A trial without a sensor id (a CSV ingested without ``--sensor``) is the vehicle's default
    sensor and joins whichever one sensor the other trials name (an ArduPilot log's compass);
    trials naming two different sensors are refused with :class:`MixedSensorsError`."""
    sensors = {kind: trial_sensor_id(record) for kind, record in records.items()}
    named = {s for s in sensors.values() if s != DEFAULT_SENSOR}
    if len(named) > 1:
        raise MixedSensorsError("the trials come from different magnetometers ("
                                + ", ".join(f"{k} {s}" for k, s in sensors.items())
                                + "): a calibration is for one sensor; name trials of one sensor")
    return next(iter(named)) if named else DEFAULT_SENSOR


def sensor_of_trials(store, trials: dict) -> str:
    """:func:`sensor_of_records` of trials given by id (``{kind: trial_id}``)."""
    return sensor_of_records({kind: store.trials.get(trial_id) for kind, trial_id in trials.items()})


def same_sensor(a: str, b: str) -> bool:
    """Two sensor ids name the same magnetometer, or one of them is the unnamed default."""
    return a == b or DEFAULT_SENSOR in (a, b)


__all__ = ["DEFAULT_SENSOR", "InvalidSensorIdError", "MixedSensorsError", "check_sensor_id", "ardupilot_sensor_id",
           "trial_sensor_id", "document_sensor_id", "sensor_of_records", "sensor_of_trials", "same_sensor"]
