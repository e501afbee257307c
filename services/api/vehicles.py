"""Vehicles: the list, and each one's history, audit log and drift checks."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from services.api._common import AUTH, page, problems
from services.deps import Engineer, Limit, Offset, Since, Store, Until, VehicleId
from services.schemas import (AuditEntryPublic, DriftCheckPublic, HistoryEventPublic, Page, ReasonFilter,
                              VehiclePublic)

router = APIRouter(tags=["vehicles"])


@router.get("/vehicles", response_model=Page[VehiclePublic], responses=problems(*AUTH, 422),
            summary="List vehicles")
def list_vehicles(_e: Engineer, store: Store, limit: Limit = 50, offset: Offset = 0):
    return page(store.list_vehicles(), limit, offset)


@router.get("/vehicles/{vehicle_id}/history", response_model=Page[HistoryEventPublic],
            responses=problems(*AUTH, 422), summary="A vehicle's calibration history")
def history(vehicle_id: VehicleId, _e: Engineer, store: Store, since: Since = None, until: Until = None,
            limit: Limit = 500, offset: Offset = 0):
    """Time-ordered events: trials ingested, runs, versions, publish/roll-back actions, drift checks."""
    return page(store.history(vehicle_id, since=since, until=until), limit, offset)


@router.get("/vehicles/{vehicle_id}/audit", response_model=Page[AuditEntryPublic],
            responses=problems(*AUTH, 422), summary="A vehicle's publish and roll-back actions")
def audit(vehicle_id: VehicleId, _e: Engineer, store: Store, limit: Limit = 500, offset: Offset = 0):
    return page(store.versions.audit_log(vehicle_id), limit, offset)


@router.get("/vehicles/{vehicle_id}/drift-checks", response_model=Page[DriftCheckPublic],
            responses=problems(*AUTH, 422), summary="A vehicle's drift checks")
def drift_checks(vehicle_id: VehicleId, _e: Engineer, store: Store, limit: Limit = 50, offset: Offset = 0,
                 reason: Annotated[ReasonFilter | None, Query(description="Only checks with a reason of this code "
                                                                          "(e.g. drift_heading_rms)")] = None):
    checks, total = store.list_drift_checks(vehicle_id, limit=limit, offset=offset,
                                            reason=None if reason is None else str(reason))
    return {"data": checks, "count": total}
