"""History and fleet pages from plain rows: ordering, marks, tolerance of missing keys."""

import copy
import datetime as dt
import re

import numpy as np
import pytest

from reports.fleet import fleet_report_html, fleet_rows
from reports.history import history_figures, history_report_html, version_rows

BASE = dt.datetime(2026, 3, 1, tzinfo=dt.timezone.utc)


@pytest.fixture(scope="module")
def history_rows(steel_hull):
    result, _ = steel_hull
    doc = result.document(vehicle_id="AUV-02", trials={})
    versions = []
    for k, status in enumerate(["superseded", "rejected", "superseded", "superseded", "published"]):
        d = copy.deepcopy(doc)
        d["bias"] = [b + 10 * k for b in d["bias"]]
        d["quality"]["validation_heading_rms_deg"] = 0.5 + 0.2 * k
        versions.append({"version": k + 1, "status": status, "created_at": (BASE + dt.timedelta(days=30 * k)).isoformat(),
                         "document": d, "run_id": f"run_{k}", "reasons": ["gate <failed>"] if status == "rejected" else []})
    audit = [{"acted_at": BASE + dt.timedelta(days=95), "action": "rollback", "actor": "eng", "version": 3,
              "previous_version": 4, "reason": "heading off"},
             {"at": (BASE + dt.timedelta(days=120)).isoformat(), "action": "publish", "actor": "auto", "version": 5}]
    drift = [{"checked_at": (BASE + dt.timedelta(days=20 * k + 5)).isoformat(), "trial_id": f"mission-{k}",
              "version": 1, "metrics": {"heading_rms_deg": 0.6 + 0.3 * k, "total_rms_nT": 90.0 + k},
              "flagged": k == 5, "reasons": ["heading RMS 2.1 > 2"] if k == 5 else []} for k in (5, 0, 3, 1)]
    return versions, drift, audit


def test_version_marks_and_order(history_rows):
    versions, _, audit = history_rows
    rows = version_rows(list(reversed(versions)), audit)
    assert [r["version"] for r in rows] == [1, 2, 3, 4, 5]
    assert [r["mark"] for r in rows] == ["superseded", "rejected", "superseded", "rolled_back", "published"]
    assert rows[2]["restored"] and not rows[3]["restored"]


def test_history_report_renders(history_rows):
    versions, drift, audit = history_rows
    html = history_report_html("AUV-02", versions, drift, audit, now="2026-12-14T00:00:00Z")
    assert set(re.findall(r'data-figure="([a-z_]+)"', html)) == {"coefficients", "swing", "quality", "drift"}
    assert "Version 5 in service" in html and "rolled back" in html and "restored by rollback" in html
    assert "gate &lt;failed&gt;" in html
    # Drift checks newest first in the table; the flagged one is marked.
    assert html.index("mission-5") < html.index("mission-3") < html.index("mission-1") < html.index("mission-0")
    assert "flagged" in html
    figs = history_figures("AUV-02", versions, drift, audit)
    assert all(p[:4] == b"\x89PNG" for p in figs.values())


def test_history_tolerates_missing_keys():
    html = history_report_html("AUV-07", [{"version": 1}, {"status": "published", "document": {}}, "junk"],
                               [{"metrics": None}], [{"action": "rollback"}])
    assert "Calibration history" in html and "could not be drawn" not in html
    assert "No published version" not in html  # the second row is published
    assert history_report_html("AUV-08", [], [], []).count("<img") == 0


def test_fleet_worst_first_and_aliases():
    now = "2026-12-14T00:00:00Z"
    summary = [
        {"vehicle_id": "AUV-OK", "version": 3, "published_at": "2026-12-04T00:00:00Z", "validation_heading_rms_deg": 0.8},
        {"vehicle_id": "AUV-BAD-RMS", "version": 2, "published_at": "2026-11-01T00:00:00Z",
         "validation_heading_rms_deg": 1.9, "last_drift_heading_rms_deg": 0.5},
        {"vehicle_id": "AUV-NONE", "version": None},
        {"vehicle_id": "AUV-FLAG", "current_version": 1, "current_since": "2026-06-01T00:00:00Z",
         "validation_heading_rms_deg": 0.4, "last_drift_at": "2026-12-10T00:00:00Z", "last_drift_flagged": True,
         "last_drift_reasons": ["heading RMS 2.5 > 2"]},
        {"vehicle_id": "AUV-DRIFTY", "version": 4, "age_days": 3.0, "validation_heading_rms_deg": 0.7,
         "last_drift_heading_rms_deg": 1.95},
    ]
    rows = fleet_rows(summary, now=now)
    assert [r["vehicle_id"] for r in rows] == ["AUV-FLAG", "AUV-NONE", "AUV-DRIFTY", "AUV-BAD-RMS", "AUV-OK"]
    assert rows[-1]["age_days"] == pytest.approx(10.0)
    assert rows[0]["version"] == 1 and rows[0]["age_days"] == pytest.approx(196.0)
    html = fleet_report_html(summary, now=now)
    order = [html.index(v) for v in ("AUV-FLAG", "AUV-NONE", "AUV-DRIFTY", "AUV-BAD-RMS", "AUV-OK")]
    assert order == sorted(order)
    assert html.count("<img ") == 1 and "drift flagged" in html and "no published version" in html
    assert fleet_report_html([]).count("<img") == 0


def test_a_single_version_gets_a_two_day_time_axis():
    import datetime as dt

    import matplotlib.dates as mdates
    from matplotlib.figure import Figure

    from reports.history import SINGLE_TIME_HALF_SPAN_DAYS, _date_axis

    ax = Figure().subplots()
    when = dt.datetime(2026, 12, 14, 18, 12)
    ax.plot([when], [1.0], "o")
    _date_axis(ax)
    x0, x1 = ax.get_xlim()
    assert x1 - x0 == 2 * SINGLE_TIME_HALF_SPAN_DAYS
    assert x0 < mdates.date2num(when) < x1
