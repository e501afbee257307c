"""Helpers shared by the routers: documented error answers, ETag matching, the audit actor."""

from __future__ import annotations

from services.auth import Principal
from services.schemas import ProblemDetails

_DESCRIPTIONS = {
    400: "Malformed request", 401: "No, unknown or revoked bearer token", 403: "The token's role may not do this",
    404: "No such resource", 409: "Conflicts with the store's state", 413: "Upload larger than the limit",
    415: "Unsupported upload content type", 422: "Invalid request (the fields are named) or refused upload",
    500: "Internal error, or the published file is not the catalog's (code published_mismatch: not served)",
    503: "Store or a component unavailable",
}


def problems(*codes: int) -> dict:
    """``responses=`` for a route: each code answered as problem details (503 always: the store
    may be unreachable)."""
    return {code: {"model": ProblemDetails, "description": _DESCRIPTIONS.get(code, "Error")}
            for code in sorted({*codes, 503})}


AUTH = (401, 403)


def etag_matches(if_none_match: str | None, etag: str) -> bool:
    """RFC 9110 §13.1.2: ``*`` or any listed tag equal under weak comparison (``W/`` ignored)."""
    if not if_none_match:
        return False
    value = if_none_match.strip()
    if value == "*":
        return True
    bare = etag[2:] if etag.startswith("W/") else etag
    for tag in value.split(","):
        tag = tag.strip()
        if tag.startswith("W/"):
            tag = tag[2:]
        if tag == bare:
            return True
    return False


def actor_of(store, principal: Principal) -> str:
    """The audit log's actor: the token's label and id (never its secret)."""
    label = None
    try:
        for t in store.tokens.list():
            if t["token_id"] == principal.token_id:
                label = t.get("label")
                break
    except Exception:  # the label is a courtesy; the id alone identifies the actor
        label = None
    return f"{label} ({principal.token_id})" if label else principal.token_id


def page(items: list, limit: int, offset: int) -> dict:
    return {"data": items[offset:offset + limit], "count": len(items)}
