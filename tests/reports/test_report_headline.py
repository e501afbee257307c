"""Issue 15 item 7: every headline leads with the published (chosen) model, the other model
beside it — the run report's verdict and cards, the history page and the fleet page. One real
calibration with both models (the steel hull, where the full model is published)."""

from __future__ import annotations

import re

from calibration.headline import headline_from_quality
from reports.fleet import fleet_report_html
from reports.history import history_report_html


def _card(html: str, label: str) -> str:
    m = re.search(r'<div class="card [a-z]*"><div class="k">' + re.escape(label) + r"</div>.*?</div></div>", html)
    assert m, f"no card {label!r}"
    return m.group(0)


def test_run_report_headline_is_the_published_model(both_run):
    both, _, _, html = both_run
    assert both.chosen == "full"
    full, paper = both.choice.metrics["full"], both.choice.metrics["axis-aligned"]
    assert full.heading_rms_deg < paper.heading_rms_deg  # the two must differ for the test to mean anything
    verdict = html[html.index('<div class="verdict'):]
    verdict = verdict[:verdict.index("</div>")]
    # The full model's own gates all pass; the paper's (which failed two) do not headline.
    assert f"Accepted: all {len(both.full.gates)} gates of the full model passed" in verdict, verdict
    assert "Published model: full" in verdict
    card = _card(html, "validation heading RMS — full")
    assert f"{full.heading_rms_deg:.2f} °" in card and f"axis-aligned: {paper.heading_rms_deg:.2f} °" in card
    card = _card(html, "validation |H| RMS — full")
    assert f"{full.total_rms_error_nT:.1f} nT" in card
    assert 'data-headline-model="full"' in html
    # The headline precedes everything else on the page.
    assert html.index("validation heading RMS — full") < html.index('id="models"')


def test_headline_from_a_document(both_run):
    both, _, _, _ = both_run
    h = headline_from_quality(both.quality())
    assert h.published.model == "full" and h.other.model == "axis-aligned"
    assert h.published.heading_rms_deg == both.choice.metrics["full"].heading_rms_deg
    assert h.other.heading_rms_deg == both.choice.metrics["axis-aligned"].heading_rms_deg
    assert h.published.gates_passed is True and h.other.gates_passed is False
    # One model fitted: its own figures, nothing beside.
    single = headline_from_quality(both.paper.quality())
    assert single.other is None and single.published.model == "axis-aligned"
    assert single.published.heading_rms_deg == both.paper.validation.heading_rms_deg


def test_history_and_fleet_pages_lead_with_the_published_model(both_run):
    both, run, _, _ = both_run
    document = both.document(vehicle_id="AUV-02", trials=run["inputs"]["trials"])
    full, paper = both.choice.metrics["full"], both.choice.metrics["axis-aligned"]
    versions = [{"version": 1, "status": "published", "created_at": "2026-12-01T00:00:00Z", "document": document,
                 "run_id": "run_both", "reasons": []}]
    html = history_report_html("AUV-02", versions, [], [], now="2026-12-14T00:00:00Z")
    head = html[html.index('<div class="verdict'):]
    head = head[:head.index("</div>")]
    assert f"{full.heading_rms_deg:.2f}° (full, published; axis-aligned {paper.heading_rms_deg:.2f}°)" in head, head
    assert f"{full.heading_rms_deg:.2f} (full; axis-aligned {paper.heading_rms_deg:.2f})" in html
    summary = [{"vehicle_id": "AUV-02", "version": 1, "published_at": "2026-12-01T00:00:00Z",
                "validation_heading_rms_deg": document["quality"]["validation_heading_rms_deg"],
                "quality": document["quality"]}]
    fleet = fleet_report_html(summary, now="2026-12-14T00:00:00Z")
    assert f"{full.heading_rms_deg:.2f} (full; axis-aligned {paper.heading_rms_deg:.2f})" in fleet
