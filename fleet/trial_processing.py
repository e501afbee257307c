"""What a newly ingested trial calls for, decided without Prefect (the automatic processing).

:func:`next_action` reads the store and answers with one :class:`TrialAction`:

- a mission of a vehicle with published coefficients for its magnetometer: a drift check;
- a calibration, out_and_back or validation trial: when its magnetometer's latest complete set
  (:func:`storage.sensors.latest_set_of_trial`) was never calibrated with these settings, a
  calibration of it — by the whole method, or at the lowest level the vehicle's minimum level
  allows when the trials lack what the swing needs (:func:`fleet.level_choice.swing_missing`),
  or from the spin test alone when the vehicle has only that and its minimum level is spin;
- otherwise: waiting (with the reason), or already calibrated (with that version).

The flow ``process_trial`` (:mod:`pipelines.flows`) carries the action out: the drift-check or
the calibration flow.

May import: calibration, storage, fleet, the standard library.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from calibration.levels import level_rank
from calibration.names import LevelName, TrialKind
from fleet.level_choice import swing_missing
from fleet.run_inputs import RunInputs
from storage.errors import NotFoundError
from storage.sensors import latest_set_of_trial, trial_sensor_id
from storage.store import Store

#: The actions of :class:`TrialAction`.
DRIFT_CHECK, CALIBRATE, ALREADY_CALIBRATED, WAITING = "drift_check", "calibrate", "already_calibrated", "waiting"


@dataclass(frozen=True)
class TrialAction:
    """What a trial calls for: ``action`` (one of the module's four), the trial as ``described``
    (``{trial_id, vehicle_id, kind, sensor_id}``), the calibration's ``inputs`` (calibrate,
    already calibrated), the version found (already calibrated) or why it waits."""

    action: str
    described: dict
    inputs: RunInputs | None = None
    found: dict | None = None
    reason: str | None = None


def next_action(store: Store, trial_id: str, log: logging.Logger | logging.LoggerAdapter | None = None) -> TrialAction:
    """The :class:`TrialAction` a newly ingested trial calls for (see the module's notes)."""
    log = log or logging.getLogger("magcal.processing")
    record = store.trials.get(trial_id)
    described = {"trial_id": trial_id, "vehicle_id": record.vehicle_id, "kind": record.kind,
                 "sensor_id": trial_sensor_id(record)}
    vehicle_id = record.vehicle_id
    if record.kind == TrialKind.MISSION:
        if store.versions.published_for_log(vehicle_id, trial_sensor_id(record)) is None:
            log.info("mission %s: %s has no published coefficients yet; no drift check", trial_id, vehicle_id)
            return TrialAction(WAITING, described, reason="no published coefficients to check")
        return TrialAction(DRIFT_CHECK, described)
    try:
        latest = latest_set_of_trial(store, record)  # this trial's sensor's set (issue 17)
        inputs = RunInputs.resolve(store, vehicle_id, LevelName.SWING, latest)  # refuses units that do not fit
    except NotFoundError as e:
        if record.kind == TrialKind.CALIBRATION and min_level(store, vehicle_id) == LevelName.SPIN:
            inputs = RunInputs.resolve(store, vehicle_id, LevelName.SPIN, {TrialKind.CALIBRATION: trial_id})
            return _calibrate_unless_done(store, described, inputs, log)  # issue 17: the minimum level
        log.info("%s", e)
        return TrialAction(WAITING, described, reason=str(e))
    level = level_below_swing(store, vehicle_id, inputs.trials, log)
    if level is not None:  # issue 17: the swing cannot be done, and the vehicle's minimum level allows less
        inputs = RunInputs.resolve(store, vehicle_id, level, inputs.trials)
    return _calibrate_unless_done(store, described, inputs, log)


def _calibrate_unless_done(store: Store, described: dict, inputs: RunInputs, log) -> TrialAction:
    found = store.versions.find_by_input_key(inputs.vehicle_id, inputs.key)
    if found is None:
        return TrialAction(CALIBRATE, described, inputs)
    log.info("%s: its latest trial set was calibrated before (version %s, %s)", inputs.vehicle_id, found["version"],
             found["status"])
    return TrialAction(ALREADY_CALIBRATED, described, inputs, found)


def min_level(store: Store, vehicle_id: str) -> LevelName:
    """The lowest level the automatic processing calibrates the vehicle at (``magcal min-level``)."""
    return LevelName(store.versions.min_level(vehicle_id)["min_level"])


def level_below_swing(store: Store, vehicle_id: str, trials: dict, log) -> LevelName | None:
    """``backstep`` when the trials lack what the whole method needs
    (:func:`fleet.level_choice.swing_missing`) and the vehicle's minimum level is at most
    backstep; else None (the whole method runs, as by default, and its gates decide)."""
    if level_rank(min_level(store, vehicle_id)) > level_rank(LevelName.BACKSTEP):
        return None
    missing = swing_missing(store, vehicle_id, trials)
    if missing is None:
        return None
    log.info("%s cannot be calibrated by the whole method (%s); its minimum level allows backstep", vehicle_id,
             missing)
    return LevelName.BACKSTEP


__all__ = ["TrialAction", "next_action", "min_level", "level_below_swing", "DRIFT_CHECK", "CALIBRATE",
           "ALREADY_CALIBRATED", "WAITING"]
