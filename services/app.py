"""The magcal REST API (issue 5): the FastAPI application.

``create_app()`` builds it from :func:`config.settings.get_settings` (``MAGCAL_HOME`` …); the
store is opened once per process at start-up, the signing key loaded (created on first start),
and the hot-path caches set up. ``uvicorn --factory services.app:create_app`` serves it;
``services.server.serve`` is what ``magcal serve`` calls.

May import: services.*, storage, config.settings, fastapi; pipelines and reports only lazily.
"""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager
from datetime import datetime, timezone
from pathlib import Path

from fastapi import FastAPI

from config.settings import get_settings
from services.api import api_router, health_router, hot_router
from services.api.hot_path import LatestCoefficientsFastPath
from services.cache import PublishedDocumentCache, TokenSnapshotCache
from services.docs import install_offline_docs
from services.errors import PROBLEM_JSON, install_error_handlers
from services.limits import RequestBodyGuard
from services.keyring import load_signing_keys, signing_key_path  # noqa: F401  (signing_key_path re-exported)
from storage.store import Store
from storage.freshness import record_fresh
from storage.catalog_watch import start_catalog_watch

log = logging.getLogger("magcal.api")

API_VERSION = "1.0.0"
PUBLIC_PATHS = {"/healthz", "/readyz", "/v1/keys/signing"}
DESCRIPTION = """Calibration coefficients for a fleet of underwater vehicles' magnetometers.

**Vehicles** poll `GET /v1/vehicles/{vehicle_id}/coefficients/latest` with their own token and
`If-None-Match`; documents are Ed25519-signed (`signature` field; public key at
`GET /v1/keys/signing`). **Engineers** upload trial logs, follow calibration runs, publish or
roll back versions and read the reports. **Admins** manage tokens. Every error is an RFC 9457
problem (`application/problem+json`).
"""


def _record_fresh(home: Path, vehicle_id: str, sensor_id: str, sequence, expires_at: str) -> None:
    """Record the freshness statement just signed for the fleet (issue 25); a record that cannot
    be written never fails the vehicle's poll."""
    try:
        record_fresh(home, vehicle_id, sensor_id, sequence, datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                     expires_at)
    except (OSError, ValueError) as e:
        log.warning("cannot record the freshness of %s sensor %s: %s", vehicle_id, sensor_id, e)


def create_app(settings=None, *, home: Path | str | None = None) -> FastAPI:
    """The application. ``settings`` default to :func:`config.settings.get_settings`;
    ``home`` overrides ``settings.home``."""
    if settings is None:
        settings = get_settings()
    root = Path(home).expanduser().absolute() if home is not None else settings.resolved_home()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        store = Store.open(root)  # opening upgrades and tidies the store: once per process
        # The keys the catalog has in service, or a one-line refusal: a lost key is never replaced.
        keys = load_signing_keys(store, settings)
        app.state.settings = settings
        app.state.store = store
        app.state.home = store.home
        app.state.signing_key = keys
        app.state.documents = PublishedDocumentCache(
            store.home / "published", keys, catalog_document=store.versions.latest_published,
            freshness_ttl_s=settings.freshness_ttl_h * 3600.0,
            on_fresh=lambda vehicle, sensor, seq, expires: _record_fresh(store.home, vehicle, sensor, seq, expires))
        app.state.documents.prime(store.versions.every_published())  # then the polls read no catalog
        app.state.tokens = TokenSnapshotCache(store.tokens.snapshot_path)
        log.info("magcal API serving the store at %s", store.home)
        watch = start_catalog_watch(store)  # PostgreSQL catalog: follow other replicas
        yield
        if watch is not None:
            watch.stop()

    app = FastAPI(title="magcal", version=API_VERSION, description=DESCRIPTION, lifespan=lifespan,
                  openapi_url="/openapi.json", docs_url=None, redoc_url=None)
    install_offline_docs(app)  # /docs and /redoc with their assets from this server, not a CDN
    install_error_handlers(app)
    app.add_middleware(RequestBodyGuard, public_paths=PUBLIC_PATHS, max_json_kb=settings.max_json_kb)
    # Outermost: the vehicles' successful polls answered before routing (services/api/hot_path.py).
    app.add_middleware(LatestCoefficientsFastPath, state=app.state)
    app.include_router(hot_router)
    app.include_router(health_router)
    app.include_router(api_router)
    _problem_openapi(app)
    return app


def _problem_openapi(app: FastAPI) -> None:
    """Error answers are ``application/problem+json`` in the schema too, validation ones included."""
    base = app.openapi

    def openapi():
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = base()
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        for methods in schema.get("paths", {}).values():
            for op in methods.values():
                for code, response in op.get("responses", {}).items():
                    if not code.isdigit() or int(code) < 400:
                        continue
                    content = response.get("content", {})
                    if code == "422":
                        content = {"application/json": {"schema": {"$ref": "#/components/schemas/ProblemDetails"}}}
                        response["description"] = "Invalid request (each field named in `errors`) or refused upload"
                    if "application/json" in content:
                        content = {PROBLEM_JSON: content["application/json"]}
                    response["content"] = content
        schema["components"].setdefault("securitySchemes", {})["bearer"] = {
            "type": "http", "scheme": "bearer", "description": "A magcal API token (`magcal token create`)"}
        for path, methods in schema.get("paths", {}).items():
            if path in PUBLIC_PATHS:
                continue
            for op in methods.values():
                op["security"] = [{"bearer": []}]
        components.pop("HTTPValidationError", None)
        components.pop("ValidationError", None)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi
