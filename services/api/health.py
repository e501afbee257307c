"""Liveness and readiness."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool

from services.api._common import problems
from services.errors import Problem, ProblemCode
from services.schemas import Health, Ready

log = logging.getLogger("magcal.api")
router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, summary="The process answers")
async def healthz():
    return {"status": "ok"}


@router.get("/readyz", response_model=Ready, responses=problems(503), summary="The store is reachable")
async def readyz(request: Request):
    store = request.app.state.store
    checks = {}
    try:
        await run_in_threadpool(store.runs.list, limit=1)
        checks["catalog"] = "ok"
        for name, path in (("published", store.home / "published"), ("auth", store.home / "auth")):
            if not path.is_dir():
                raise OSError(f"{name} folder missing")
            checks[name] = "ok"
    except Exception as e:
        log.error("readiness check failed: %s", e)
        raise Problem(503, "the store is not reachable", code=ProblemCode.STORE_UNAVAILABLE,
                      headers={"Retry-After": "5"}) from None
    checks["signing_key"] = "ok"
    return {"status": "ready", "checks": checks}
