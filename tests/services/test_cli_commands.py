"""magcal publish, rollback, trials, runs, simulate, and help text on every option (issue 15 item 9).

Run as users run them: the installed ``magcal`` script in a subprocess, on seeded stores
(AUV-01: v1 superseded, v2 published, v3 rejected; AUV-02: v1 published) — no Prefect.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from service_helpers import REPO, copy_seed, magcal, make_client, one_line_error


def _statuses(store, vehicle_id="AUV-01") -> dict:
    return {v["version"]: v["status"] for v in store.versions.list(vehicle_id)}


def _audit_story(entries) -> list[tuple]:
    """The audit log without who and when: what a CLI and an API action must share."""
    return [(e["action"], e["vehicle_id"], e["version"], e["previous_version"], e["reason"]) for e in entries]


# ---- publish / rollback ---------------------------------------------------------------------

def test_publish_is_audited_exactly_like_the_api(fresh, tmp_path, template):
    from storage.store import Store

    proc = magcal("publish", "--vehicle", "AUV-01", "--version", "3", "--reason", "reviewed: calm water, gate too tight",
                  "--json", home=fresh.home, check=0)
    doc = json.loads(proc.stdout)
    assert doc["version"] == 3 and doc["status"] == "published"
    store = Store.open(fresh.home)
    assert _statuses(store) == {1: "superseded", 2: "superseded", 3: "published"}
    assert json.loads((fresh.home / "published" / "AUV-01.json").read_text())["version"] == 3
    cli_entry = store.versions.audit_log("AUV-01")[-1]
    assert cli_entry["actor"].endswith("(cli)") and "@" in cli_entry["actor"]

    other = copy_seed(template, tmp_path / "api-home")
    with make_client(other) as client:
        r = client.post("/v1/vehicles/AUV-01/coefficients/3/publish", headers=other.auth("engineer"),
                        json={"reason": "reviewed: calm water, gate too tight"})
        assert r.status_code == 200, r.text
    api_store = Store.open(other.home)
    assert _statuses(api_store) == _statuses(store)
    assert _audit_story(api_store.versions.audit_log("AUV-01")) == _audit_story(store.versions.audit_log("AUV-01"))
    assert _audit_story([cli_entry]) == [("publish_reviewed", "AUV-01", 3, 2, "reviewed: calm water, gate too tight")]


def test_rollback_returns_to_the_version_published_before(fresh):
    from storage.store import Store

    proc = magcal("rollback", "--vehicle", "AUV-01", "--reason", "v2 heads 3 deg off on the mission", home=fresh.home,
                  check=0)
    assert "AUV-01 version 1 is now published (was v2)" in proc.stdout
    store = Store.open(fresh.home)
    assert _statuses(store) == {1: "published", 2: "superseded", 3: "rejected"}
    last = store.versions.audit_log("AUV-01")[-1]
    assert _audit_story([last]) == [("rollback", "AUV-01", 1, 2, "v2 heads 3 deg off on the mission")]
    assert json.loads((fresh.home / "published" / "AUV-01.json").read_text())["version"] == 1
    # Nothing older than v1 was ever published: a second roll-back is refused in one line.
    error = one_line_error(magcal("rollback", "--vehicle", "AUV-01", "--reason", "again", home=fresh.home))
    assert "no earlier published version to roll back to (v1 is published)" in error
    # --to-version past the published version moves forward: a publish, not a roll-back (issue 27).
    proc = magcal("rollback", "--vehicle", "AUV-01", "--to-version", "2", "--reason", "back to v2", home=fresh.home,
                  check=0)
    assert "AUV-01 version 2 is now published (was v1) — publish, audited: back to v2" in proc.stdout
    assert _statuses(store) == {1: "superseded", 2: "published", 3: "rejected"}
    assert _audit_story(store.versions.audit_log("AUV-01")[-1:]) == [("publish", "AUV-01", 2, 1, "back to v2")]


def test_vehicle_remove_is_audited_and_refused_while_the_vehicle_is_in_service(fresh, tmp_path):
    """Issue 27: ``magcal vehicle remove`` takes away a vehicle made by mistake, in one audited
    line; a vehicle with published coefficients is refused in one line and keeps everything."""
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv
    from storage.store import Store

    before = Store.open(fresh.home).versions.list("AUV-02")
    error = one_line_error(magcal("vehicle", "remove", "AUV-02", "--reason", "x", home=fresh.home))
    assert "vehicle AUV-02 has published coefficients (v1): a vehicle in service is not removed" in error
    assert Store.open(fresh.home).versions.list("AUV-02") == before
    assert "no vehicle AUV-99 in the store" in one_line_error(
        magcal("vehicle", "remove", "AUV-99", "--reason", "x", home=fresh.home))

    write_trial_csv(tmp_path / "mission.csv", simulate_fleet_vehicle("AUV-022", seed=9).validation.trial)
    magcal("ingest", tmp_path / "mission.csv", "--vehicle", "AUV-022", "--new-vehicle", "--kind", "mission",
           home=fresh.home, check=0)
    proc = magcal("vehicle", "remove", "AUV-022", "--reason", "typo of AUV-02", home=fresh.home, check=0)
    assert proc.stdout.startswith("vehicle AUV-022 removed: 1 trial(s), 0 run(s)"), proc.stdout
    store = Store.open(fresh.home)
    assert "AUV-022" not in [v["vehicle_id"] for v in store.list_vehicles()]
    entry = store.versions.audit_log("AUV-022")[-1]
    assert entry["action"] == "remove_vehicle" and entry["actor"].endswith("(cli)") and entry["reason"] == "typo of AUV-02"


@pytest.mark.parametrize("args, message", [
    (["publish", "--vehicle", "AUV-01", "--version", "2", "--reason", "x"], "already the published one"),
    (["publish", "--vehicle", "AUV-01", "--version", "1", "--reason", "x"], "use rollback"),
    (["publish", "--vehicle", "AUV-01", "--version", "9", "--reason", "x"], "has no coefficient version 9"),
    (["publish", "--vehicle", "AUV-01", "--version", "3", "--reason", "  "], "needs a reason"),
    (["rollback", "--vehicle", "auv-01", "--reason", "x"], "no vehicle auv-01 in the store at"),
])
def test_refusals_are_one_line_and_change_nothing(fresh, args, message):
    from storage.store import Store

    before = Store.open(fresh.home).versions.audit_log("AUV-01")
    error = one_line_error(magcal(*args, home=fresh.home))
    assert message in error
    assert Store.open(fresh.home).versions.audit_log("AUV-01") == before


def test_unknown_vehicle_suggests_the_known_one(seeded):
    error = one_line_error(magcal("trials", "--vehicle", "auv-01", home=seeded.home))
    assert error.endswith("(did you mean AUV-01?)")


# ---- trials / runs --------------------------------------------------------------------------

def test_trials_lists_newest_first_with_filters(seeded):
    data = json.loads(magcal("trials", "--json", home=seeded.home, check=0).stdout)
    assert data["count"] == 3
    assert [t["kind"] for t in data["data"]] == ["validation", "out_and_back", "calibration"]
    assert {t["trial_id"] for t in data["data"]} == set(seeded.trial_ids.values())
    only = json.loads(magcal("trials", "--vehicle", "AUV-01", "--kind", "out_and_back", "--json",
                             home=seeded.home, check=0).stdout)
    assert [t["trial_id"] for t in only["data"]] == [seeded.trial_ids["out_and_back"]]
    none = json.loads(magcal("trials", "--until", "2000-01-01", "--json", home=seeded.home, check=0).stdout)
    assert none == {"data": [], "count": 0}
    text = magcal("trials", "--limit", "1", home=seeded.home, check=0).stdout
    assert text.splitlines()[0].split() == ["trial_id", "vehicle_id", "kind", "start_time", "n_rows", "units",
                                            "source_name"]
    assert seeded.trial_ids["validation"] in text and "(showing the newest 1 of 3; --limit N for more)" in text
    error = one_line_error(magcal("trials", "--since", "yesterday", home=seeded.home))
    assert "since must be an ISO-8601 time" in error


def test_runs_lists_the_run(seeded):
    data = json.loads(magcal("runs", "--vehicle", "AUV-01", "--json", home=seeded.home, check=0).stdout)
    assert data["count"] == 1 and data["data"][0]["run_id"] == seeded.run_id
    assert data["data"][0]["status"] == "succeeded" and data["data"][0]["version"] == 2
    text = magcal("runs", home=seeded.home, check=0).stdout
    assert seeded.run_id in text and "succeeded" in text
    assert json.loads(magcal("runs", "--status", "rejected", "--json", home=seeded.home, check=0).stdout)["count"] == 0


# ---- simulate -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def sample_set(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sample")
    proc = magcal("simulate", "--scenario", "axis-aligned", "-o", folder, "--json", check=0)
    return folder, json.loads(proc.stdout)


def test_simulate_writes_a_complete_sample_set(sample_set):
    folder, manifest = sample_set
    names = {"spin.csv", "run.csv", "survey.csv", "survey.BIN", "mission.csv", "truth.json"}
    assert names <= {p.name for p in folder.iterdir()}
    assert {n: f["kind"] for n, f in manifest["files"].items()} == {
        "spin.csv": "calibration", "run.csv": "out_and_back", "survey.BIN": "validation",
        "survey.csv": "validation", "mission.csv": "mission"}
    truth = json.loads((folder / "truth.json").read_text())
    assert truth["units"] == "mG" and np.mean(truth["truth"]["scale_mG_per_nT"]) == pytest.approx(0.01)
    # The same seed gives the same bytes.
    again = folder.parent / "again"
    magcal("simulate", "-o", again, check=0)
    for name in ("spin.csv", "survey.BIN"):
        assert (again / name).read_bytes() == (folder / name).read_bytes()


def test_the_bin_reads_back_as_the_csv_survey(sample_set, tmp_path):
    """The .BIN's samples are the CSV's, to the log's int16 mG, with the onboard offsets undone."""
    from storage.store import Store
    from storage.formats import ingest_path

    folder, manifest = sample_set
    store = Store.open(tmp_path / "home")
    rec_bin = ingest_path(store, folder / "survey.BIN", vehicle_id="AUV-01", kind="validation")
    rec_csv = ingest_path(store, folder / "survey.csv", vehicle_id="AUV-01", kind="validation", units="mG")
    assert rec_bin.units == "mG" and rec_bin.n_rows == rec_csv.n_rows
    md = rec_bin.metadata
    assert md["time_source"] == "gps_week_ms" and md["field_check"]["status"] == "plausible"
    assert md["onboard_offsets_mG"] == pytest.approx(manifest["onboard_offsets_mG"])
    a, b = store.trials.load(rec_bin.trial_id), store.trials.load(rec_csv.trial_id)
    np.testing.assert_allclose(a.time_s, b.time_s, atol=2e-6)
    # load_trial hands the numerics nT: the log's int16 mG is 100 nT, so rounding is within 51 nT.
    assert a.units == b.units == "nT"
    np.testing.assert_allclose(a.mag, b.mag, atol=0.51 * 100)
    np.testing.assert_allclose(a.roll_deg, b.roll_deg, atol=0.006)
    np.testing.assert_array_equal(a.gps_valid, b.gps_valid)
    fix = b.gps_valid & np.isfinite(b.gps_course_deg)
    np.testing.assert_allclose(a.lat_deg[fix], b.lat_deg[fix], atol=1e-7)
    assert np.abs((a.gps_course_deg[fix] - b.gps_course_deg[fix] + 180) % 360 - 180).max() < 1e-3
    np.testing.assert_allclose(a.depth_m, b.depth_m, atol=1e-3)


