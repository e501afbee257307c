"""Issue 17 in the API, the CLI and the reports: a candidate version (passed its gates, validated
worse than the published one) is never served, is listed with its comparison in the history,
the fleet summary and the reports, and an engineer publishes or rejects it with a reason.

Seeded stores (AUV-01: v1 superseded, v2 published, v3 rejected), with a real champion /
challenger comparison of a worse v4 on the stored validation trial — no Prefect.
"""

from __future__ import annotations

import json

import pytest

from conftest import make_client
from test_cli_commands import magcal, one_line_error

from storage.store import Store


def add_worse_candidate(home) -> dict:
    """v4 of AUV-01: v2's coefficients with 400 nT more x bias, compared with v2 on the validation trial."""
    from calibration.coefficients import CoefficientSet
    from fleet.publication import champion_challenger
    store = Store.open(home)
    champion = store.versions.latest_published("AUV-01")
    document = {k: v for k, v in champion.items() if k not in ("version", "status", "created_at", "vehicle_id")}
    document["bias"] = [champion["bias"][0] + 400.0, *champion["bias"][1:]]
    outcome, comparison = champion_challenger(store, "AUV-01", document, CoefficientSet.from_document(document),
                                              dict(document["trials"]), store.trials.load, tolerance_deg=0.05,
                                              tolerance_nT=20.0)
    assert outcome == "candidate", comparison["summary"]
    document["quality"] = dict(document.get("quality") or {}, champion_comparison=comparison)
    return store.versions.add("AUV-01", document, status=outcome, comparison=comparison,
                             reasons=[{"code": "champion_challenger",  # structured reasons (code, message)
                                       "message": f"champion_challenger: {comparison['summary']}"}])


def test_a_candidate_is_not_served_and_is_listed_everywhere_in_the_api(fresh):
    stored = add_worse_candidate(fresh.home)
    assert stored["version"] == 4 and stored["status"] == "candidate"
    with make_client(fresh) as c:
        latest = c.get("/v1/vehicles/AUV-01/coefficients/latest", headers=fresh.auth("vehicle1"))
        assert latest.status_code == 200 and latest.json()["version"] == 2
        assert c.get("/v1/vehicles/AUV-01/coefficients/4", headers=fresh.auth("vehicle1")).status_code == 404
        as_engineer = c.get("/v1/vehicles/AUV-01/coefficients/4", headers=fresh.auth("engineer")).json()
        assert as_engineer["status"] == "candidate"
        [candidate] = c.get("/v1/candidates", headers=fresh.auth("engineer")).json()["data"]
        assert (candidate["vehicle_id"], candidate["version"]) == ("AUV-01", 4)
        figures = candidate["comparison"]["datasets"][0]
        assert figures["kind"] == "validation" and figures["trial_id"] == fresh.trial_ids["validation"]
        assert figures["challenger"]["heading_rms_deg"] > figures["champion"]["heading_rms_deg"] + 0.05
        fleet = {v["vehicle_id"]: v for v in c.get("/v1/fleet", headers=fresh.auth("engineer")).json()["data"]}
        assert [x["version"] for x in fleet["AUV-01"]["candidates"]] == [4] and fleet["AUV-02"]["candidates"] == []
        assert fleet["AUV-01"]["current_version"] == 2
        [comparison] = c.get("/v1/vehicles/AUV-01/comparisons", headers=fresh.auth("engineer")).json()["data"]
        assert comparison["outcome"] == "candidate" and comparison["champion_version"] == 2
        history = c.get("/v1/vehicles/AUV-01/history", headers=fresh.auth("engineer")).json()
        events = history["data"] if isinstance(history, dict) else history
        assert [(e["version"], e["status"]) for e in events if e["event"] == "comparison"] == [(4, "candidate")]
        versions = c.get("/v1/vehicles/AUV-01/versions", headers=fresh.auth("engineer")).json()["data"]
        assert [v["status"] for v in versions] == ["superseded", "published", "rejected", "candidate"]


def test_the_api_rejects_or_publishes_a_candidate_with_a_reason(fresh):
    add_worse_candidate(fresh.home)
    with make_client(fresh) as c:
        eng = fresh.auth("engineer")
        assert c.post("/v1/vehicles/AUV-01/coefficients/2/reject", json={"reason": "x"}, headers=eng).status_code == 409
        assert c.post("/v1/vehicles/AUV-01/coefficients/4/reject", json={}, headers=eng).status_code == 422
        assert c.post("/v1/vehicles/AUV-01/coefficients/4/reject", json={"reason": "no"},
                      headers=fresh.auth("vehicle1")).status_code == 403
        published = c.post("/v1/vehicles/AUV-01/coefficients/4/publish", json={"reason": "reviewed: new mount"},
                           headers=eng)
        assert published.status_code == 200 and published.json()["status"] == "published"
        assert c.get("/v1/vehicles/AUV-01/coefficients/latest", headers=fresh.auth("vehicle1")).json()["version"] == 4
        assert c.get("/v1/candidates", headers=eng).json()["data"] == []


def test_the_api_reject_keeps_the_published_version(fresh):
    add_worse_candidate(fresh.home)
    with make_client(fresh) as c:
        eng = fresh.auth("engineer")
        rejected = c.post("/v1/vehicles/AUV-01/coefficients/4/reject", json={"reason": "worse than v2"}, headers=eng)
        assert rejected.status_code == 200 and rejected.json()["status"] == "rejected"
        assert c.get("/v1/vehicles/AUV-01/coefficients/latest", headers=fresh.auth("vehicle1")).json()["version"] == 2
        last = Store.open(fresh.home).versions.audit_log("AUV-01")[-1]
        assert (last["action"], last["version"], last["previous_version"], last["reason"]) == ("reject", 4, 2,
                                                                                             "worse than v2")


