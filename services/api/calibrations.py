"""Calibration runs: list, detail (every step, back-stepping pass and gate), start one."""

from __future__ import annotations

import logging
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool

from calibration.headline import headline_from_quality
from calibration.names import LevelName
from calibration.record import RecordError, read_run_record, record_json
from services.api._common import AUTH, problems
from fleet.calibration_request import checked_calibration_trials
from fleet.errors import CalibrationRequestError
from storage.sensors import MixedSensorsError
from services.deps import Engineer, Limit, Offset, RunId, Since, Store, Until, VehicleId
from services.errors import Problem, ProblemCode, scrub
from services.schemas import (VEHICLE_ID_PATTERN, CalibrationAccepted, CalibrationCreate, Page, ReasonFilter,
                              RunDetailPublic, RunPublic, RunStatus)
from storage.redact import home_relative
from fleet.errors import TrialMismatchError
from storage.vehicles import known_vehicle

log = logging.getLogger("magcal.api")
router = APIRouter(tags=["calibrations"])

StatusFilter = Annotated[RunStatus | None, Query(description="Only runs with this status")]
ReasonQuery = Annotated[ReasonFilter | None, Query(description="Only runs with a failed gate of this code, or "
                                                               "caused by it (e.g. backstep_implausible_sz)")]


def _public(store, run: dict) -> dict:
    """A run as the API shows it: its ``error`` without the server's absolute paths (runs
    recorded before the store made them home-relative too), and its ``headline``: the
    published model's validation figures with the other model's beside them."""
    if run.get("error"):
        run = dict(run, error=home_relative(run["error"], store.home))
    headline = headline_from_quality(run.get("metrics"))
    return dict(run, headline=None if headline is None else headline.to_dict())


def _list(store, vehicle_id, status, since, until, limit, offset, reason=None) -> dict:
    runs, total = store.runs.list(vehicle_id=vehicle_id, status=status, since=since, until=until,
                                  limit=limit, offset=offset, reason=None if reason is None else str(reason))
    return {"data": [_public(store, _typed_summary(r)) for r in runs], "count": total}


def _typed_summary(run: dict) -> dict:
    """A listed run with its inputs, parameters and metrics read as the typed record reads them
    (:func:`calibration.record.read_run_record`: a run of an earlier schema version upgraded by its
    numbered upgrades, never by fallbacks); a run this server cannot read is a 500 naming it."""
    try:
        typed = record_json(read_run_record(run))
    except RecordError as e:
        raise Problem(500, f"calibration run {run.get('run_id')} has a record this server cannot read: {e}",
                      code=e.code) from None
    return dict(run, **{k: typed.get(k) for k in ("inputs", "parameters", "metrics")})


@router.get("/calibrations", response_model=Page[RunPublic], responses=problems(*AUTH, 422),
            summary="List calibration runs")
def list_runs(_e: Engineer, store: Store,
              vehicle_id: Annotated[str | None, Query(pattern=VEHICLE_ID_PATTERN)] = None,
              status: StatusFilter = None, since: Since = None, until: Until = None,
              limit: Limit = 50, offset: Offset = 0, reason: ReasonQuery = None):
    """Runs, newest first, created in [since, until]."""
    return _list(store, vehicle_id, status, since, until, limit, offset, reason)


@router.get("/vehicles/{vehicle_id}/calibrations", response_model=Page[RunPublic],
            responses=problems(*AUTH, 422), summary="List a vehicle's calibration runs")
def list_vehicle_runs(vehicle_id: VehicleId, _e: Engineer, store: Store, status: StatusFilter = None,
                      since: Since = None, until: Until = None, limit: Limit = 50, offset: Offset = 0,
                      reason: ReasonQuery = None):
    return _list(store, vehicle_id, status, since, until, limit, offset, reason)


@router.get("/calibrations/{run_id}", response_model=RunDetailPublic, responses=problems(*AUTH, 404, 422),
            summary="A calibration run in full")
