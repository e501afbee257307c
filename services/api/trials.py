"""Trial logs: upload (raw body or multipart, streamed to disk with a size limit), list, detail."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from starlette.formparsers import MultiPartException, MultiPartParser

from services.api._common import AUTH, problems
from services.deps import Engineer, Limit, Offset, Since, Store, TrialId, Until, VehicleId
from services.errors import Problem, ProblemCode
from services.schemas import VEHICLE_ID_PATTERN, Page, TrialKind, TrialPublic, TrialUploadPublic
from storage import safe_source_name
from storage.atomic import temp_name
from storage.errors import InvalidUnitsError
from storage.formats import ingest_every_compass
from storage.sensors import trial_sensor_id
from storage.units import UNITS, parse_units
from storage.vehicles import check_new_vehicle_id

log = logging.getLogger("magcal.api")
router = APIRouter(tags=["trials"])

RAW_TYPES = {
    "text/csv": "csv",
    "application/vnd.apache.parquet": "parquet",
    "application/octet-stream": "bin",   # ArduPilot .BIN / .tlog, told by content
}
MULTIPART = "multipart/form-data"
UNITS_DESCRIPTION = ("Units of mag_x/y/z: " + ", ".join(UNITS) + " (µT is accepted for uT; counts:SENSOR names the "
                     "sensor; default counts, the sensor's own units). ArduPilot logs are in mG. Anything else is 422.")
_BINARY = {"schema": {"type": "string", "format": "binary"}}
UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "description": "The trial log as the raw body (CSV, Parquet, or an ArduPilot log as octet-stream), "
                       "or a multipart form with the file in the field `file`.",
        "content": {
            "text/csv": _BINARY,
            "application/vnd.apache.parquet": _BINARY,
            "application/octet-stream": _BINARY,
            MULTIPART: {"schema": {"type": "object", "required": ["file"],
                                   "properties": {"file": {"type": "string", "format": "binary"}}}},
        },
    }
}


class _TooLarge(Exception):
    pass


def _too_large(limit: int, length: int | None = None) -> Problem:
    """413 ``upload_too_large``: ``limit`` [bytes], ``length`` the Content-Length [bytes] when
    the request gave one (a streamed body is refused once more than ``limit`` arrived)."""
    return Problem(413, f"the upload is larger than the limit of {limit / 2**20:g} MiB (MAGCAL_MAX_UPLOAD_MB)",
                   code=ProblemCode.UPLOAD_TOO_LARGE, value=length, limit=limit)


async def _limited(request: Request, limit: int):
    total = 0
    async for chunk in request.stream():
        total += len(chunk)
        if total > limit:
            raise _TooLarge()
        yield chunk


def _upload_path(home: Path) -> Path:
    # tmp/upload-<pid>-<random>@<host>: the store's recovery keeps it while this process lives and
    # removes it after a crash (see Store._recover).
    folder = home / "tmp"
    folder.mkdir(parents=True, exist_ok=True)
    return folder / temp_name("upload")


def _ingest(store, path: Path, *, vehicle_id: str, kind: str, units: str | None, source_name: str) -> list:
    """The upload's trials: one per compass of an ArduPilot log (issue 17; the CLI's ingest does
    the same), else the one trial of a CSV or Parquet log."""

    return ingest_every_compass(store, path, vehicle_id=vehicle_id, kind=kind, units=units, source_name=source_name)


def _trigger(home: Path, trial_ids: list[str]) -> None:
    """Start the automatic processing of the upload's new trials (every compass's, issue 17)."""
    named = ", ".join(trial_ids)
    try:
        # pipelines is optional for the API (see services/app.py): without it a trial is stored, not processed
        from pipelines.automation import on_trials_ingested
    except ImportError:
        log.warning("pipelines.automation is not installed: trial(s) %s stored, no automatic processing", named)
        return
    try:
        on_trials_ingested(home, trial_ids)
    except Exception:  # the trial is stored; a failed trigger must not turn the upload into an error
        log.exception("automatic processing of trial(s) %s could not be started", named)


def _public(record) -> dict:
    return dict({k: v for k, v in record.to_dict().items() if k != "data_path"}, sensor_id=trial_sensor_id(record))


@router.post("/vehicles/{vehicle_id}/trials", response_model=TrialUploadPublic, status_code=201,
             openapi_extra=UPLOAD_BODY,
             responses={200: {"model": TrialUploadPublic,
                              "description": "The same file was already stored (created=false)"},
                        **problems(400, *AUTH, 409, 413, 415, 422)},
             summary="Upload a trial log")
async def upload_trial(request: Request, vehicle_id: VehicleId, _e: Engineer, store: Store,
                       kind: Annotated[TrialKind, Query(description="The trial's kind")],
                       units: Annotated[str | None, Query(max_length=40, description=UNITS_DESCRIPTION)] = None,
                       source_name: Annotated[str | None, Query(min_length=1, max_length=255,
                                                                description="The file's name, for messages")] = None,
                       new_vehicle: Annotated[bool, Query(description="The vehicle is new although its id is one "
                                                          "edit from a known one (AUV-022 beside AUV-02); "
                                                          "without it such an id is refused (409)")] = False):
    """Stream the log to a temporary file (refused with 413 past MAGCAL_MAX_UPLOAD_MB), check and
    store it (docs/trial-log.md), then start the automatic processing. 201 with the trial; 200 with
    ``created: false`` when the same file is already stored; a refused log is 422 with the
    ingest's message, and nothing is stored. An ArduPilot log makes one trial per compass
    (issue 17): the answer is the first compass's trial with ``trials`` listing every one, each
    with its ``sensor_id``; the automatic processing starts for every new one, each calibrating
    its own sensor's latest complete set (as ``magcal ingest --process``). A new vehicle id one edit
    from a known one is refused (409, code ``vehicle_id_near_known``) unless ``new_vehicle=true``."""
    known = [v["vehicle_id"] for v in await run_in_threadpool(store.list_vehicles)]
    check_new_vehicle_id(vehicle_id, known, new_vehicle=new_vehicle, how="new_vehicle=true")  # before the body
    if units is not None:
        try:
            units = str(parse_units(units))  # refused before the body is read
        except InvalidUnitsError as e:
            raise Problem(422, str(e), code=e.code, value=units,
                          errors=[{"field": "query.units", "message": str(e), "type": e.code}]) from None
    settings = request.app.state.settings
    limit = int(settings.max_upload_mb * 2**20)
    content_type = (request.headers.get("content-type") or "").split(";")[0].strip().lower()
    if content_type not in RAW_TYPES and content_type != MULTIPART:
        raise Problem(415, f"upload content type {content_type or '(none)'!r} is not accepted; send text/csv, "
                           "application/vnd.apache.parquet, application/octet-stream (ArduPilot logs) "
                           "or multipart/form-data with the file in the field 'file'",
                      code=ProblemCode.UNSUPPORTED_MEDIA_TYPE, value=content_type or None)
    length = request.headers.get("content-length")
    length = int(length) if length is not None and length.isdigit() else None
    if length is not None and length > limit + (64 * 1024 if content_type == MULTIPART else 0):
        raise _too_large(limit, length)
    path = _upload_path(store.home)
    name = source_name
    try:
        try:
            if content_type == MULTIPART:
                parser = MultiPartParser(request.headers, _limited(request, limit + 64 * 1024),
                                         max_files=1, max_fields=10)
                try:
                    form = await parser.parse()
                except MultiPartException as e:
                    raise Problem(400, f"malformed multipart form: {e.message}",
                                  code=ProblemCode.MALFORMED_MULTIPART) from e
                try:
                    upload = form.get("file")
                    if upload is None or isinstance(upload, str):
                        raise Problem(422, "the multipart form needs the trial log as a file in the field 'file'",
                                      code=ProblemCode.INVALID_REQUEST, errors=[{"field": "body.file", "message": "Field required", "type": "missing"}])
                    name = name or upload.filename
                    with open(path, "wb") as out:
                        await run_in_threadpool(shutil.copyfileobj, upload.file, out, 1 << 20)
                    if path.stat().st_size > limit:
                        raise _TooLarge()
                finally:
                    await form.close()
            else:
                with open(path, "wb") as out:
                    async for chunk in _limited(request, limit):
                        out.write(chunk)
        except _TooLarge:
            raise _too_large(limit, length) from None
        label = safe_source_name(name) if name else f"upload.{RAW_TYPES.get(content_type, 'bin')}"
        records = await run_in_threadpool(_ingest, store, path, vehicle_id=vehicle_id, kind=kind, units=units,
                                          source_name=label)
    finally:
        path.unlink(missing_ok=True)
    record = records[0]
    new_trials = [r.trial_id for r in records if r.created]
    if new_trials:
        await run_in_threadpool(_trigger, store.home, new_trials)
    created = any(r.created for r in records)
    body = TrialUploadPublic.model_validate(dict(_public(record), trials=[_public(r) for r in records])).model_dump(
        mode="json")
    return JSONResponse(body, status_code=201 if created else 200,
                        headers={"Location": f"/v1/trials/{record.trial_id}"})


def _list(store, vehicle_id, kind, since, until, limit, offset) -> dict:
    records, total = store.trials.list(vehicle_id=vehicle_id, kind=kind, since=since, until=until,
                                       limit=limit, offset=offset)
    return {"data": [_public(r) for r in records], "count": total}


VehicleFilter = Annotated[str | None, Query(pattern=VEHICLE_ID_PATTERN, description="Only this vehicle")]
KindFilter = Annotated[TrialKind | None, Query(description="Only this kind")]


@router.get("/trials", response_model=Page[TrialPublic], responses=problems(*AUTH, 422),
            summary="List trials")
def list_trials(_e: Engineer, store: Store, vehicle_id: VehicleFilter = None, kind: KindFilter = None,
                since: Since = None, until: Until = None, limit: Limit = 50, offset: Offset = 0):
    """Trials, newest first, filtered by vehicle, kind and start time in [since, until]."""
    return _list(store, vehicle_id, kind, since, until, limit, offset)


@router.get("/vehicles/{vehicle_id}/trials", response_model=Page[TrialPublic], responses=problems(*AUTH, 422),
            summary="List a vehicle's trials")
def list_vehicle_trials(vehicle_id: VehicleId, _e: Engineer, store: Store, kind: KindFilter = None,
                        since: Since = None, until: Until = None, limit: Limit = 50, offset: Offset = 0):
    return _list(store, vehicle_id, kind, since, until, limit, offset)


@router.get("/trials/{trial_id}", response_model=TrialPublic, responses=problems(*AUTH, 404, 422),
            summary="A trial")
def get_trial(trial_id: TrialId, _e: Engineer, store: Store):
    return _public(store.trials.get(trial_id))