def test_simulate_refuses_an_unknown_scenario(tmp_path):
    proc = magcal("simulate", "--scenario", "titanium", "-o", tmp_path / "x")
    assert proc.returncode == 2 and "invalid choice: 'titanium'" in proc.stderr
    assert not (tmp_path / "x").exists()


# ---- help -----------------------------------------------------------------------------------

def test_every_option_of_every_command_has_help_text():
    from services.cli import build_parser
    from services.cli.help import options_without_help

    assert options_without_help(build_parser()) == []


@pytest.mark.parametrize("command", ["history", "trials", "runs"])
def test_time_options_give_their_format(command):
    proc = magcal(command, "--help", check=0)
    flat = " ".join(proc.stdout.split())
    for option in ("--since SINCE", "--until UNTIL"):
        assert option in flat
    assert flat.count("ISO-8601 UTC, e.g. 2026-01-31 or 2026-01-31T12:00:00Z") == 2


@pytest.mark.parametrize("argv", [["trials"], ["runs"], ["trials", "--ids"], ["runs", "--json"]])
def test_listing_commands_do_not_import_prefect(seeded, argv):
    code = ("import sys; from services.cli import main; rc = main(sys.argv[1:]); "
            "assert 'prefect' not in sys.modules, 'prefect imported'; raise SystemExit(rc)")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    env["MAGCAL_HOME"] = str(seeded.home)
    proc = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, env=env, cwd=REPO,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
