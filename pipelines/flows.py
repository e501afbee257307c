"""Every Prefect flow of magcal, each over its own service (fleet/), nothing of the method here.

- ``calibrate(level, vehicle_id, …)`` — the one calibration flow, at every level
  (:data:`calibration.levels.LEVEL_TABLE`: spin, backstep, swing) and for every caller: the CLI,
  the API's "start a calibration" on the served deployment, the automatic processing after each
  log, ``magcal up``'s worker. It opens the store once and runs the run service
  (:class:`fleet.calibration_run.CalibrationRun`) with each of its stages as a task
  (:func:`pipelines.tasks.as_task`).
- ``process_trial(trial_id)`` — what a newly ingested trial calls for
  (:func:`fleet.trial_processing.next_action`), carried out: ``calibrate`` or ``drift_check``.
- ``drift_check(vehicle_id, trial_id)`` — :class:`fleet.drift_check.DriftCheck` as one task.
- ``ingest_trial`` and ``inbox_ingest`` — the storage ingest; the inbox's returns a refused
  file as an outcome (:func:`fleet.inbox_ingest.ingest_or_refuse`).

Flow parameters are references (vehicle and trial ids, the store's home), never arrays. A served
deployment loads each flow by its entrypoint ``pipelines.flows:<name>`` (:mod:`pipelines.deploy`).

Re-running a calibration on the same inputs (trial ids and settings at one level: the *input
key*) returns the version made before and adds nothing. A refused step (the spin test too poor,
no legs found…) ends the run as rejected with the reason; a vehicle keeps getting its last
published version either way.

May import: calibration, storage, fleet, pipelines, prefect, the standard library.
"""

from __future__ import annotations

import time

from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_markdown_artifact

from calibration.names import LevelName, TrialKind
from fleet import trial_processing as processing
from fleet.calibration_run import CalibrationRequest, CalibrationRun
from fleet.drift_check import DriftCheck
from fleet.inbox_ingest import ingest_or_refuse
from fleet.messages import safe_error_text, sanitised_ingest_error
from pipelines.artifacts import artifact_key, drift_markdown, publish_run_artifacts
from pipelines.tasks import TASK_OPTIONS, as_task, home_str, open_store
from storage.errors import IngestError
from storage.formats import ingest_path as ingest_any


@flow(name="calibrate", flow_run_name="calibrate-{level}-{vehicle_id}", persist_result=False, log_prints=False)
def calibrate(level: str, vehicle_id: str, calibration_trial: str | None = None, out_and_back_trial: str | None = None,
              validation_trial: str | None = None, tolerance_nt: float | None = None, home: str | None = None,
              run_id: str | None = None) -> dict:
    """Calibrate one vehicle at ``level`` (spin, backstep or swing: what each runs is
    :data:`calibration.levels.LEVEL_TABLE`'s) and store a new coefficient version — published if
    every one of its gates passes and the champion in service is not better, a candidate if it
    is, else rejected with its reasons.

    Parameters
    ----------
    level : the calibration level
    vehicle_id : the vehicle
    calibration_trial, out_and_back_trial, validation_trial : trial ids; by default the
        vehicle's latest complete set (at level spin its newest spin test alone)
    tolerance_nt : back-stepping tolerance on the return-leg step [nT]; default MAGCAL_TOLERANCE_NT
    home : the store's folder; default MAGCAL_HOME
    run_id : a run already created for this calibration (by the API's "start a calibration",
        so that it can answer with the run's id at once); by default a new run

    Returns :meth:`fleet.calibration_run.CalibrationOutcome.to_dict`: ``{vehicle_id, run_id,
    version, status, level, reasons, document, reused, model, passes}``, ``reused`` True when the
    same inputs had been calibrated before and that version is returned.
    """
    request = CalibrationRequest(vehicle_id, LevelName(level), calibration_trial, out_and_back_trial,
                                 validation_trial, tolerance_nt, run_id)
    outcome = CalibrationRun(open_store(home), get_run_logger()).run(request, stage=as_task).to_dict()
    publish_run_artifacts(outcome)
    return outcome


