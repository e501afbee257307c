"""One error model for every endpoint: RFC 9457 problem details (``application/problem+json``).

Every error answer has ``type`` (a URI naming the kind of problem, relative to the API),
``title`` (the same for every occurrence of that type), ``status``, ``detail`` (this
occurrence, in words a user can act on), ``instance`` (the request path), and the refusal's
reason as the store's and the numerics' reasons have it: ``code`` (stable, for scripts and
tests: ``unknown_vehicle``, ``token_invalid``, ``body_too_large``…), ``value`` (the value
refused) and ``limit`` (the limit it broke), each null where the refusal has none. A store
refusal's code is its exception type's (:mod:`storage.errors`); the API's own are
:class:`ProblemCode`; an answer no more specific refusal names has its status's
(``not_found``, ``method_not_allowed``). Validation errors add ``errors``: one ``{"field",
"message", "type"}`` per problem, ``field`` being the location joined with dots
(``query.limit``, ``body.reason``); with one problem, ``value`` and ``limit`` are its input and
bound (``limit=0`` → ``value`` 0, ``limit`` 1). 401 answers carry ``WWW-Authenticate: Bearer``.
A 500 logs the traceback server-side and answers a generic problem; no answer carries a stack
trace or a path of the server's file system.

May import: storage.errors, fastapi/starlette, the standard library.
"""

from __future__ import annotations

import logging
import math
import numbers
import re
from enum import StrEnum

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from storage.errors import ConflictError, NotFoundError, StoreError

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


class ProblemCode(StrEnum):
    """The API's own problem codes (a refusal of the store or of a calibration request keeps its
    exception type's ``code``: ``unknown_vehicle``, ``ingest_refused``, ``spin_test_only``…)."""

    # authentication and roles (services/auth.py)
    TOKEN_MISSING = "token_missing"
    TOKEN_INVALID = "token_invalid"
    ROLE_FORBIDDEN = "role_forbidden"
    VEHICLE_FORBIDDEN = "vehicle_forbidden"
    SENSOR_QUERY_REQUIRED = "sensor_query_required"
    SENSOR_FORBIDDEN = "sensor_forbidden"
    # the request itself
    INVALID_REQUEST = "invalid_request"
    BODY_TOO_LARGE = "body_too_large"
    UPLOAD_TOO_LARGE = "upload_too_large"
    HEADERS_TOO_LARGE = "headers_too_large"
    REQUEST_TIMEOUT = "request_timeout"
    UNSUPPORTED_MEDIA_TYPE = "unsupported_media_type"
    MALFORMED_MULTIPART = "malformed_multipart"
    CLIENT_DISCONNECTED = "client_disconnected"
    TOKEN_VEHICLE_MISMATCH = "token_vehicle_mismatch"
    # what the store holds
    NO_PUBLISHED_VERSION = "no_published_version"
    VERSION_NOT_SERVED = "version_not_served"
    FIGURE_NOT_FOUND = "figure_not_found"
    # the server
    STORE_UNAVAILABLE = "store_unavailable"
    COMPONENT_UNAVAILABLE = "component_unavailable"
    INTERNAL_ERROR = "internal_error"


def status_code_name(status: int) -> str:
    """The code of an answer no more specific refusal names: its status's (404 → ``not_found``)."""
    return SLUGS.get(status, str(status)).replace("-", "_")


class Problem(Exception):
    """Raise from a handler or a dependency to answer a problem-details error.

    ``code`` is the refusal's stable code (default: the status's, :func:`status_code_name`);
    ``value`` and ``limit`` the value refused and the limit it broke, where there are some."""

    def __init__(self, status: int, detail: str, *, code: str | None = None, value=None, limit=None,
                 type_: str | None = None, title: str | None = None, headers: dict | None = None, **extra):
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.code = str(code) if code is not None else status_code_name(status)
        self.value = value
        self.limit = limit
        self.type = type_
        self.title = title
        self.headers = headers
        self.extra = extra


def unauthorized(detail: str, *, invalid: bool = False) -> Problem:
    challenge = 'Bearer realm="magcal"' + (', error="invalid_token"' if invalid else "")
    return Problem(401, detail, code=ProblemCode.TOKEN_INVALID if invalid else ProblemCode.TOKEN_MISSING,
                   headers={"WWW-Authenticate": challenge})


def forbidden(detail: str, code: ProblemCode, value=None) -> Problem:
    return Problem(403, detail, code=code, value=value)


#: Longest text ``value`` a problem echoes [characters] (a refused 60 KiB string is not sent back whole).
MAX_VALUE_CHARS = 200


def _json_value(value, request: Request | None = None):
    """A ``value`` or ``limit`` as a problem carries it: a finite number, a (scrubbed, bounded)
    text, a boolean, or None (anything else, NaN and infinities included)."""
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, str):
        text = scrub(value, request)
        return text if len(text) <= MAX_VALUE_CHARS else text[:MAX_VALUE_CHARS] + "…"
    return None


