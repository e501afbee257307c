"""The API's documentation pages, served offline: Swagger UI at ``/docs``, ReDoc at ``/redoc``.

FastAPI's own pages load Swagger UI and ReDoc from a CDN, so they are blank on a vehicle's or a
harbour laptop's network without internet (issue 15 item 11). Here the same pages load their
JavaScript, CSS and favicon from ``/docs/assets/``, served from the files the ``fastapi-offline``
package installs (pinned in pyproject.toml and constraints.txt); ReDoc without Google Fonts.

May import: fastapi, fastapi_offline (its static files only), the standard library.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

ASSETS_URL = "/docs/assets"
ASSET_NAMES = ("swagger-ui-bundle.js", "swagger-ui.css", "redoc.standalone.js", "favicon.png")


def docs_assets_folder() -> Path:
    """The installed folder holding Swagger UI's and ReDoc's files."""
    folder = Path(str(files("fastapi_offline") / "static"))
    missing = [n for n in ASSET_NAMES if not (folder / n).is_file()]
    if missing:
        raise FileNotFoundError(f"the fastapi-offline package lacks {', '.join(missing)} in {folder}; "
                                "reinstall it (pip install -c constraints.txt fastapi-offline)")
    return folder


def install_offline_docs(app: FastAPI, *, docs_url: str = "/docs", redoc_url: str = "/redoc") -> None:
    """Serve ``docs_url`` (Swagger UI), its OAuth2 redirect page and ``redoc_url`` (ReDoc) with
    every asset from this server. Create ``app`` with ``docs_url=None, redoc_url=None``."""
    app.mount(ASSETS_URL, StaticFiles(directory=docs_assets_folder()), name="docs-assets")
    redirect_url = app.swagger_ui_oauth2_redirect_url or f"{docs_url}/oauth2-redirect"

    @app.get(docs_url, include_in_schema=False)
    async def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(openapi_url=app.openapi_url, title=f"{app.title} — API (Swagger UI)",
                                   oauth2_redirect_url=redirect_url,
                                   swagger_js_url=f"{ASSETS_URL}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{ASSETS_URL}/swagger-ui.css",
                                   swagger_favicon_url=f"{ASSETS_URL}/favicon.png",
                                   swagger_ui_parameters=app.swagger_ui_parameters)

    @app.get(redirect_url, include_in_schema=False)
    async def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get(redoc_url, include_in_schema=False)
    async def redoc() -> HTMLResponse:
        return get_redoc_html(openapi_url=app.openapi_url, title=f"{app.title} — API (ReDoc)",
                              redoc_js_url=f"{ASSETS_URL}/redoc.standalone.js",
                              redoc_favicon_url=f"{ASSETS_URL}/favicon.png", with_google_fonts=False)


__all__ = ["install_offline_docs", "docs_assets_folder", "ASSETS_URL"]
