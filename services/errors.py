"""One error model for every endpoint: RFC 9457 problem details (``application/problem+json``).

Every error answer has ``type`` (a URI naming the kind of problem, relative to the API),
``title`` (the same for every occurrence of that type), ``status``, ``detail`` (this
occurrence, in words a user can act on) and ``instance`` (the request path). Validation
errors add ``errors``: one ``{"field", "message", "type"}`` per problem, ``field`` being the
location joined with dots (``query.limit``, ``body.reason``). 401 answers carry
``WWW-Authenticate: Bearer``. A 500 logs the traceback server-side and answers a generic
problem; no answer carries a stack trace or a path of the server's file system.

May import: storage.errors, fastapi/starlette, the standard library.
"""

from __future__ import annotations

import logging
import re

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from storage.errors import (ConflictError, IngestError, InvalidDocumentError, InvalidIdentifierError,
                            InvalidUnitsError, NotFoundError, StoreError)

log = logging.getLogger("magcal.api")

PROBLEM_JSON = "application/problem+json"
TYPE_BASE = "/problems/"

TITLES = {
    400: "Bad request", 401: "Unauthorized", 403: "Forbidden", 404: "Not found", 405: "Method not allowed",
    406: "Not acceptable", 409: "Conflict", 411: "Length required", 413: "Content too large",
    415: "Unsupported media type", 422: "Unprocessable content", 429: "Too many requests",
    500: "Internal server error", 503: "Service unavailable",
}
SLUGS = {
    400: "bad-request", 401: "unauthorized", 403: "forbidden", 404: "not-found", 405: "method-not-allowed",
    406: "not-acceptable", 409: "conflict", 411: "length-required", 413: "content-too-large",
    415: "unsupported-media-type", 422: "unprocessable", 429: "too-many-requests",
    500: "internal-error", 503: "unavailable",
}


class Problem(Exception):
    """Raise from a handler or a dependency to answer a problem-details error."""

    def __init__(self, status: int, detail: str, *, type_: str | None = None, title: str | None = None,
                 headers: dict | None = None, **extra):
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.type = type_
        self.title = title
        self.headers = headers
        self.extra = extra


def unauthorized(detail: str, *, invalid: bool = False) -> Problem:
    challenge = 'Bearer realm="magcal"' + (', error="invalid_token"' if invalid else "")
    return Problem(401, detail, headers={"WWW-Authenticate": challenge})


def forbidden(detail: str) -> Problem:
    return Problem(403, detail)


def problem_response(request: Request | None, status: int, detail: str, *, type_: str | None = None,
                     title: str | None = None, headers: dict | None = None, **extra) -> JSONResponse:
    body = {
        "type": type_ or TYPE_BASE + SLUGS.get(status, str(status)),
        "title": title or TITLES.get(status, "Error"),
        "status": status,
        "detail": detail,
        "instance": request.url.path if request is not None else None,
    }
    body.update(extra)
    return JSONResponse(body, status_code=status, headers=headers, media_type=PROBLEM_JSON)


_ABS_PATH = re.compile(r"(?<![\w.:/])/(?:[\w.@+-]+/)+[\w.@+-]*")


def scrub(message: str, request: Request | None = None) -> str:
    """A store message without the server's paths (the store's home, any absolute path)."""
    home = getattr(getattr(getattr(request, "app", None), "state", None), "home", None) if request else None
    if home is not None:
        message = message.replace(str(home), "<store>")
    return _ABS_PATH.sub("<path>", message)


def _field(loc) -> str:
    return ".".join(str(p) for p in loc)


async def _problem(request: Request, exc: Problem):
    return problem_response(request, exc.status, exc.detail, type_=exc.type, title=exc.title,
                            headers=exc.headers, **exc.extra)


async def _http(request: Request, exc: StarletteHTTPException):
    if exc.status_code == 404:
        detail = f"no such resource: {request.method} {request.url.path}" if exc.detail in (None, "Not Found") \
            else str(exc.detail)
    elif exc.status_code == 405:
        detail = f"method {request.method} is not allowed on {request.url.path}"
    else:
        detail = str(exc.detail) if exc.detail else TITLES.get(exc.status_code, "Error")
    headers = dict(exc.headers or {})
    return problem_response(request, exc.status_code, detail, headers=headers or None)


async def _validation(request: Request, exc: RequestValidationError):
    errors = []
    for e in exc.errors():
        loc = e.get("loc") or ()
        errors.append({"field": _field(loc), "message": e.get("msg", "invalid"), "type": e.get("type", "")})
    fields = ", ".join(dict.fromkeys(x["field"] for x in errors)) or "the request"
    detail = f"invalid request: {fields}" + (f" — {errors[0]['message']}" if len(errors) == 1 else "")
    return problem_response(request, 422, detail, type_=TYPE_BASE + "validation", title="Invalid request",
                            errors=errors)


async def _store(request: Request, exc: StoreError):
    if isinstance(exc, NotFoundError):
        status = 404
    elif isinstance(exc, ConflictError):
        status = 409
    elif isinstance(exc, (IngestError, InvalidIdentifierError, InvalidDocumentError, InvalidUnitsError)):
        status = 422
    else:
        # Inputs are validated before they reach the store; what is left is the store itself
        # (catalog locked by another program, disk full...): the operator's problem, retry later.
        log.error("store error on %s %s: %s", request.method, request.url.path, exc)
        return problem_response(request, 503, "the store cannot answer right now; try again later",
                                headers={"Retry-After": "5"})
    extra = {"code": exc.code} if isinstance(exc, IngestError) else {}  # issue 24: a refusal's stable code
    return problem_response(request, status, scrub(str(exc), request), **extra)


async def _client_gone(request: Request, exc: ClientDisconnect):
    # The client hung up mid-request (a vehicle losing its link mid-upload): routine, one line.
    log.warning("client closed the connection during %s %s before the request was complete; nothing was stored",
                request.method, request.url.path)
    return problem_response(request, 400, "the client closed the connection before the request was complete")


async def _unhandled(request: Request, exc: Exception):
    log.exception("unhandled error on %s %s", request.method, request.url.path)
    return problem_response(request, 500, "an internal error occurred; it has been logged")


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(Problem, _problem)
    app.add_exception_handler(StarletteHTTPException, _http)
    app.add_exception_handler(RequestValidationError, _validation)
    app.add_exception_handler(StoreError, _store)
    app.add_exception_handler(ClientDisconnect, _client_gone)
    app.add_exception_handler(Exception, _unhandled)


__all__ = ["Problem", "PROBLEM_JSON", "problem_response", "unauthorized", "forbidden", "scrub",
           "install_error_handlers"]
