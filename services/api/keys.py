"""The public half of the document-signing key."""

from __future__ import annotations

from fastapi import APIRouter, Request

from services.schemas import SigningKeyPublic
from services.signing import ALG, key_id, public_key_pem

router = APIRouter(tags=["keys"])


@router.get("/keys/signing", response_model=SigningKeyPublic, summary="The public signing key")
async def signing_key(request: Request):
    """No token needed: a public key is public. Vehicles should still pin the key they are
    provisioned with (`magcal keys public`) rather than trust one fetched over the network."""
    keys = request.app.state.signing_key
    every = [{"alg": ALG, "key_id": key_id(k), "public_key_pem": public_key_pem(k)} for k in keys.in_service]
    return {**every[0], "keys": every}
