"""API tokens (admin only): create (the secret is shown once), list (never hashes), revoke."""

from __future__ import annotations

from fastapi import APIRouter, Response

from services.api._common import AUTH, problems
from services.deps import Admin, Limit, Offset, Store, TokenId
from services.errors import Problem, ProblemCode
from services.schemas import Page, TokenCreate, TokenCreated, TokenPublic

router = APIRouter(tags=["tokens"])


@router.post("/tokens", response_model=TokenCreated, status_code=201, responses=problems(400, *AUTH, 422),
             summary="Create a token")
def create_token(body: TokenCreate, _a: Admin, store: Store):
    if (body.role == "vehicle") != (body.vehicle_id is not None):
        raise Problem(422, "a vehicle token needs a vehicle_id, and only a vehicle token may have one",
                      code=ProblemCode.TOKEN_VEHICLE_MISMATCH, errors=[{"field": "body.vehicle_id", "message": "required for, and only for, role 'vehicle'",
                               "type": "value_error"}])
    token_id, secret = store.tokens.create(body.role, vehicle_id=body.vehicle_id, label=body.label)
    return {"token_id": token_id, "role": body.role, "vehicle_id": body.vehicle_id, "label": body.label,
            "secret": secret}


@router.get("/tokens", response_model=Page[TokenPublic], responses=problems(*AUTH, 422), summary="List tokens")
def list_tokens(_a: Admin, store: Store, limit: Limit = 50, offset: Offset = 0):
    tokens = store.tokens.list()
    return {"data": tokens[offset:offset + limit], "count": len(tokens)}


@router.delete("/tokens/{token_id}", status_code=204, response_class=Response, responses=problems(*AUTH, 404, 422),
               summary="Revoke a token")
def revoke_token(token_id: TokenId, _a: Admin, store: Store):
    """Takes effect at once on every worker (they watch the token snapshot). Idempotent."""
    store.tokens.revoke(token_id)
    return Response(status_code=204)
