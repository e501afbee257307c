"""The fleet summary."""

from __future__ import annotations

from fastapi import APIRouter

from services.api._common import AUTH, page, problems
from services.deps import Engineer, Limit, Offset, Store
from services.schemas import FleetEntryPublic, Page

router = APIRouter(tags=["fleet"])


@router.get("/fleet", response_model=Page[FleetEntryPublic], responses=problems(*AUTH, 422),
            summary="Fleet summary")
def fleet(_e: Engineer, store: Store, limit: Limit = 500, offset: Offset = 0):
    """Per vehicle: current version and age, quality figures, the last drift check."""
    return page(store.fleet_summary(), limit, offset)
