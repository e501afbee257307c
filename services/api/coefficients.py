"""Coefficient documents: the vehicles' hot path, given versions, publish and roll-back."""

from __future__ import annotations

import logging
from typing import Annotated

from fastapi import APIRouter, Header, Path, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from services.api._common import AUTH, actor_of, etag_matches, page, problems
from services.api._sensors import check_sensor_parameter, refuse_other_sensor, refuse_several_sensors
from services.cache import PublishedMismatch, SensorRequired, served_document
from services.deps import Engineer, Limit, Offset, Since, Store, Until, VehicleId, VehicleReader
from services.errors import Problem, ProblemCode
from services.schemas import (CoefficientDocument, Page, PublishRequest, ReasonFilter, RollbackRequest,
                              VersionPublic)
from services.signing import FRESHNESS_HEADER
from storage.sensors import document_sensor_id

log = logging.getLogger("magcal.api")

router = APIRouter(tags=["coefficients"])
# The vehicles' hot path on a router of its own, mounted first: route matching is linear.
hot_router = APIRouter(prefix="/v1", tags=["coefficients"])

CACHE_CONTROL = "private, no-cache"
_304 = {304: {"description": "Not modified: the If-None-Match tag matches the current document"}}
IF_NONE_MATCH = {"name": "If-None-Match", "in": "header", "required": False,
                 "description": "ETag(s) the vehicle holds: a match answers 304 with no body",
                 "schema": {"type": "string", "maxLength": 4096}}
_DOC_HEADERS = {"ETag": {"description": "Strong tag of the exact bytes", "schema": {"type": "string"}}}
SENSOR = {"name": "sensor", "in": "query", "required": False,
          "description": "The magnetometer asking (issue 17): that sensor's published document, 404 when it has "
                         "none; without it, a vehicle with one published sensor gets that one's and a vehicle with "
                         "several gets 409 naming them",
          "schema": {"type": "string", "pattern": "^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"}}


def _answer(served, if_none_match: str | None, freshness: str | None = None) -> Response:
    headers = {"ETag": served.etag, "Cache-Control": CACHE_CONTROL}
    if served.version is not None:
        headers["X-Coefficient-Version"] = str(served.version)
    if freshness is not None:  # issue 25: on 304 too, so a vehicle can tell a frozen server
        headers[FRESHNESS_HEADER] = freshness
    if etag_matches(if_none_match, served.etag):
        return Response(status_code=304, headers=headers)
    return Response(served.body, media_type="application/json", headers=headers)


def headers_only(response: Response) -> Response:
    """HEAD's answer from GET's: the same status and headers — the length of the body GET would
    send (RFC 9110 §9.3.2) — and no body."""
    if response.status_code != 200:
        return response
    length = response.headers["content-length"]
    return Response(status_code=200, headers={**{k: v for k, v in response.headers.items()
                                                 if k.lower() != "content-length"}, "content-length": length})


def published_answer(documents, vehicle_id: str, sensor: str | None, if_none_match: str | None) -> Response:
    """The latest-coefficients answer of a reader already authorised for ``vehicle_id`` (200
    with the signed bytes, or 304), or the :class:`Problem` that refuses it. One place for the
    route below and for :class:`services.api.hot_path.LatestCoefficientsFastPath`."""
    if sensor is not None:
        check_sensor_parameter(sensor)
    try:
        served = documents.get(vehicle_id, sensor)
    except SensorRequired as e:
        refuse_several_sensors(vehicle_id, e.sensors)
    except PublishedMismatch as e:  # issue 25: a file edited on disk is never signed
        log.error("%s", e)
        raise Problem(500, str(e), type_="/problems/published-mismatch", title="Published document not the catalog's",
                      code=e.code) from None
    if served is None and sensor is not None:
        refuse_other_sensor(vehicle_id, sensor, documents)
    if served is None:
        raise Problem(404, f"vehicle {vehicle_id} has never had a published coefficient version "
                           "(or has none published now)", code=ProblemCode.NO_PUBLISHED_VERSION,
                      type_="/problems/no-published-version", title="No published coefficients")
    return _answer(served, if_none_match, documents.freshness(served))


@hot_router.get("/vehicles/{vehicle_id}/coefficients/latest", response_model=CoefficientDocument,
            responses={**_304, **problems(*AUTH, 404, 409, 422, 500)}, summary="The published coefficients (vehicles poll this)",
            openapi_extra={"parameters": [IF_NONE_MATCH, SENSOR]})
async def latest_coefficients(request: Request, vehicle_id: VehicleId, _reader: VehicleReader) -> Response:
    """The vehicle's published coefficient document (docs/coefficient-document.md), signed, with a strong ETag; ``If-None-Match``
    with that tag (or ``*``) answers 304 with no body. Served from memory: no catalog access."""
    # ?sensor= and If-None-Match are read directly (documented via openapi_extra): parameters
    # fewer for FastAPI to solve on every poll. The polls themselves are answered before FastAPI's
    # routing by services.api.hot_path, with this same published_answer; this route answers what
    # that one leaves to it (every refusal) and describes the endpoint in the OpenAPI document.
    return published_answer(request.app.state.documents, vehicle_id, request.query_params.get("sensor"),
                            request.headers.get("if-none-match"))


