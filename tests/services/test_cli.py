"""The magcal command line, run as users run it: the installed ``magcal`` script in a subprocess.

The store is prepared without Prefect (the numerics called directly, the version stored with
the store's API); the quick commands must not import Prefect. ``magcal calibrate`` against a
Prefect server is tested in tests/pipelines/test_server.py.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from service_helpers import REPO, magcal, one_line_error


@pytest.fixture(scope="module")
def cli_store(tmp_path_factory):
    """A store with AUV-01's simulated logs ingested through the CLI and a published version."""
    from calibration.method import calibrate
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv
    from storage.store import Store

    folder = tmp_path_factory.mktemp("cli")
    home = folder / "home"
    sims = simulate_fleet_vehicle("AUV-01", seed=6)
    files = {}
    for kind, sim in zip(("calibration", "out_and_back", "validation"), sims):
        files[kind] = folder / f"{kind}.csv"
        write_trial_csv(files[kind], sim.trial)
    ingested = {}
    for kind, path in files.items():
        proc = magcal("ingest", path, "--vehicle", "AUV-01", "--kind", kind, "--json", "--home", home, check=0)
        ingested[kind] = json.loads(proc.stdout)["trial"]
    store = Store.open(home)
    result = calibrate(*(store.trials.load(ingested[k]["trial_id"]) for k in ("calibration", "out_and_back", "validation")))
    trials = {k: v["trial_id"] for k, v in ingested.items()}
    store.versions.add("AUV-01", result.document(vehicle_id="AUV-01", trials=trials), status="published")
    return {"home": home, "files": files, "trials": ingested, "sims": sims, "folder": folder}


def test_ingest_reports_the_trial(cli_store):
    rec = cli_store["trials"]["calibration"]
    assert rec["kind"] == "calibration" and rec["created"] and rec["n_rows"] == cli_store["sims"].calibration.trial.n_samples
    again = magcal("ingest", cli_store["files"]["calibration"], "--vehicle", "AUV-01", "--kind", "calibration",
                   "--home", cli_store["home"], check=0)
    assert "already stored" in again.stdout


def test_coefficients_json(cli_store):
    proc = magcal("coefficients", "--vehicle", "AUV-01", "--json", home=cli_store["home"], check=0)
    doc = json.loads(proc.stdout)
    assert doc["version"] == 1 and doc["status"] == "published" and doc["model"] == "axis-aligned"
    assert len(doc["bias"]) == 3 and set(doc["swing_rad"]) == set("ABCDE")
    assert doc["trials"]["validation"] == cli_store["trials"]["validation"]["trial_id"]


@pytest.mark.parametrize("command", [
    ["coefficients", "--vehicle", "AUV-01"], ["history", "--vehicle", "AUV-01"], ["fleet"],
    ["ingest", "{validation}", "--vehicle", "AUV-01", "--kind", "validation"], ["token", "list"], ["config"]])
