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

from calibration.errors import CalibrationError
from calibration.gates import failed_gate_records
from calibration.names import AXIS_ALIGNED
from pipelines.artifacts import publish_run_artifacts
from pipelines.messages import sanitised_ingest_error
from pipelines.runs import calibration_settings, input_key, run_parameters
from config.settings import get_settings
from pipelines.tasks import (TASK_OPTIONS, backstep_task, choose_model_task, coefficients_of, full_fit_task, gates_task,
                             home_str, open_store, resolve_trials_task, start_run_task, sphere_fit_task,
                             store_refusal_task, store_version_task, swing_task, trial_scope, validate_task)
from storage.errors import IngestError

#: The steps of a run with both models (MAGCAL_MODELS=both or full); with axis-aligned only,
#: ``full_fit`` is left out.
STEP_ORDER = ("sphere_fit", "backstep", "swing_fit", "validation", "gates", "full_fit", "choose_model", "coefficients")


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
    settings = calibration_settings(tolerance_nt)
    models = get_settings().models
    trials = resolve_trials_task(home, vehicle_id, calibration_trial, out_and_back_trial, validation_trial)
    key = input_key(trials, settings, models)
    started_run = start_run_task(home, vehicle_id, trials, key, run_parameters(settings, models, key), run_id)
    if "previous" in started_run:
        found = started_run["previous"]
        logger.info("these inputs were calibrated before: version %s (%s); nothing new is stored",
                    found["version"], found["status"])
        return _reused(found)
    run_id = started_run["run_id"]
    step = "sphere_fit"
    with trial_scope():
        try:
            sphere = sphere_fit_task(home, run_id, trials["calibration"], settings)
            step = "backstep"
            back = backstep_task(home, run_id, trials["out_and_back"], sphere.fit.bias, sphere.fit.scale, settings)
            step = "swing_fit"
            swing = swing_task(home, run_id, trials["out_and_back"], back.result.bias, back.result.scale, settings)
            step = "validation"
            target = trials.get("validation", trials["out_and_back"])
            paper = coefficients_of(back, swing)
            metrics = validate_task(home, run_id, target, trials["out_and_back"], paper)
            step = "gates"
            gates = gates_task(home, run_id, sphere, back, swing, metrics, "validation" in trials, settings)
            full, full_error = None, None
            if models != AXIS_ALIGNED:
                step = "full_fit"
                try:
                    full = full_fit_task(home, run_id, trials["calibration"], trials["out_and_back"], target, settings)
                except CalibrationError as e:  # the paper's model alone, with the reason recorded
                    full_error = f"{type(e).__name__}: {e}"
            step = "choose_model"
            choice = choose_model_task(home, run_id, target, trials["out_and_back"], paper, metrics, gates, full,
                                       full_error, models)
            step = "coefficients"
            outcome = store_version_task(home, run_id, vehicle_id, trials, key, sphere, back, swing, metrics, gates,
                                         full, choice)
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
        open_store(home).finish_run(run_id, "failed", metrics={"failed_step": step}, gates=[],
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
    from storage.formats import ingest_path as ingest_any

    record = ingest_any(open_store(home), path, vehicle_id=vehicle_id, kind=kind, units=units, compass=compass,
                        source_name=source_name)
    return record.to_dict()


@flow(name="ingest_trial", flow_run_name="ingest-{vehicle_id}-{kind}", persist_result=False)
def ingest_trial(path: str, vehicle_id: str, kind: str, units: str | None = None, compass: int | None = None,
                 home: str | None = None, source_name: str | None = None) -> dict:
    """Ingest one trial log into the store (SPEC §10 checks; nothing half-stored on refusal).

    Returns the trial record as a dict (``created`` False when the same file was stored before).
    """
    return ingest_task(home_str(home), str(path), vehicle_id, kind, units, compass, source_name)


__all__ = ["calibrate_vehicle", "ingest_trial", "input_key", "ingest_path", "STEP_ORDER"]
