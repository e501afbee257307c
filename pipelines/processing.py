"""The ``process_trial`` flow (see :mod:`pipelines.automation` for when it runs).

A module of its own, at top level, so a served deployment can load it by its entrypoint
``pipelines.processing:process_trial``. :func:`process_each_compass` processes the trials one
log made (one per compass of an ArduPilot log, issue 17), each on its own sensor's set.
May import: calibration, storage, pipelines, prefect, the standard library.
"""

from __future__ import annotations

from pipelines import _env  # noqa: F401

from prefect import flow, get_run_logger

from calibration.levels import level_rank
from calibration.names import LevelName, TrialKind
from fleet.level_choice import swing_missing
from fleet.run_inputs import RunInputs
from pipelines.drift import drift_check
from pipelines.flows import calibrate
from pipelines.messages import safe_error_text
from pipelines.tasks import home_str
from storage.errors import NotFoundError
from storage.sensors import latest_set_of_trial, trial_sensor_id
from storage.store import Store


@flow(name="process_trial", flow_run_name="process-{trial_id}", persist_result=False)
def process_trial(trial_id: str, home: str | None = None) -> dict:
    """What a newly ingested trial calls for: a calibration, a drift check, or nothing yet.

    A trial of a named magnetometer calls for a calibration of that sensor's latest complete
    set (:func:`storage.sensors.latest_set_of_trial`), an unnamed one for the vehicle's.

    Returns ``{trial_id, vehicle_id, kind, sensor_id, action, ...}`` with action ``calibrated``,
    ``drift_checked``, ``already_calibrated`` or ``waiting`` (with the reason).
    """
    logger = get_run_logger()
    home = home_str(home)
    store = Store.open(home)
    record = store.trials.get(trial_id)
    out = {"trial_id": trial_id, "vehicle_id": record.vehicle_id, "kind": record.kind,
           "sensor_id": trial_sensor_id(record)}
    if record.kind == "mission":
        if store.versions.published_for_log(record.vehicle_id, trial_sensor_id(record)) is None:
            logger.info("mission %s: %s has no published coefficients yet; no drift check", trial_id, record.vehicle_id)
            return dict(out, action="waiting", reason="no published coefficients to check")
        return dict(out, action="drift_checked", drift=drift_check(record.vehicle_id, trial_id, home=home))
    try:
        latest = latest_set_of_trial(store, record)  # this trial's sensor's set (issue 17)
        # refuses trials in units that do not fit together
        inputs = RunInputs.resolve(store, record.vehicle_id, LevelName.SWING, latest)
    except NotFoundError as e:
        if record.kind == TrialKind.CALIBRATION and _min_level(store, record.vehicle_id) == LevelName.SPIN:
            inputs = RunInputs.resolve(store, record.vehicle_id, LevelName.SPIN, {TrialKind.CALIBRATION: trial_id})
            return dict(out, **_calibrated(inputs, home))  # issue 17: the minimum level
        logger.info("%s", e)
        return dict(out, action="waiting", reason=str(e))
    level = _level_below_swing(store, record.vehicle_id, inputs.trials)
    if level is not None:  # issue 17: the swing cannot be done, and the vehicle's minimum level allows less
        inputs = RunInputs.resolve(store, record.vehicle_id, level, inputs.trials)
    found = store.versions.find_by_input_key(record.vehicle_id, inputs.key)
    if found is not None:
        logger.info("%s: its latest trial set was calibrated before (version %s, %s)", record.vehicle_id,
                    found["version"], found["status"])
        return dict(out, action="already_calibrated", level=inputs.level.name.value, version=found["version"],
                    status=found["status"])
    return dict(out, **_calibrated(inputs, home))


def _calibrated(inputs: RunInputs, home: str) -> dict:
    """Calibrate the trials of ``inputs`` at their level (the one calibration flow)."""
    t = inputs.trials
    result = calibrate(inputs.level.name.value, inputs.vehicle_id, t.get(TrialKind.CALIBRATION),
                       t.get(TrialKind.OUT_AND_BACK), t.get(TrialKind.VALIDATION), home=home)
    return dict(action="calibrated", level=inputs.level.name.value,
                calibration={k: result[k] for k in ("run_id", "version", "status", "reasons", "reused")})


def _min_level(store, vehicle_id: str) -> LevelName:
    return LevelName(store.versions.min_level(vehicle_id)["min_level"])


def process_each_compass(trial_ids, home: str | None = None, process=None) -> list[dict]:
    """Process every trial one log made, in order: ``process`` (default :func:`process_trial`)
    of each. An ArduPilot log with several compasses is one trial per compass (issue 17), and
    each calibrates its own sensor's set; a failure of one does not stop the others.

    Returns one entry per trial: ``{trial_id, processing: outcome}``, or ``{trial_id,
    processing_error: text, error_type}`` for a trial whose processing raised (the text quotes a
    file only as short excerpts, :func:`pipelines.messages.safe_error_text`).
    """
    process = process or process_trial
    outcomes = []
    for trial_id in trial_ids:
        try:
            outcomes.append({"trial_id": trial_id, "processing": process(trial_id, home=home)})
        except Exception as e:  # this compass's failure is its outcome; the next one is processed
            outcomes.append({"trial_id": trial_id, "processing_error": safe_error_text(e),
                             "error_type": type(e).__name__})
    return outcomes


def _level_below_swing(store, vehicle_id: str, trials: dict) -> LevelName | None:
    """``backstep`` when the trials lack what the whole method needs
    (:func:`fleet.level_choice.swing_missing`) and the vehicle's minimum level is at most
    backstep; else None (the whole method runs, as by default, and its gates decide)."""
    if level_rank(_min_level(store, vehicle_id)) > level_rank(LevelName.BACKSTEP):
        return None
    missing = swing_missing(store, vehicle_id, trials)
    if missing is None:
        return None
    get_run_logger().info("%s cannot be calibrated by the whole method (%s); its minimum level allows backstep",
                          vehicle_id, missing)
    return LevelName.BACKSTEP
