"""The run report in a real headless Chromium: it renders, and every figure loads.

Uses Debian's ``chromium`` (scripts/test.sh installs it when run as root); where it is absent the
test is skipped with a message (under CI=true it fails: tests/real_components.py). Chromium runs without network, GPU, sandbox or profile, with a
temporary user-data folder. The page's inline script marks ``<body data-images-ok>`` after
checking every image's ``complete && naturalWidth > 0``; ``--dump-dom`` shows that mark.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess

import pytest

from reports import write_report
from reports.run_report import FIGURE_NAMES
from tests.real_components import require_component


def _chromium() -> str:
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    found = "/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None
    return require_component("Chromium", found, "apt-get install chromium (scripts/test.sh does so as root)")


def _run(args, tmp_path, timeout=120) -> subprocess.CompletedProcess:
    profile = tmp_path / "chromium-profile"
    profile.mkdir(exist_ok=True)
    cmd = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--no-first-run", "--disable-sync", "--disable-extensions",
           "--disable-dev-shm-usage", "--hide-scrollbars", f"--user-data-dir={profile}", *args]
    try:
        return subprocess.run(cmd, capture_output=True, timeout=timeout, cwd=tmp_path,
                              env=dict(os.environ, HOME=str(tmp_path)))
    except subprocess.TimeoutExpired:
        pytest.fail(f"chromium did not finish within {timeout} s: {' '.join(cmd)}")


def test_run_report_in_chromium(steel_run, tmp_path):
    _, _, html = steel_run
    page = write_report(html, tmp_path / "report.html")
    url = page.resolve().as_uri()

    shot = tmp_path / "report.png"
    proc = _run([f"--screenshot={shot}", "--window-size=1400,3000", url], tmp_path)
    assert shot.exists(), f"no screenshot; chromium said: {proc.stderr.decode(errors='replace')[-2000:]}"
    assert shot.stat().st_size > 50_000
    from PIL import Image

    with Image.open(shot) as im:
        assert im.size == (1400, 3000)
        colours = im.convert("RGB").resize((140, 300)).getcolors(maxcolors=100_000)
        assert colours is None or len(colours) > 50, "the screenshot is (nearly) blank"

    proc = _run(["--dump-dom", "--virtual-time-budget=15000", url], tmp_path)
    dom = proc.stdout.decode(errors="replace")
    body = re.search(r"<body[^>]*>", dom)
    assert body, f"no DOM dumped; chromium said: {proc.stderr.decode(errors='replace')[-2000:]}"
    attrs = dict(re.findall(r'(data-images-[a-z]+)="([^"]*)"', body.group(0)))
    n = len(FIGURE_NAMES)
    assert attrs.get("data-images-total") == str(n), attrs
    assert attrs.get("data-images-loaded") == str(n), attrs
    assert attrs.get("data-images-ok") == "yes", f"broken images: {attrs.get('data-images-broken')}"
