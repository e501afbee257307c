"""The calibration flow, and the ingest flow.

``calibrate(level, vehicle_id, …)`` is the one calibration flow, at every level
(:data:`calibration.levels.LEVEL_TABLE`: spin, backstep, swing) and for every caller — the CLI,
the API's "start a calibration" on the served deployment, the automatic processing after each
log, ``magcal up``'s worker. It opens the store once and runs the run service
(:class:`fleet.calibration_run.CalibrationRun`) with each of its stages as a task
(:func:`pipelines.tasks.as_task`); nothing of the method is here. ``ingest_trial`` wraps the
storage ingest. Flow parameters are references (vehicle and trial ids, the store's home), never
arrays.

Re-running on the same inputs (trial ids and settings at one level: the *input key*) returns the
version made before and adds nothing. A refused step (the spin test too poor, no legs found…)
ends the run as rejected with the reason; a vehicle keeps getting its last published version
either way.

May import: calibration, storage, fleet, pipelines, prefect, the standard library.
"""

from __future__ import annotations

import time

from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)

from prefect import flow, get_run_logger, task

from calibration.names import LevelName
from fleet.calibration_run import CalibrationRequest, CalibrationRun
from pipelines.artifacts import publish_run_artifacts
from pipelines.messages import sanitised_ingest_error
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


__all__ = ["calibrate", "ingest_trial", "ingest_path"]
