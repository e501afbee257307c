"""Issue 15, item 2: a report leaks no library warning — the history of a vehicle whose only
version was refused at the sphere fit (no coefficients: nothing to label in a legend), as the
demo's AUV-03 has, renders without matplotlib's "No artists with labels found" warning."""

import datetime as dt
import warnings

from reports.history import history_report_html


def test_history_of_a_vehicle_with_only_a_refused_version_warns_nothing():
    refused = {"vehicle_id": "AUV-03", "model": None, "trials": {}, "run_id": "run_0123456789abcdef",
               "quality": {"gates_passed": False, "failed_step": "sphere_fit", "error": "the z axis barely varies",
                           "gates": [{"name": "sphere_fit", "passed": False, "value": None, "threshold": None,
                                      "reason": "the z axis barely varies"}]}}
    versions = [{"version": 1, "status": "rejected", "created_at": dt.datetime(2026, 3, 1).isoformat() + "Z",
                 "document": dict(refused, version=1, status="rejected"), "run_id": "run_0123456789abcdef",
                 "reasons": ["sphere_fit: the z axis barely varies"]}]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        html = history_report_html("AUV-03", versions, [], [])
    assert "AUV-03" in html
    assert [str(w.message) for w in caught] == []