@hot_router.head("/vehicles/{vehicle_id}/coefficients/latest", response_class=Response,
                 responses={200: {"description": "As GET, without the body: ETag and X-Coefficient-Version",
                                  "headers": _DOC_HEADERS},
                            **_304, **problems(*AUTH, 404, 409, 422, 500)},
                 summary="Check the published coefficients' ETag (no body)",
                 openapi_extra={"parameters": [IF_NONE_MATCH, SENSOR]})
async def latest_coefficients_head(request: Request, vehicle_id: VehicleId, _reader: VehicleReader) -> Response:
    """What GET answers, headers only: a vehicle checks its ETag cheaply (200 or 304)."""
    return headers_only(await latest_coefficients(request, vehicle_id, _reader))


@router.api_route("/vehicles/{vehicle_id}/coefficients/rollback", methods=["GET", "HEAD", "PUT", "PATCH", "DELETE"],
                  include_in_schema=False)
async def rollback_is_post_only(request: Request) -> Response:
    """``rollback`` is not a version: anything but POST is 405 (not a 422 about the version number)."""
    raise StarletteHTTPException(405, headers={"Allow": "POST"})


@router.get("/vehicles/{vehicle_id}/coefficients/{version}", response_model=CoefficientDocument,
            responses={**_304, **problems(*AUTH, 404, 422)}, summary="A given coefficient version")
async def coefficient_version(request: Request, vehicle_id: VehicleId,
                              version: Annotated[int, Path(ge=1, le=2_147_483_647)],
                              reader: VehicleReader, store: Store,
                              if_none_match: Annotated[str | None, Header(max_length=4096)] = None) -> Response:
    """One version with its current status, signed. A vehicle token gets published and
    superseded (once-published) versions of its own vehicle only; rejected ones are 404 to it."""
    document = await run_in_threadpool(store.versions.get, vehicle_id, version)
    if not reader.is_engineer and document.get("status") in ("rejected", "candidate"):
        raise Problem(404, f"vehicle {vehicle_id} has no coefficient version {version} it may apply",
                      code=ProblemCode.VERSION_NOT_SERVED, value=version)
    if reader.sensor_id is not None and document_sensor_id(document) != reader.sensor_id:  # issue 17
        raise Problem(404, f"vehicle {vehicle_id} has no coefficient version {version} for magnetometer "
                           f"{reader.sensor_id}", code=ProblemCode.VERSION_NOT_SERVED, value=version)
    served = await run_in_threadpool(served_document, document, request.app.state.signing_key)
    return _answer(served, if_none_match)


@router.get("/vehicles/{vehicle_id}/versions", response_model=Page[VersionPublic],
            responses=problems(*AUTH, 422), summary="A vehicle's coefficient versions")
def list_versions(vehicle_id: VehicleId, _e: Engineer, store: Store, since: Since = None, until: Until = None,
                  limit: Limit = 50, offset: Offset = 0,
                  reason: Annotated[ReasonFilter | None, Query(description="Only versions rejected with a "
                                                                           "reason of this code")] = None,
                  sensor: Annotated[str | None, Query(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$",
                                                      description="Only this magnetometer's versions")] = None):
    """Every version, oldest first, created in [since, until]."""
    return page(store.versions.list(vehicle_id, since=since, until=until,
                                    reason=None if reason is None else str(reason), sensor_id=sensor), limit, offset)


def _signed(request: Request, document: dict) -> Response:
    served = served_document(document, request.app.state.signing_key)
    return Response(served.body, media_type="application/json", headers={"ETag": served.etag})


@router.post("/vehicles/{vehicle_id}/coefficients/{version}/publish", response_model=CoefficientDocument,
             responses=problems(400, *AUTH, 404, 409, 422), summary="Publish a reviewed candidate or rejected version")
def publish_version(request: Request, vehicle_id: VehicleId, version: Annotated[int, Path(ge=1, le=2_147_483_647)],
                    body: PublishRequest, engineer: Engineer, store: Store) -> Response:
    """Publish a candidate or a version that failed its gates, after review; the published one becomes
    superseded. Audited with the token as actor and the reason."""
    document = store.versions.publish(vehicle_id, version, actor=actor_of(store, engineer), reason=body.reason)
    return _signed(request, document)


@router.post("/vehicles/{vehicle_id}/coefficients/rollback", response_model=CoefficientDocument,
             responses=problems(400, *AUTH, 404, 409, 422), summary="Roll back to an earlier published version")
def rollback(request: Request, vehicle_id: VehicleId, body: RollbackRequest, engineer: Engineer,
             store: Store) -> Response:
    """Make a superseded (once-published) version the published one of its magnetometer again
    (the version number says which sensor). Audited."""
    document = store.versions.rollback(vehicle_id, body.to_version, actor=actor_of(store, engineer), reason=body.reason)
    return _signed(request, document)
