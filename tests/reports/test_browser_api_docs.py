"""Issue 15 item 11: ``/docs`` (Swagger UI) and ``/redoc`` render in a real headless Chromium
with the network blocked — every asset comes from the running server, none from a CDN.

A real uvicorn process serves a new store on 127.0.0.1; Chromium resolves no host name at all
(``--host-resolver-rules``), so a page that needs the internet stays blank. The DOM Chromium
dumps after running the page's scripts must hold the rendered operations.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import httpx
import pytest

from storage.store import Store

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from tests.reports.test_browser import _run  # noqa: E402
from tests.services.conftest import LiveServer  # noqa: E402

# No name resolves: only the IP literal of the loopback server is reachable.
OFFLINE = ["--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1", "--disable-background-networking",
           "--virtual-time-budget=30000", "--dump-dom"]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    home = tmp_path_factory.mktemp("docs") / "home"
    Store.open(home)
    srv = LiveServer(home)
    try:
        yield srv
    finally:
        srv.stop()


def _dom(srv, path: str, tmp_path) -> str:
    proc = _run([*OFFLINE, f"{srv.url}{path}"], tmp_path)
    dom = proc.stdout.decode(errors="replace")
    assert "<body" in dom, f"no DOM dumped; chromium said: {proc.stderr.decode(errors='replace')[-2000:]}"
    return dom


def test_the_docs_pages_reference_only_this_server(server):
    for path in ("/docs", "/redoc"):
        html = httpx.get(server.url + path, timeout=30).text
        urls = re.findall(r"""(?:src|href)\s*=\s*['"]([^'"]+)['"]|url:\s*['"]([^'"]+)['"]""", html)
        urls = [a or b for a, b in urls]
        assert urls, html
        assert not [u for u in urls if re.match(r"^(https?:)?//", u)], (path, urls)
        assert "fonts.googleapis" not in html and "cdn." not in html
    for name in ("swagger-ui-bundle.js", "swagger-ui.css", "redoc.standalone.js", "favicon.png"):
        r = httpx.get(f"{server.url}/docs/assets/{name}", timeout=30)
        assert r.status_code == 200 and len(r.content) > 1000, name


def test_swagger_ui_renders_offline_in_chromium(server, tmp_path):
    dom = _dom(server, "/docs", tmp_path)
    # Swagger UI drew the API: its title, and an operation block per route.
    assert 'class="swagger-ui"' in dom, dom[:2000]
    assert "opblock" in dom and "/v1/vehicles/{vehicle_id}/coefficients/latest" in dom
    assert "The published coefficients (vehicles poll this)" in dom
    assert len(re.findall(r'class="opblock opblock-', dom)) >= 30
    log = Path(server.log.name).read_text(errors="replace")
    assert re.search(r'"GET /docs/assets/swagger-ui-bundle\.js HTTP/1\.1" 200', log), log[-2000:]


def test_redoc_renders_offline_in_chromium(server, tmp_path):
    dom = _dom(server, "/redoc", tmp_path)
    assert "The published coefficients (vehicles poll this)" in dom, dom[:3000]
    assert "Upload a trial log" in dom and "Roll back to an earlier published version" in dom
    log = Path(server.log.name).read_text(errors="replace")
    assert re.search(r'"GET /docs/assets/redoc\.standalone\.js HTTP/1\.1" 200', log), log[-2000:]