def problem_body(status: int, detail: str, instance: str | None = None, *, code: str | None = None, value=None,
                 limit=None, type_: str | None = None, title: str | None = None, request: Request | None = None,
                 **extra) -> dict:
    """The problem document (a dict): the one place its members are put together, for the
    application's handlers and the answers written below it (:mod:`services.limits`)."""
    body = {
        "type": type_ or TYPE_BASE + SLUGS.get(status, str(status)),
        "title": title or TITLES.get(status, "Error"),
        "status": status,
        "detail": detail,
        "instance": instance,
        "code": str(code) if code is not None else status_code_name(status),
        "value": _json_value(value, request),
        "limit": _json_value(limit, request),
    }
    body.update(extra)
    return body


def problem_response(request: Request | None, status: int, detail: str, *, code: str | None = None, value=None,
                     limit=None, type_: str | None = None, title: str | None = None, headers: dict | None = None,
                     **extra) -> JSONResponse:
    body = problem_body(status, detail, request.url.path if request is not None else None, code=code, value=value,
                        limit=limit, type_=type_, title=title, request=request, **extra)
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
    return problem_response(request, exc.status, exc.detail, code=exc.code, value=exc.value, limit=exc.limit,
                            type_=exc.type, title=exc.title, headers=exc.headers, **exc.extra)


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


#: The bounds of pydantic's errors (its ``ctx``): the ``limit`` of a one-field refusal.
_NUMBER_BOUNDS = ("ge", "gt", "le", "lt")
_LENGTH_BOUNDS = ("min_length", "max_length")


def _number_or_text(text: str):
    """``text`` as the number it spells (a query parameter arrives as text), else as it is."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            continue
    return text


def _refused_value(error: dict) -> tuple:
    """(value, limit) of one validation error: its input when that is a plain value, and its
    bound when it has one (a numeric bound's input given as the number it spells)."""
    ctx = error.get("ctx") or {}
    value = error.get("input")
    if isinstance(value, (dict, list, tuple)):
        value = None
    number = next((ctx[k] for k in _NUMBER_BOUNDS if isinstance(ctx.get(k), numbers.Real)), None)
    if number is not None:
        return (_number_or_text(value) if isinstance(value, str) else value), number
    return value, next((ctx[k] for k in _LENGTH_BOUNDS if isinstance(ctx.get(k), numbers.Real)), None)


async def _validation(request: Request, exc: RequestValidationError):
    errors = []
    for e in exc.errors():
        loc = e.get("loc") or ()
        errors.append({"field": _field(loc), "message": e.get("msg", "invalid"), "type": e.get("type", "")})
    fields = ", ".join(dict.fromkeys(x["field"] for x in errors)) or "the request"
    detail = f"invalid request: {fields}" + (f" — {errors[0]['message']}" if len(errors) == 1 else "")
    value, limit = _refused_value(exc.errors()[0]) if len(errors) == 1 else (None, None)
    return problem_response(request, 422, detail, code=ProblemCode.INVALID_REQUEST, value=value, limit=limit,
                            type_=TYPE_BASE + "validation", title="Invalid request", errors=errors)


async def _store(request: Request, exc: StoreError):
    if isinstance(exc, NotFoundError):
        status = 404
    elif isinstance(exc, ConflictError):
        status = 409
    elif isinstance(exc, ValueError):  # a log, an id, a document or units the request brought
        status = 422
    else:
        # Inputs are validated before they reach the store; what is left is the store itself
        # (catalog locked by another program, disk full...): the operator's problem, retry later.
        log.error("store error on %s %s: %s", request.method, request.url.path, exc)
        return problem_response(request, 503, "the store cannot answer right now; try again later",
                                code=ProblemCode.STORE_UNAVAILABLE, headers={"Retry-After": "5"})
    return problem_response(request, status, scrub(str(exc), request), code=exc.code, value=exc.value,
                            limit=exc.limit)


async def _client_gone(request: Request, exc: ClientDisconnect):
    # The client hung up mid-request (a vehicle losing its link mid-upload): routine, one line.
    log.warning("client closed the connection during %s %s before the request was complete; nothing was stored",
                request.method, request.url.path)
    return problem_response(request, 400, "the client closed the connection before the request was complete",
                            code=ProblemCode.CLIENT_DISCONNECTED)


async def _unhandled(request: Request, exc: Exception):
    log.exception("unhandled error on %s %s", request.method, request.url.path)
    return problem_response(request, 500, "an internal error occurred; it has been logged",
                            code=ProblemCode.INTERNAL_ERROR)


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(Problem, _problem)
    app.add_exception_handler(StarletteHTTPException, _http)
    app.add_exception_handler(RequestValidationError, _validation)
    app.add_exception_handler(StoreError, _store)
    app.add_exception_handler(ClientDisconnect, _client_gone)
    app.add_exception_handler(Exception, _unhandled)


__all__ = ["Problem", "ProblemCode", "PROBLEM_JSON", "problem_body", "problem_response", "status_code_name",
           "unauthorized", "forbidden", "scrub", "install_error_handlers"]