def test_quick_commands_do_not_import_prefect(cli_store, command):
    args = [a.format(validation=cli_store["files"]["validation"]) for a in command] + ["--home", str(cli_store["home"])]
    code = (f"import sys; from services.cli import main; rc = main({args!r}); "
            "assert 'prefect' not in sys.modules, 'prefect imported'; print('rc', rc)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0 and "rc 0" in proc.stdout, proc.stderr


def test_history_and_fleet(cli_store):
    proc = magcal("history", "--vehicle", "AUV-01", "--json", home=cli_store["home"], check=0)
    history = json.loads(proc.stdout)
    events = [e["event"] for e in history["events"]]
    assert events.count("trial_ingested") == 3 and "version_created" in events
    text = magcal("history", "--vehicle", "AUV-01", home=cli_store["home"], check=0).stdout
    assert "History of AUV-01" in text and "version_created" in text
    fleet = json.loads(magcal("fleet", "--json", home=cli_store["home"], check=0).stdout)
    assert [v["vehicle_id"] for v in fleet] == ["AUV-01"] and fleet[0]["current_version"] == 1
    assert "AUV-01" in magcal("fleet", home=cli_store["home"], check=0).stdout


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_apply_adds_the_six_columns(cli_store, suffix):
    out = cli_store["folder"] / f"applied{suffix}"
    proc = magcal("apply", "--vehicle", "AUV-01", cli_store["files"]["validation"], "-o", out, "--json",
                  home=cli_store["home"], check=0)
    assert json.loads(proc.stdout)["rows"] == cli_store["sims"].validation.trial.n_samples
    if suffix == ".csv":
        with open(out, newline="") as f:
            rows = list(csv.DictReader(f))
        cols = {k: [float(r[k]) for r in rows] for k in ("field_total_nT", "heading_deg", "heading_mag_deg", "field_x_nT")}
        assert "mag_x" in rows[0] and "field_y_nT" in rows[0] and "field_z_nT" in rows[0]
    else:
        table = pq.read_table(out)
        cols = {k: table.column(k).to_pylist() for k in ("field_total_nT", "heading_deg", "heading_mag_deg", "field_x_nT")}
    assert len(cols["heading_deg"]) == cli_store["sims"].validation.trial.n_samples
    assert all(0.0 <= h < 360.0 for h in cols["heading_deg"]) and all(0.0 <= h < 360.0 for h in cols["heading_mag_deg"])
    total = sorted(cols["field_total_nT"])
    assert 47000 < total[len(total) // 2] < 50500  # |H| near the site's ≈ 48.7 µT
    truth = cli_store["sims"].validation.true_heading_deg
    err = [((h - t + 180) % 360) - 180 for h, t in zip(cols["heading_deg"], truth)]
    assert (sum(e * e for e in err) / len(err)) ** 0.5 < 0.3


def test_error_one_liners(cli_store, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,mag_x,mag_y,mag_z,roll_deg,pitch_deg,lat_deg,lon_deg\n1.0,abc,2,3,0,0,36.5,49.7\n")
    line = one_line_error(magcal("ingest", bad, "--vehicle", "AUV-01", "--kind", "mission", home=cli_store["home"]))
    assert "mag_x" in line and "bad.csv" in line
    line = one_line_error(magcal("coefficients", "--vehicle", "AUV-99", home=cli_store["home"]))
    assert "AUV-99" in line
    one_line_error(magcal("coefficients", "--vehicle", "../etc", home=cli_store["home"]))
    one_line_error(magcal("ingest", tmp_path / "missing.csv", "--vehicle", "AUV-01", "--kind", "mission",
                          home=cli_store["home"]))
    one_line_error(magcal("apply", "--vehicle", "AUV-01", "--version", "42", cli_store["files"]["validation"], "-o",
                          tmp_path / "x.csv", home=cli_store["home"]))
    one_line_error(magcal("report", "run_0123456789abcdef", "-o", tmp_path / "r.html", home=cli_store["home"]))
    assert magcal("nonsense", home=cli_store["home"]).returncode == 2  # argparse's usage error


def test_apply_refuses_an_unknown_model(cli_store, tmp_path):
    from storage.store import Store
    home = tmp_path / "home"
    store = Store.open(home)
    doc = dict(Store.open(cli_store["home"]).versions.latest_published("AUV-01"), model="tensor-42")
    for k in ("version", "status", "created_at", "vehicle_id"):
        doc.pop(k)
    # The store refuses such a document itself now (calibration.document, issue 14 item 6) …
    from storage import InvalidDocumentError
    with pytest.raises(InvalidDocumentError, match="tensor-42"):
        store.versions.add("AUV-07", doc, status="published")
    # … so apply is shown one that got into the catalog anyway (written by other means).
    store.versions.add("AUV-07", dict(doc, model="axis-aligned"), status="published")
    with store._catalog.exclusive() as con:
        con.execute("UPDATE coefficient_versions SET document = ? WHERE vehicle_id = 'AUV-07'",
                    [json.dumps(dict(doc, vehicle_id="AUV-07", version=1, status="published"), sort_keys=True)])
    line = one_line_error(magcal("apply", "--vehicle", "AUV-07", cli_store["files"]["validation"], "-o",
                                 tmp_path / "x.csv", home=home))
    assert "tensor-42" in line and "refus" in line
    assert not (tmp_path / "x.csv").exists()


def test_tokens(cli_store):
    created = json.loads(magcal("token", "create", "--role", "vehicle", "--vehicle", "AUV-01", "--json",
                                home=cli_store["home"], check=0).stdout)
    assert created["secret"].startswith("mc_") and created["token_id"].startswith("tok_")
    listed = json.loads(magcal("token", "list", "--json", home=cli_store["home"], check=0).stdout)
    assert any(t["token_id"] == created["token_id"] and t["active"] for t in listed)
    assert all("secret" not in t for t in listed)
    magcal("token", "revoke", created["token_id"], home=cli_store["home"], check=0)
    listed = json.loads(magcal("token", "list", "--json", home=cli_store["home"], check=0).stdout)
    assert not next(t for t in listed if t["token_id"] == created["token_id"])["active"]
    one_line_error(magcal("token", "create", "--role", "vehicle", home=cli_store["home"]))


def test_config_lists_settings(cli_store):
    data = json.loads(magcal("config", "--json", check=0).stdout)
    names = {row["variable"] for row in data["settings"]}
    assert {"MAGCAL_HOME", "MAGCAL_TOLERANCE_NT"} <= names


def test_reports(cli_store, tmp_path):
    out = tmp_path / "fleet.html"
    magcal("report", "--fleet", "-o", out, home=cli_store["home"], check=0)
    assert out.read_text().lstrip().lower().startswith("<!doctype html")
    out = tmp_path / "history.html"
    magcal("report", "--vehicle", "AUV-01", "-o", out, home=cli_store["home"], check=0)
    assert "AUV-01" in out.read_text()
