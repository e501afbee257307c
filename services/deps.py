"""The dependencies a handler names in its signature (``Annotated`` aliases).

- ``Store`` — the process' one :class:`storage.Store` (it holds no connection; every call opens
  a short DuckDB connection under the store's file lock, so one object serves every request).
- ``CurrentPrincipal`` — any valid bearer token (401 otherwise).
- ``Engineer`` / ``Admin`` — a token of that role (403 for the others; admin ⊇ engineer).
- ``VehicleReader`` — may read the coefficients of the ``{vehicle_id}`` in the path: that
  vehicle's own token (one limited to a magnetometer only with ``?sensor=`` that sensor), or an
  engineer/admin (403 otherwise). The ownership check lives here,
  not in the handlers.
- ``VehicleId`` and friends — validated path parameters.

All are ``async def`` so the hot path never waits for the threadpool.

May import: services.*, storage, fastapi.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Path, Query, Request

from services import auth
from services.auth import Principal
from services.cache import PublishedDocumentCache, TokenSnapshotCache
from services.schemas import RUN_ID_PATTERN, TOKEN_ID_PATTERN, TRIAL_ID_PATTERN, VEHICLE_ID_PATTERN, UtcDatetime
from storage.store import Store as _Store



async def get_store(request: Request) -> _Store:
    return request.app.state.store


async def get_documents(request: Request) -> PublishedDocumentCache:
    return request.app.state.documents


def _principal(request: Request) -> Principal:
    snapshot: TokenSnapshotCache = request.app.state.tokens
    return auth.authenticate(auth.bearer_secret(request.headers.get("authorization")), snapshot)


# Dependencies take only the request (no sub-dependencies): FastAPI's dependency solving is the
# largest cost of the hot path, so each route resolves exactly one. The bearer scheme is
# declared in the OpenAPI document by services.app.
async def get_principal(request: Request) -> Principal:
    return _principal(request)


CurrentPrincipal = Annotated[Principal, Depends(get_principal)]


async def get_engineer(request: Request) -> Principal:
    return auth.require_engineer(_principal(request))


async def get_admin(request: Request) -> Principal:
    return auth.require_admin(_principal(request))


VehicleId = Annotated[str, Path(pattern=VEHICLE_ID_PATTERN, description="Vehicle id", examples=["AUV-01"])]
TrialId = Annotated[str, Path(pattern=TRIAL_ID_PATTERN, description="Trial id")]
RunId = Annotated[str, Path(pattern=RUN_ID_PATTERN, description="Calibration run id")]
TokenId = Annotated[str, Path(pattern=TOKEN_ID_PATTERN, description="Token id")]


async def get_vehicle_reader(request: Request) -> Principal:
    # The raw path value is only compared with the token's vehicle; the route validates it. A
    # token limited to one magnetometer (issue 17) is compared with the raw ``?sensor=`` too.
    return auth.require_vehicle_reader(_principal(request), request.path_params.get("vehicle_id"),
                                       request.query_params.get("sensor"))


Store = Annotated[_Store, Depends(get_store)]
Documents = Annotated[PublishedDocumentCache, Depends(get_documents)]
Engineer = Annotated[Principal, Depends(get_engineer)]
Admin = Annotated[Principal, Depends(get_admin)]
VehicleReader = Annotated[Principal, Depends(get_vehicle_reader)]

MAX_PAGE = 500
Limit = Annotated[int, Query(ge=1, le=MAX_PAGE, description=f"Page size (1–{MAX_PAGE})")]
Offset = Annotated[int, Query(ge=0, le=10_000_000, description="Items to skip")]
Since = Annotated[UtcDatetime | None, Query(description="Only from this time on (ISO-8601; no zone means UTC)")]
Until = Annotated[UtcDatetime | None, Query(description="Only up to this time (ISO-8601; no zone means UTC)")]
