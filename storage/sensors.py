"""Which magnetometer a trial comes from (issue 17): its sensor id.

A vehicle may carry several magnetometers (ArduPilot logs up to three compasses, each with a
``COMPASS_DEV_ID``); coefficients are valid for one sensor only. A trial's sensor id is kept in
its metadata (``sensor_id``): given at ingest (``--sensor ID``), or for an ArduPilot log the
chosen compass's ``COMPASS_DEV_ID`` / ``_DEV_ID2`` / ``_DEV_ID3`` (``instance-N`` when the log
has no id for it). A trial without one belongs to the vehicle's default sensor.

May import: storage.errors, storage.paths, the standard library.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from storage.errors import ConflictError, NotFoundError, StoreError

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
    return sensor_of_records(store.trials.records(trials))


def latest_trials_of_sensor(store, vehicle_id: str, sensor_id: str, kinds=("calibration", "out_and_back",
                                                                          "validation")) -> dict[str, str]:
    """``{kind: trial_id}``: per kind, the newest trial the magnetometer ``sensor_id`` logged,
    else the newest unnamed one (a CSV of the vehicle's one sensor); kinds with neither are left
    out (``magcal calibrate --sensor ID``)."""
    check_sensor_id(sensor_id)
    chosen = {}
    for kind in kinds:
        records, _ = store.trials.list(vehicle_id, kind=kind, limit=10_000)  # newest first
        mine = [r for r in records if trial_sensor_id(r) == sensor_id]
        unnamed = [r for r in records if trial_sensor_id(r) == DEFAULT_SENSOR]
        if mine or unnamed:
            chosen[kind] = (mine or unnamed)[0].trial_id
    return chosen


def latest_set_of_trial(store, record) -> dict[str, str]:
    """``{kind: trial_id}``: the trial set the automatic processing calibrates once ``record`` (a
    TrialRecord) has landed. A trial of a named magnetometer (one compass of an ArduPilot log)
    completes that sensor's set: its newest trial of each kind (:func:`latest_trials_of_sensor`,
    what ``magcal calibrate --sensor ID`` takes), so every compass of a log is calibrated on its
    own trials. An unnamed trial completes the vehicle's latest set
    (:meth:`storage.repositories.trials.TrialRepository.latest_set`), as before sensors.
    NotFoundError naming what is missing when the set has no spin test or no out-and-back run."""
    sensor = trial_sensor_id(record)
    if sensor == DEFAULT_SENSOR:
        return store.trials.latest_set(record.vehicle_id)
    found = latest_trials_of_sensor(store, record.vehicle_id, sensor)
    missing = [kind for kind in ("calibration", "out_and_back") if kind not in found]
    if missing:
        raise NotFoundError(f"vehicle {record.vehicle_id} has no {' and no '.join(missing)} trial logged by "
                            f"magnetometer {sensor} (nor an unnamed one); ingest one before calibrating")
    return found


def same_sensor(a: str, b: str) -> bool:
    """Two sensor ids name the same magnetometer, or one of them is the unnamed default."""
    return a == b or DEFAULT_SENSOR in (a, b)


class SensorRequiredError(ConflictError):
    """A vehicle with published versions for several magnetometers was asked for "its" document
    without saying which sensor (code ``sensor_required``)."""

    code = "sensor_required"

    def __init__(self, vehicle_id: str, sensors):
        self.vehicle_id, self.sensors = vehicle_id, sorted(sensors)
        super().__init__(f"vehicle {vehicle_id} has published coefficients for several magnetometers "
                         f"({', '.join(self.sensors)}): name one with the sensor parameter "
                         f"(?sensor=ID, --sensor ID)")


def published_file(published_dir: Path, vehicle_id: str, sensor_id: str) -> Path:
    """Where a vehicle's (checked id) published document for a sensor is: ``<id>.json`` for the
    unnamed sensor (the layout of stores made before sensors, kept), ``<id>/<sensor>.json`` for a
    named one."""
    if sensor_id == DEFAULT_SENSOR:
        return published_dir / f"{vehicle_id}.json"
    return published_dir / vehicle_id / f"{sensor_id}.json"


def published_files(published_dir: Path, vehicle_id: str) -> dict[str, Path]:
    """``{sensor_id: path}`` of a vehicle's published document files (see
    :meth:`storage.repositories.versions.VersionRepository.published_path`): ``<id>.json`` for
    the unnamed sensor, ``<id>/<sensor>.json`` for each named one (temporaries skipped)."""
    found = {}
    legacy = published_dir / f"{vehicle_id}.json"
    if legacy.exists():
        found[DEFAULT_SENSOR] = legacy
    try:
        with os.scandir(published_dir / vehicle_id) as entries:
            for entry in entries:
                stem, dot, ext = entry.name.rpartition(".")
                if dot and ext == "json" and SENSOR_ID_PATTERN.fullmatch(stem) and stem != DEFAULT_SENSOR:
                    found[stem] = Path(entry.path)
    except (FileNotFoundError, NotADirectoryError):
        pass
    return found


def vehicle_sensor(trial_sensor: str, published_sensors) -> str:
    """The sensor a calibration is for: the trials' one sensor (:func:`sensor_of_records`); an
    unnamed trial set (``default``) of a vehicle whose published versions are all for one named
    magnetometer is that magnetometer's (the vehicle's one sensor, named by its other logs)."""
    named = {s for s in published_sensors if s != DEFAULT_SENSOR}
    if trial_sensor == DEFAULT_SENSOR and DEFAULT_SENSOR not in set(published_sensors) and len(named) == 1:
        return next(iter(named))
    return trial_sensor


__all__ = ["latest_trials_of_sensor", "latest_set_of_trial", "SensorRequiredError", "published_file", "published_files", "vehicle_sensor", "DEFAULT_SENSOR", "InvalidSensorIdError", "MixedSensorsError", "check_sensor_id", "ardupilot_sensor_id",
           "trial_sensor_id", "document_sensor_id", "sensor_of_records", "sensor_of_trials", "same_sensor"]
