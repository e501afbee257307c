"""The API's routers, one per resource, assembled here under ``/v1`` (health at the root)."""

from __future__ import annotations

from fastapi import APIRouter

from services.api import calibrations, candidates, coefficients, fleet, health, keys, reports, tokens, trials, vehicles

api_router = APIRouter(prefix="/v1")
# Order matters only where paths overlap: coefficients/latest before coefficients/{version}.
for module in (coefficients, candidates, trials, calibrations, vehicles, fleet, reports, tokens, keys):
    api_router.include_router(module.router)

health_router = health.router
hot_router = coefficients.hot_router

__all__ = ["api_router", "health_router", "hot_router"]