def test_cli_fleet_history_reject_and_publish_of_a_candidate(fresh, tmp_path):
    add_worse_candidate(fresh.home)
    fleet = magcal("fleet", home=fresh.home, check=0).stdout
    assert "candidates" in fleet and "v4" in fleet
    history = magcal("history", "--vehicle", "AUV-01", home=fresh.home, check=0).stdout
    assert "comparison" in history and "worse than version 2" in history
    refused = magcal("reject", "--vehicle", "AUV-01", "--version", "2", "--reason", "x", home=fresh.home)
    assert "not a candidate" in one_line_error(refused, refused.returncode) and refused.returncode != 0
    out = magcal("reject", "--vehicle", "AUV-01", "--version", "4", "--reason", "worse", "--json", home=fresh.home,
                 check=0)
    assert json.loads(out.stdout)["status"] == "rejected"
    assert Store.open(fresh.home).versions.read_published("AUV-01")["version"] == 2
    # A rejected candidate can still be published after review (publish_reviewed).
    magcal("publish", "--vehicle", "AUV-01", "--version", "4", "--reason", "reviewed", home=fresh.home, check=0)
    assert Store.open(fresh.home).versions.read_published("AUV-01")["version"] == 4


def test_reports_show_the_candidate_and_its_comparison(fresh, tmp_path):
    add_worse_candidate(fresh.home)
    magcal("report", "--vehicle", "AUV-01", "-o", tmp_path / "history.html", home=fresh.home, check=0)
    html = (tmp_path / "history.html").read_text()
    assert "1 candidate version(s) awaiting an engineer" in html and "magcal reject" in html
    magcal("report", "--fleet", "-o", tmp_path / "fleet.html", home=fresh.home, check=0)
    assert "candidate v4 awaits review" in (tmp_path / "fleet.html").read_text()


def test_the_run_report_shows_the_comparison(fresh):
    from reports.run_report import run_report_html
    stored = add_worse_candidate(fresh.home)
    html = run_report_html({"run_id": "run_0123456789abcdef", "vehicle_id": "AUV-01", "status": "succeeded",
                            "steps": []}, {}, document=stored)
    assert 'id="champion"' in html and "does not beat version 2 in service" in html
    figures = stored["quality"]["champion_comparison"]["datasets"][0]
    assert f"{figures['challenger']['heading_rms_deg']:.3f}" in html


def test_the_api_reads_and_sets_a_vehicles_minimum_level(fresh):
    with make_client(fresh) as c:
        eng = fresh.auth("engineer")
        assert c.get("/v1/vehicles/AUV-01/min-level", headers=eng).json()["min_level"] == "swing"
        assert c.put("/v1/vehicles/AUV-01/min-level", json={"min_level": "best", "reason": "x"},
                     headers=eng).status_code == 422
        assert c.put("/v1/vehicles/AUV-01/min-level", json={"min_level": "spin"}, headers=eng).status_code == 422
        assert c.put("/v1/vehicles/AUV-01/min-level", json={"min_level": "spin", "reason": "x"},
                     headers=fresh.auth("vehicle1")).status_code == 403
        assert c.put("/v1/vehicles/AUV-09/min-level", json={"min_level": "spin", "reason": "x"},
                     headers=eng).status_code == 404
        r = c.put("/v1/vehicles/AUV-01/min-level", json={"min_level": "spin", "reason": "no GPS on this one"},
                  headers=eng)
        assert r.status_code == 200 and r.json()["min_level"] == "spin" and r.json()["reason"] == "no GPS on this one"
    assert Store.open(fresh.home).versions.min_level("AUV-01")["min_level"] == "spin"


def test_latest_with_another_sensor_is_404_and_with_its_own_200(fresh):
    with make_client(fresh) as c:
        auth = fresh.auth("vehicle1")
        base = "/v1/vehicles/AUV-01/coefficients/latest"
        assert c.get(base, headers=auth).status_code == 200
        assert c.get(base + "?sensor=default", headers=auth).json()["version"] == 2
        other = c.get(base + "?sensor=rm3100-b", headers=auth)
        assert other.status_code == 404 and "made for default" in other.json()["detail"]
        assert c.get(base + "?sensor=../x", headers=auth).status_code == 422


def test_a_version_for_another_magnetometer_never_replaces_the_published_one_automatically(fresh):
    from calibration.coefficients import CoefficientSet
    from fleet.publication import champion_challenger
    store = Store.open(fresh.home)
    champion = store.versions.latest_published("AUV-01")
    same = {k: v for k, v in champion.items() if k not in ("version", "status", "created_at")}
    coefficients = CoefficientSet.from_document(same)
    outcome, comparison = champion_challenger(store, "AUV-01", same, coefficients, dict(same["trials"]),
                                              store.trials.load, tolerance_deg=0.05, tolerance_nT=20.0)
    assert outcome == "published"  # the same coefficients are not worse than themselves
    other = dict(same, sensor_id="rm3100-b")
    outcome, comparison = champion_challenger(store, "AUV-01", other, coefficients, dict(same["trials"]),
                                              store.trials.load, tolerance_deg=0.05, tolerance_nT=20.0)
    assert outcome == "candidate" and "made for magnetometer rm3100-b" in comparison["summary"]
    assert (comparison["champion_sensor"], comparison["challenger_sensor"]) == ("default", "rm3100-b")