def get_run(run_id: RunId, _e: Engineer, store: Store):
    """The run with its steps, every back-stepping pass and every gate (the typed run record;
    a record of an earlier schema version is served upgraded to the current one)."""
    try:
        record = store.runs.get_record(run_id)
    except RecordError as e:
        raise Problem(500, f"calibration run {run_id} has a record this server cannot read: {e}",
                      code=e.code) from None
    return _public(store, record_json(record))


@router.post("/vehicles/{vehicle_id}/calibrations", response_model=CalibrationAccepted, status_code=202,
             responses=problems(400, *AUTH, 404, 409, 422, 503), summary="Start a calibration")
async def start_calibration(request: Request, vehicle_id: VehicleId, _e: Engineer, store: Store,
                            body: CalibrationCreate | None = None):
    """Start calibrating the vehicle on the given trials (default: its newest of each kind; of the
    magnetometer ``sensor`` when given) at ``level`` (spin, backstep or swing, the default), as
    ``magcal calibrate --sensor S --level L`` does, with the same refusals (docs/api.md, "Start a
    calibration"); answers at once with the run to follow at GET /v1/calibrations/{run_id}. The
    run is submitted to the worker that serves the store; with none, 503 (code
    ``worker_unavailable``) and no run is created (pipelines.submission says why it is not run
    in this process instead)."""
    body = body or CalibrationCreate()
    try:
        # pipelines is optional for the API (see services/app.py): without it a start answers 503
        from pipelines.automation import start_calibration as start
    except ImportError as e:
        log.warning("start calibration: pipelines.automation.start_calibration is not available (%s)", e)
        raise Problem(503, "starting calibrations is not available on this server (the pipelines "
                           "component is not installed)", code=ProblemCode.COMPONENT_UNAVAILABLE) from None
    await run_in_threadpool(known_vehicle, store, vehicle_id)  # 404 unknown_vehicle, as the CLI's calibrate
    for kind, trial_id in (body.trials or {}).items():
        if body.level == LevelName.SPIN and kind != "calibration":
            continue  # refused below: the spin level uses the spin test alone
        record = await run_in_threadpool(store.trials.get, trial_id)
        if record.vehicle_id != vehicle_id or record.kind != kind:
            raise Problem(422, f"trial {trial_id} is a {record.kind} trial of vehicle {record.vehicle_id}, "
                               f"not a {kind} trial of {vehicle_id}", code=TrialMismatchError.code, value=trial_id,
                          errors=[{"field": f"body.trials.{kind}", "message": "trial does not match",
                                   "type": "value_error"}])
    trials = await run_in_threadpool(_checked_trials, store, vehicle_id, body)
    try:
        run_id = await run_in_threadpool(start, store.home, vehicle_id, trials, body.tolerance_nT, body.level)
    except ConnectionError as e:  # no worker serves the store (pipelines.submission.WorkerUnavailableError): nothing started
        code = getattr(e, "code", "worker_unavailable")
        raise Problem(503, scrub(str(e), request), type_=f"/problems/{code.replace('_', '-')}", code=code) from None
    return {"vehicle_id": vehicle_id, "run_id": str(run_id), "status": "accepted", "level": body.level}


def _checked_trials(store, vehicle_id: str, body: CalibrationCreate) -> dict:
    """The trials the calibration uses (:func:`fleet.calibration_request.checked_calibration_trials`,
    the CLI's checks): a refusal is its status with its stable code (``type`` /problems/<code>)."""
    try:
        return checked_calibration_trials(store, vehicle_id, body.level, body.sensor, body.trials)
    except CalibrationRequestError as e:
        raise Problem(e.status, str(e), type_=f"/problems/{e.code.replace('_', '-')}", code=e.code) from None
    except MixedSensorsError as e:  # trials of two magnetometers: the request's, not the store's, fault
        raise Problem(409, str(e), type_="/problems/mixed-sensors", code=e.code) from None
