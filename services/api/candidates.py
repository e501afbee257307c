"""Candidates and champion/challenger comparisons (issue 17): list them, reject a candidate;
and a vehicle's minimum calibration level for the automatic processing (read and set).

A candidate is published with the coefficients router's publish (``POST
/v1/vehicles/{id}/coefficients/{version}/publish``, with a reason); here it can be rejected
with a reason instead, and the comparisons that decided every automatic publication are read.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request, Response

from services.api._common import AUTH, actor_of, page, problems
from services.cache import served_document
from services.deps import Engineer, Limit, Offset, Store, VehicleId
from services.schemas import (CandidatePublic, CoefficientDocument, ComparisonPublic, MinLevelPublic, MinLevelRequest,
                              Page, RejectRequest)

router = APIRouter(tags=["coefficients"])


@router.post("/vehicles/{vehicle_id}/coefficients/{version}/reject", response_model=CoefficientDocument,
             responses=problems(400, *AUTH, 404, 409, 422), summary="Reject a candidate version")
def reject_version(request: Request, vehicle_id: VehicleId, version: Annotated[int, Path(ge=1, le=2_147_483_647)],
                   body: RejectRequest, engineer: Engineer, store: Store) -> Response:
    """Reject a candidate (a version that passed its gates but validated worse than the one in
    service); the published version stays. Audited as ``reject`` with the token and the reason."""
    document = store.versions.reject(vehicle_id, version, actor=actor_of(store, engineer), reason=body.reason)
    served = served_document(document, request.app.state.signing_key)
    return Response(served.body, media_type="application/json", headers={"ETag": served.etag})


@router.get("/candidates", response_model=Page[CandidatePublic], responses=problems(*AUTH, 422),
            summary="Candidate versions awaiting an engineer, fleet-wide")
def list_candidates(_e: Engineer, store: Store, limit: Limit = 500, offset: Offset = 0):
    """Every candidate version of every vehicle with the comparison that made it one."""
    return page(store.versions.candidates(), limit, offset)


@router.get("/vehicles/{vehicle_id}/comparisons", response_model=Page[ComparisonPublic],
            responses=problems(*AUTH, 422), summary="A vehicle's champion/challenger comparisons")
def list_comparisons(vehicle_id: VehicleId, _e: Engineer, store: Store, limit: Limit = 50, offset: Offset = 0):
    """Every comparison made before an automatic publication, oldest first: both figures per data set."""
    return page(store.versions.comparisons(vehicle_id), limit, offset)


@router.get("/vehicles/{vehicle_id}/min-level", response_model=MinLevelPublic, responses=problems(*AUTH, 422),
            summary="A vehicle's minimum calibration level for automatic processing")
def get_min_level(vehicle_id: VehicleId, _e: Engineer, store: Store):
    """``swing`` (the whole method) unless an engineer set another."""
    return store.versions.min_level(vehicle_id)


@router.put("/vehicles/{vehicle_id}/min-level", response_model=MinLevelPublic,
            responses=problems(400, *AUTH, 404, 422), summary="Set a vehicle's minimum calibration level")
def set_min_level(vehicle_id: VehicleId, body: MinLevelRequest, engineer: Engineer, store: Store):
    """``spin`` makes the automatic processing calibrate each new spin test of the vehicle from
    the spin test alone (a vehicle without GPS); ``swing`` waits for the whole method's trials."""
    return store.versions.set_min_level(vehicle_id, body.min_level, actor=actor_of(store, engineer), reason=body.reason)
