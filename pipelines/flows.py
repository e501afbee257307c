"""The flows: calibrate a vehicle end to end, ingest a trial log.

``calibrate_vehicle`` orchestrates the tasks of :mod:`pipelines.tasks` — sphere fit → back-
stepping → swing fit → validation → gates → a new coefficient version — and records the run in
the store; ``ingest_trial`` wraps the storage ingest. Flow parameters are references (vehicle
and trial ids, the store's home), never arrays.

Re-running on the same inputs (trial ids and settings: the *input key*) returns the version made
before and adds nothing. A refused step (the spin test too poor, no legs found…) ends the run
as rejected with the reason; a vehicle keeps getting its last published version either way.

May import: calibration, storage, pipelines, prefect, the standard library.
"""

from __future__ import annotations

import time

from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)

from prefect import flow, get_run_logger, task
from prefect.utilities.annotations import quote

from calibration.errors import CalibrationError
from calibration.gates import failed_gate_records
from calibration.method import STEPS, method_steps
from pipelines.artifacts import publish_run_artifacts
from pipelines.messages import sanitised_ingest_error
from pipelines.runs import input_key
from pipelines.tasks import (TASK_OPTIONS, home_str, load_trials_task, open_store, resolve_trials_task, run_step_task,
                             start_run_task, store_refusal_task, store_version_task)
from storage.errors import IngestError
from storage.formats import ingest_path as ingest_any

#: The steps a run records with both models (MAGCAL_MODELS=both or full): the method's
#: (:data:`calibration.method.STEPS`), then the version stored; with axis-aligned only,
#: ``full_fit`` is left out.
STEP_ORDER = tuple(step.name for step in STEPS) + ("coefficients",)


def _reused(found: dict) -> dict:
    reasons = failed_gate_records((found.get("quality") or {}).get("gates"))
    return {"vehicle_id": found["vehicle_id"], "run_id": found.get("run_id"), "version": found["version"],
            "status": found["status"], "reasons": reasons, "document": found, "reused": True}


@flow(name="calibrate_vehicle", flow_run_name="calibrate-{vehicle_id}", persist_result=False, log_prints=False)
def calibrate_vehicle(vehicle_id: str, calibration_trial: str | None = None, out_and_back_trial: str | None = None,
                      validation_trial: str | None = None, tolerance_nt: float | None = None,
                      home: str | None = None, run_id: str | None = None) -> dict:
    """Calibrate one vehicle: sphere fit → back-stepping → swing fit → validation → gates, then
    the full model (issue 8; MAGCAL_MODELS) and the choice between them → a new coefficient
    version of the chosen model (published if every one of its gates passes, else rejected with
    its reasons). A full fit the data cannot support leaves the paper's model alone.

    Parameters
    ----------
    vehicle_id : the vehicle
    calibration_trial, out_and_back_trial, validation_trial : trial ids; by default the
        vehicle's latest complete set (a validation trial only if it has one)
    tolerance_nt : back-stepping tolerance on the return-leg step [nT]; default MAGCAL_TOLERANCE_NT
    home : the store's folder; default MAGCAL_HOME
    run_id : a run already created for this calibration (by the API's "start a calibration",
        so that it can answer with the run's id at once); by default a new run

    Returns ``{vehicle_id, run_id, version, status, reasons, document, reused}``: ``status`` is
    the version's ('published' or 'rejected'), ``reused`` True when the same inputs had been
    calibrated before and that version is returned.
    """
    logger = get_run_logger()
    home = home_str(home)
    started = time.perf_counter()
    inputs = resolve_trials_task(home, vehicle_id, calibration_trial, out_and_back_trial, validation_trial,
                                 tolerance_nt)
    trials, key = inputs.trials, inputs.key
    started_run = start_run_task(home, vehicle_id, trials, key, inputs.parameters(), run_id)
    if "previous" in started_run:
        found = started_run["previous"]
        logger.info("these inputs were calibrated before: version %s (%s); nothing new is stored",
                    found["version"], found["status"])
        return _reused(found)
    run_id = started_run["run_id"]
    step = "load_trials"
    try:
        state = load_trials_task(home, trials)
        settings = inputs.method_settings()
        # quote(): Prefect hands the value over as it is instead of walking it for futures (the
        # state holds the trials and every step's result: walking it took ~50 ms a task).
        for method_step in method_steps(settings):  # each step one recording task, the state its result
            step = method_step.name
            state = run_step_task.with_options(name=step)(home, run_id, quote(method_step), quote(state), quote(settings))
        step = "coefficients"
        outcome = store_version_task(home, run_id, vehicle_id, trials, key, quote(state))
    except CalibrationError as e:
        outcome = store_refusal_task(home, run_id, vehicle_id, trials, key, step, str(e), e.reason(step))
    except BaseException as e:
        _fail_run(home, run_id, step, e)
        raise
    publish_run_artifacts(home, outcome)
    logger.info("calibrate_vehicle %s: version %s %s in %.2f s", vehicle_id, outcome["version"], outcome["status"],
                time.perf_counter() - started)
    return outcome


def _fail_run(home: str, run_id: str, step: str, error: BaseException) -> None:
    """An unexpected error (not the data's fault): the run is 'failed', nothing is stored."""
    try:
        open_store(home).runs.finish(run_id, "failed", metrics={"failed_step": step}, gates=[],
                                    error=f"{step}: {type(error).__name__}: {error}")
    except Exception:  # the original error matters more than the bookkeeping
        pass


@task(name="ingest", **TASK_OPTIONS)
def ingest_task(home: str, path: str, vehicle_id: str, kind: str, units: str | None = None,
                compass: int | None = None, source_name: str | None = None) -> dict:
    """Check and store one trial log; returns the TrialRecord as a dict."""
    logger = get_run_logger()
    t0 = time.perf_counter()
    try:
        record = ingest_path(home, path, vehicle_id=vehicle_id, kind=kind, units=units, compass=compass,
                             source_name=source_name)
    except IngestError as e:  # Prefect logs and stores the error: what it quotes of the file, as excerpts
        raise sanitised_ingest_error(e) from None
    logger.info("ingest: %s → trial %s (%d rows, %s) in %.2f s", source_name or path, record["trial_id"],
                record["n_rows"], "new" if record["created"] else "already stored", time.perf_counter() - t0)
    return record


def ingest_path(home, path, *, vehicle_id: str, kind: str, units: str | None = None, compass: int | None = None,
                source_name: str | None = None) -> dict:
    """The storage ingest (no Prefect): CSV, Parquet and ArduPilot logs through
    ``storage.formats.ingest_path``. Returns the TrialRecord as a dict."""

    record = ingest_any(open_store(home), path, vehicle_id=vehicle_id, kind=kind, units=units, compass=compass,
                        source_name=source_name)
    return record.to_dict()


@flow(name="ingest_trial", flow_run_name="ingest-{vehicle_id}-{kind}", persist_result=False)
def ingest_trial(path: str, vehicle_id: str, kind: str, units: str | None = None, compass: int | None = None,
                 home: str | None = None, source_name: str | None = None) -> dict:
    """Ingest one trial log into the store (docs/trial-log.md checks; nothing half-stored on refusal).

    Returns the trial record as a dict (``created`` False when the same file was stored before).
    """
    return ingest_task(home_str(home), str(path), vehicle_id, kind, units, compass, source_name)


__all__ = ["calibrate_vehicle", "ingest_trial", "input_key", "ingest_path", "STEP_ORDER"]
