"""The reports in a real headless Chromium: the run report renders and every figure loads; the
run and history reports fit a 1400 px window (no horizontal scroll) and show the published
model's numbers (issue 27).

Uses Debian's ``chromium`` (scripts/test.sh installs it when run as root); where it is absent the
test is skipped with a message (under CI=true it fails: tests/real_components.py). Chromium runs without network, GPU, sandbox or profile, with a
temporary user-data folder. The page's inline script marks ``<body data-images-ok>`` after
checking every image's ``complete && naturalWidth > 0``, and the page's scroll and client widths
and the elements past the window's right edge; ``--dump-dom`` shows those marks.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess

import pytest

from reports import write_report
from reports._html import fmt, fmt_sig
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


# ---- issue 27: the pages fit a 1400 px window and show the published model -------------------

def _rendered(html: str, tmp_path, name: str) -> tuple[dict, str]:
    """(the <body>'s data-* attributes, the DOM) of a page rendered in a 1400 px wide window."""
    page = write_report(html, tmp_path / f"{name}.html")
    proc = _run(["--dump-dom", "--virtual-time-budget=15000", "--window-size=1400,3000", page.resolve().as_uri()],
                tmp_path)
    dom = proc.stdout.decode(errors="replace")
    body = re.search(r"<body[^>]*>", dom)
    assert body, f"no DOM dumped; chromium said: {proc.stderr.decode(errors='replace')[-2000:]}"
    return dict(re.findall(r'(data-[a-z-]+)="([^"]*)"', body.group(0))), dom


def _assert_fits_1400_px(attrs: dict) -> None:
    assert attrs.get("data-client-width") == "1400", attrs
    assert attrs.get("data-scroll-width") == "1400", f"horizontal scroll: {attrs}"
    assert attrs.get("data-overflow") == "", f"past the right edge: {attrs.get('data-overflow')}"


def _cells(html: str) -> list[list[str]]:
    """The text of each body row's cells of the first table in ``html``."""
    body = html[html.index("<tbody>"):html.index("</tbody>")]
    return [[re.sub(r"<[^>]+>", "", c).strip() for c in re.findall(r"<td[^>]*>(.*?)</td>", row, flags=re.S)]
            for row in re.findall(r"<tr[^>]*>(.*?)</tr>", body, flags=re.S)]


def test_run_report_fits_1400_px_and_its_coefficients_are_the_published_full_models(both_run, tmp_path):
    both, run, trials, html = both_run
    attrs, dom = _rendered(html, tmp_path, "run")
    _assert_fits_1400_px(attrs)
    section = dom[dom.index('<section id="coefficients">'):]
    section = section[:section.index("</section>")]
    blocks = re.findall(r'<div data-model="([^"]+)"><h3>([^<]*)</h3>(.*?)</div>', section, flags=re.S)
    assert [(model, title.rsplit("— ", 1)[-1]) for model, title, _ in blocks] == [
        ("full", "published"), ("axis-aligned", "not published")]
    published = both.document(vehicle_id="AUV-02", trials={})
    assert published["model"] == "full"
    assert _cells(blocks[0][2]) == [[ax, fmt(published["bias"][i], 1), *[fmt_sig(v, 6) for v in published["soft_iron"][i]]]
                                    for i, ax in enumerate("xyz")]
    paper = both.paper.coefficients
    assert [row[3:] for row in _cells(blocks[1][2])] == [[fmt(paper.bias[i], 1), fmt_sig(paper.scale[i], 5)]
                                                         for i in range(3)]


def test_history_report_from_a_store_fits_1400_px_with_one_badge_a_version(steel_hull, tmp_path):
    from calibration.method import calibrate_both
    from fleet.report_pages import history_report_html_from_store
    from storage.store import Store

    result, trials = steel_hull
    paper = result.document(vehicle_id="AUV-02", trials={})
    full = calibrate_both(trials["calibration"], trials["out_and_back"], trials["validation"]).document(
        vehicle_id="AUV-02", trials={})
    store = Store.open(tmp_path / "home")
    store.versions.add("AUV-02", paper, status="published", run_id="run_" + "1" * 16)
    for k in (2, 3):
        store.versions.add("AUV-02", full, status="published", run_id=f"run_{k}" + "0" * 15)
    store.versions.add("AUV-02", dict(full, bias=[b + 400 for b in full["bias"]]), status="rejected",
                       reasons=[{"code": "validation_heading_rms", "message": "validation heading RMS 2.31 deg over "
                                 "the limit 2 deg on trial t_0123456789abcdef"}])
    store.versions.rollback("AUV-02", 2, actor="eng", reason="v3 heads 2 deg off")
    store.versions.rollback("AUV-02", 1, actor="eng", reason="v2 too")
    store.versions.rollback("AUV-02", 2, actor="eng", reason="v2 was fine: forward again")
    attrs, dom = _rendered(history_report_html_from_store(store, "AUV-02"), tmp_path, "history")
    _assert_fits_1400_px(attrs)
    section = dom[dom.index('<section id="versions">'):]
    rows = {row[0]: row for row in _cells(section[:section.index("</section>")])}
    # version, sensor and model, created, created as, now
    assert {v: (row[3], row[4]) for v, row in rows.items()} == {
        "4": ("rejected", "rejected"), "3": ("published", "rolled back"), "2": ("published", "published"),
        "1": ("published", "superseded")}
    assert rows["3"][9] == "not measured (full)" and rows["1"][9] == fmt(paper["quality"]["sphere_residual_nT"], 1)
    assert "Version 2 in service" in dom
