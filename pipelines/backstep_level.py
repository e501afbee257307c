"""The ``backstep`` level (issue 17): the method up to the back-stepping convergence, as a flow.

For vehicles that can run out and back but whose run has no GPS course to swing against (a
position from dead reckoning or USBL, no GNSS course): the sphere fit, the back-stepping
corrections until the field magnitude shows no step at the turn, then the back-stepped
coefficients validated and gated without the swing (:data:`calibration.method.BACKSTEP_LEVEL_STEPS`,
:func:`calibration.gates.evaluate_backstep_level_gates`: the heading against GPS course only on
a validation target that has one, recorded as checked or not). The version carries
``level: "backstep"`` and follows the champion/challenger rule of every other version; it
never replaces a swing-level one automatically.

May import: calibration, storage, pipelines, prefect, the standard library.
"""

from __future__ import annotations

import time

from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)

from prefect import flow, get_run_logger, task
from prefect.utilities.annotations import quote

from calibration.coefficients import AXIS_ALIGNED
from calibration.errors import CalibrationError
from calibration.method import BACKSTEP_LEVEL_STEPS, MethodSettings, MethodState, backstep_level_document
from pipelines.artifacts import publish_run_artifacts
from pipelines.flows import _fail_run
from pipelines.runs import BACKSTEP_LEVEL_MODELS, RunInputs, input_key, run_parameters
from pipelines.tasks import (TASK_OPTIONS, fitted_units, home_str, load_trials_task,
                             open_store, run_step_task, sensor_of_trials,
                             start_run_task, store_new_version, store_refusal_task)

#: The level this flow produces.
BACKSTEP_LEVEL = "backstep"


def backstep_level_inputs(store, vehicle_id: str, calibration: str | None = None, out_and_back: str | None = None,
                          validation: str | None = None, tolerance_nT: float | None = None) -> tuple[RunInputs, str]:
    """The run's inputs (:meth:`pipelines.runs.RunInputs.resolve`: the trials given, the rest the
    latest complete set, checked) and its input key, which names the level."""
    inputs = RunInputs.resolve(store, vehicle_id, calibration, out_and_back, validation, tolerance_nT)
    return inputs, input_key(inputs.trials, inputs.settings, BACKSTEP_LEVEL_MODELS)


@task(name="store_backstep_level_version", **TASK_OPTIONS)
def store_backstep_level_task(home: str, run_id: str, vehicle_id: str, trials: dict, key: str,
                              state: MethodState) -> dict:
    """A new version with ``level: "backstep"`` (published, candidate or rejected); the run is
    finished with its outcome."""
    store = open_store(home)
    document = backstep_level_document(state, vehicle_id=vehicle_id, trials=trials,
                                       raw_units=fitted_units(store, trials))
    document["sensor_id"] = sensor_of_trials(store, trials, vehicle_id)
    document["run_id"] = run_id
    stored, reasons = store_new_version(home, run_id, vehicle_id, document, state.coefficients, state.gates, trials,
                                        key, 0.0)
    get_run_logger().info("backstep-level version %s of %s stored as %s", stored["version"], vehicle_id,
                          stored["status"])
    return {"vehicle_id": vehicle_id, "run_id": run_id, "version": stored["version"], "status": stored["status"],
            "reasons": reasons, "document": stored, "reused": False, "model": AXIS_ALIGNED, "level": BACKSTEP_LEVEL,
            "passes": [p.to_dict() for p in state.backstep.result.passes]}


@flow(name="calibrate_backstep_level", flow_run_name="calibrate-backstep-{vehicle_id}", persist_result=False,
      log_prints=False)
def calibrate_backstep_level(vehicle_id: str, calibration_trial: str | None = None,
                             out_and_back_trial: str | None = None, validation_trial: str | None = None,
                             tolerance_nt: float | None = None, home: str | None = None,
                             run_id: str | None = None) -> dict:
    """Calibrate one vehicle at level ``backstep``: sphere fit → back-stepping → validation →
    gates → a version. Returns what :func:`pipelines.flows.calibrate_vehicle` returns, plus
    ``level``."""
    logger = get_run_logger()
    home = home_str(home)
    started = time.perf_counter()
    inputs, key = backstep_level_inputs(open_store(home), vehicle_id, calibration_trial, out_and_back_trial,
                                        validation_trial, tolerance_nt)
    trials = inputs.trials
    started_run = start_run_task(home, vehicle_id, trials, key,
                                 dict(run_parameters(inputs.settings, BACKSTEP_LEVEL_MODELS, key),
                                      level=BACKSTEP_LEVEL), run_id)
    if "previous" in started_run:
        found = started_run["previous"]
        return {"vehicle_id": vehicle_id, "run_id": found.get("run_id"), "version": found["version"],
                "status": found["status"], "reasons": [], "document": found, "reused": True, "level": BACKSTEP_LEVEL}
    run_id = started_run["run_id"]
    settings = MethodSettings(inputs.settings, AXIS_ALIGNED)
    step = "load_trials"
    try:
        state = load_trials_task(home, trials)
        state = MethodState(state.trials, settings)
        # quote(): Prefect hands the value over as it is instead of walking it for futures (the
        # state holds the trials and every step's result: walking it took ~50 ms a task).
        for method_step in BACKSTEP_LEVEL_STEPS:
            step = method_step.name
            state = run_step_task.with_options(name=step)(home, run_id, quote(method_step), quote(state), quote(settings))
        step = "coefficients"
        outcome = store_backstep_level_task(home, run_id, vehicle_id, trials, key, quote(state))
    except CalibrationError as e:
        outcome = store_refusal_task(home, run_id, vehicle_id, trials, key, step, str(e), e.reason(step))
        outcome["level"] = BACKSTEP_LEVEL
    except BaseException as e:
        _fail_run(home, run_id, step, e)
        raise
    publish_run_artifacts(home, outcome)
    logger.info("calibrate_backstep_level %s: version %s %s in %.2f s", vehicle_id, outcome["version"],
                outcome["status"], time.perf_counter() - started)
    return outcome


__all__ = ["calibrate_backstep_level", "backstep_level_inputs", "BACKSTEP_LEVEL", "BACKSTEP_LEVEL_MODELS"]