@flow(name="process_trial", flow_run_name="process-{trial_id}", persist_result=False)
def process_trial(trial_id: str, home: str | None = None) -> dict:
    """What a newly ingested trial calls for (:func:`fleet.trial_processing.next_action`): a
    calibration, a drift check, or nothing yet.

    Returns ``{trial_id, vehicle_id, kind, sensor_id, action, ...}`` with action ``calibrated``
    (with ``level`` and ``calibration``), ``drift_checked`` (with ``drift``), ``already_calibrated``
    (with ``level``, ``version``, ``status``) or ``waiting`` (with the ``reason``).
    """
    store = open_store(home)
    decided = processing.next_action(store, trial_id, get_run_logger())
    out = dict(decided.described)
    if decided.action == processing.WAITING:
        return dict(out, action="waiting", reason=decided.reason)
    if decided.action == processing.DRIFT_CHECK:
        return dict(out, action="drift_checked", drift=drift_check(out["vehicle_id"], trial_id, home=str(store.home)))
    level = decided.inputs.level.name.value
    if decided.action == processing.ALREADY_CALIBRATED:
        return dict(out, action="already_calibrated", level=level, version=decided.found["version"],
                    status=decided.found["status"])
    t = decided.inputs.trials
    result = calibrate(level, decided.inputs.vehicle_id, t.get(TrialKind.CALIBRATION), t.get(TrialKind.OUT_AND_BACK),
                       t.get(TrialKind.VALIDATION), home=str(store.home))
    return dict(out, action="calibrated", level=level,
                calibration={k: result[k] for k in ("run_id", "version", "status", "reasons", "reused")})


def process_each_compass(trial_ids, home: str | None = None, process=None) -> list[dict]:
    """Process every trial one log made, in order: ``process`` (default :func:`process_trial`)
    of each. An ArduPilot log with several compasses is one trial per compass (issue 17), and
    each calibrates its own sensor's set; a failure of one does not stop the others.

    Returns one entry per trial: ``{trial_id, processing: outcome}``, or ``{trial_id,
    processing_error: text, error_type}`` for a trial whose processing raised (the text quotes a
    file only as short excerpts, :func:`fleet.messages.safe_error_text`).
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


@flow(name="drift_check", flow_run_name="drift-{vehicle_id}", persist_result=False)
def drift_check(vehicle_id: str, trial_id: str, home: str | None = None) -> dict:
    """Check the vehicle's published coefficients on a mission trial
    (:meth:`fleet.drift_check.DriftCheck.check`); store and flag the result."""
    check = as_task("drift_metrics", DriftCheck(open_store(home), get_run_logger()).check)(vehicle_id, trial_id)
    if not check.get("skipped"):
        create_markdown_artifact(key=artifact_key("drift", vehicle_id), markdown=drift_markdown(check),
                                 description=f"Drift check of {vehicle_id}")
    return check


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


@flow(name="inbox_ingest", flow_run_name="inbox-ingest-{vehicle_id}-{kind}", persist_result=False)
def inbox_ingest(path: str, vehicle_id: str, kind: str, home: str | None = None, source_name: str | None = None) -> dict:
    """Ingest one file landed in the inbox; a refusal is returned, not raised
    (:func:`fleet.inbox_ingest.ingest_or_refuse`)."""
    store = open_store(home)
    return as_task("ingest", ingest_or_refuse)(store, str(path), vehicle_id, kind, source_name, get_run_logger())


#: The flows a worker serves (:data:`pipelines.names.SERVED_FLOWS`), by their Prefect name: deployed,
#: and run by name when submitted (pipelines.submission).
SERVED = {f.name: f for f in (process_trial, calibrate, drift_check)}

__all__ = ["calibrate", "process_trial", "process_each_compass", "drift_check", "ingest_trial", "inbox_ingest",
           "ingest_path", "SERVED"]
