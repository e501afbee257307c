"""History and fleet pages from plain rows: ordering, marks, tolerance of missing keys."""

import copy
import datetime as dt
import re

import numpy as np
import pytest

from reports._html import fmt_sig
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
    # v3 was restored by the rollback, then superseded by v5: its one badge says what it is now.
    assert [r["now"] for r in rows] == ["superseded", "rejected", "superseded", "rolled back", "published"]
    assert not any(r["restored"] for r in rows)


def test_history_report_renders(history_rows):
    versions, drift, audit = history_rows
    html = history_report_html("AUV-02", versions, drift, audit, now="2026-12-14T00:00:00Z")
    assert set(re.findall(r'data-figure="([a-z_]+)"', html)) == {"coefficients", "swing", "quality", "drift"}
    assert "Version 5 in service" in html and "rolled back" in html and "restored by rollback" not in html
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


def test_the_fleet_page_marks_vehicles_not_fresh():
    """Issue 25: a vehicle without an unexpired freshness statement for the publication in service
    is marked on the fleet page (it is not hearing from the server)."""
    summary = [
        {"vehicle_id": "AUV-FRESH", "version": 3, "fresh": True, "fresh_until": "2026-12-15T00:00:00Z"},
        {"vehicle_id": "AUV-FROZEN", "version": 2, "fresh": False, "fresh_until": "2026-12-13T06:00:00Z"},
        {"vehicle_id": "AUV-SILENT", "version": 1, "fresh": False, "fresh_until": None},
    ]
    html = fleet_report_html(summary, now="2026-12-14T00:00:00Z")
    assert html.count("not fresh") == 2 and "not fresh (never polled)" in html
    assert html.index("AUV-FROZEN") < html.index("not fresh (expired") < html.index("AUV-SILENT")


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


def _badges_of_row(html: str, version: int) -> list[str]:
    """The badge texts of one row of the versions table (its first cell is the version)."""
    table = html[html.index('id="versions"'):html.index('id="drift"')]
    for row in re.findall(r"<tr[^>]*>(.*?)</tr>", table, flags=re.S):
        cells = re.findall(r"<td[^>]*>(.*?)</td>", row, flags=re.S)
        if cells and cells[0] == str(version):
            return re.findall(r'<span class="badge[^"]*">([^<]*)</span>', row)
    raise AssertionError(f"no row of version {version}")


@pytest.fixture(scope="module")
def full_history(steel_hull):
    """Issue 27's vehicle: v1 axis-aligned, v2-v4 full; v3 rolled back to v2, v2 to v1, then
    ``rollback --to-version 2`` forward (audited as a publish); v4 rejected. Rows as
    ``store.versions.list`` returns them (current status, created-with status)."""
    from calibration.method import calibrate_both

    result, trials = steel_hull
    paper = result.document(vehicle_id="AUV-02", trials={})
    full = calibrate_both(trials["calibration"], trials["out_and_back"], trials["validation"]).document(
        vehicle_id="AUV-02", trials={})
    assert full["model"] == "full"
    now = ["superseded", "published", "superseded", "rejected"]
    created = ["published", "published", "published", "rejected"]
    versions = []
    for k in range(4):
        d = copy.deepcopy(paper if k == 0 else full)
        d.update(version=k + 1, status=now[k])
        versions.append({"version": k + 1, "status": now[k], "created_status": created[k], "document": d,
                         "created_at": (BASE + dt.timedelta(days=10 * k)).isoformat(), "run_id": f"run_{k:016x}",
                         "reasons": []})
    at = [(BASE + dt.timedelta(days=d)).isoformat() for d in (0, 10, 20, 25, 26, 27)]
    audit = [{"acted_at": at[0], "action": "publish", "actor": "pipeline", "version": 1, "previous_version": None},
             {"acted_at": at[1], "action": "publish", "actor": "pipeline", "version": 2, "previous_version": 1},
             {"acted_at": at[2], "action": "publish", "actor": "pipeline", "version": 3, "previous_version": 2},
             {"acted_at": at[3], "action": "rollback", "actor": "eng", "version": 2, "previous_version": 3},
             {"acted_at": at[4], "action": "rollback", "actor": "eng", "version": 1, "previous_version": 2},
             {"acted_at": at[5], "action": "publish", "actor": "eng", "version": 2, "previous_version": 1}]
    return versions, audit, full


def test_one_badge_per_version_and_the_status_it_was_created_with(full_history):
    versions, audit, _ = full_history
    rows = version_rows(versions, audit)
    assert [(r["created_status"], r["now"]) for r in rows] == [
        ("published", "superseded"), ("published", "published"), ("published", "rolled back"),
        ("rejected", "rejected")]
    html = history_report_html("AUV-02", versions, [], audit, now="2026-04-10T00:00:00Z")
    # created as, now: two badges a row, never both "rolled back" and "restored by rollback"
    assert _badges_of_row(html, 2) == ["published", "published"]
    assert _badges_of_row(html, 3) == ["published", "rolled back"]
    assert _badges_of_row(html, 1) == ["published", "superseded"]
    # a rollback to it, the latest event: restored
    restored = version_rows(versions, audit[:4])
    assert restored[1]["now"] == "restored by rollback" and restored[2]["now"] == "rolled back"


def test_full_model_versions_say_what_was_not_measured_and_keep_real_dates(full_history):
    from reports.history import NOT_MEASURED_FULL, audit_rows, time_span, unmeasured_note

    versions, audit, full = full_history
    rows = version_rows(versions, audit)
    assert unmeasured_note(rows, "sphere_residual_nT") == f"v2, v3, v4: {NOT_MEASURED_FULL}"
    assert unmeasured_note(rows, "validation_heading_rms_deg") is None
    only_full = version_rows(versions[1:], audit)
    assert unmeasured_note(only_full, "backstep_passes") == NOT_MEASURED_FULL
    first, last = time_span(only_full, audit_rows(audit))
    assert (first.date(), last.date()) == (dt.date(2026, 3, 1), dt.date(2026, 3, 31))
    html = history_report_html("AUV-02", versions, [], audit)
    table = html[html.index('id="versions"'):html.index('id="drift"')]
    assert table.count("not measured (full)") == 2 * 3  # sphere residual and final step of v2-v4
    # the full versions' coefficients are their b and W's diagonal
    assert f"W diag {fmt_sig(full['soft_iron'][0][0], 5)}" in table


def test_an_empty_panel_gets_the_versions_dates_not_1970():
    import matplotlib.dates as mdates
    from matplotlib.figure import Figure

    from reports.history import _date_axis

    ax = Figure().subplots()
    ax.plot([], [])
    span = (dt.datetime(2026, 3, 1), dt.datetime(2026, 3, 31))
    _date_axis(ax, span)
    x0, x1 = (mdates.num2date(x).replace(tzinfo=None) for x in ax.get_xlim())
    assert dt.datetime(2026, 2, 28) < x0 <= span[0] and span[1] <= x1 < dt.datetime(2026, 4, 2)
