"""Issue 15, items 1, 3, 4, 10 without Prefect: a fleet engineer's first-day mistakes answered
at once, in one line, creating nothing; one answer for unknown vehicles; token files; tables.

Every command runs as users run it (the installed ``magcal`` script in a subprocess); the
"before Prefect" checks run ``services.cli.main`` in a fresh interpreter and look at
``sys.modules`` afterwards.
"""

from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from service_helpers import MAGCAL, REPO, one_line_error

NO_STORE = "(set MAGCAL_HOME or --home)"


def run(*args, home=None, cwd=None, env=None, timeout=120):
    e = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_API", "MAGCAL_"))}
    if home is not None:
        e["MAGCAL_HOME"] = str(home)
    e.update(env or {})
    command = [str(MAGCAL)] if MAGCAL.exists() else [sys.executable, "-m", "services.cli"]
    return subprocess.run(command + [str(a) for a in args], capture_output=True, text=True, env=e,
                          cwd=cwd or REPO, timeout=timeout)


@pytest.fixture(scope="module")
def day_one(tmp_path_factory):
    """A store holding AUV-01's spin test and out-and-back run (ingested, not calibrated), a
    mission of AUV-02 (so AUV-02 is known but has no calibration trials), and a published
    version of AUV-01 stored directly (so `fleet` has an age to show)."""
    from calibration.method import calibrate
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv
    from storage.store import Store

    folder = tmp_path_factory.mktemp("first-day")
    home = folder / "home"
    sims = simulate_fleet_vehicle("AUV-01", seed=6)
    files = {}
    for kind, sim in zip(("calibration", "out_and_back", "validation"), sims):
        files[kind] = folder / f"{kind}.csv"
        write_trial_csv(files[kind], sim.trial)
    trials = {}
    for kind in ("calibration", "out_and_back"):
        proc = run("ingest", files[kind], "--vehicle", "AUV-01", "--kind", kind, "--json", home=home)
        assert proc.returncode == 0, proc.stderr
        trials[kind] = json.loads(proc.stdout)["trial"]["trial_id"]
    proc = run("ingest", files["validation"], "--vehicle", "AUV-02", "--kind", "mission", "--json", home=home)
    assert proc.returncode == 0, proc.stderr
    trials["mission"] = json.loads(proc.stdout)["trial"]["trial_id"]
    store = Store.open(home)
    result = calibrate(store.trials.load(trials["calibration"]), store.trials.load(trials["out_and_back"]))
    store.versions.add("AUV-01", result.document(vehicle_id="AUV-01", trials={k: trials[k] for k in
                                                                             ("calibration", "out_and_back")}),
                      status="published", reasons=[])
    store.versions.add("AUV-01", dict(result.document(vehicle_id="AUV-01", trials={}), bias=[0.0, 0.0, 0.0]),
                      status="rejected",
                      reasons=[{"code": "validation_heading_rms", "message": "heading RMS 2.4 deg exceeds 2 deg"},
                               {"code": "swing_residual", "message": "swing residual 3 deg"}])
    return {"home": home, "files": files, "trials": trials, "folder": folder}


# The first test of the module, right after day_one stored its version: "0.0 h" is an age under
# 3 minutes, which the module's later tests (dozens of commands) would outlast on a loaded machine.
def test_fleet_table(day_one):
    text = run("fleet", home=day_one["home"]).stdout
    header, *rows = text.splitlines()
    assert "age" in header and "age_days" not in header and "e-0" not in text
    auv01 = next(r for r in rows if r.startswith("AUV-01"))
    assert " 0.0 h " in auv01


# ---- item 4: no invented stores ----------------------------------------------------------------

READ_COMMANDS = [
    ["history", "--vehicle", "AUV-01"], ["fleet"], ["coefficients", "--vehicle", "AUV-01"],
    ["apply", "--vehicle", "AUV-01", "{file}", "-o", "{out}"], ["report", "--fleet", "-o", "{out}"],
    ["report", "--vehicle", "AUV-01", "-o", "{out}"], ["token", "list"], ["token", "revoke", "tok_0123456789ab"],
    ["keys", "public"], ["calibrate", "--vehicle", "AUV-01"],
    ["token", "create", "--role", "vehicle", "--vehicle", "AUV-01"],
]


@pytest.mark.parametrize("command", READ_COMMANDS, ids=lambda c: " ".join(c[:2]))
def test_read_commands_without_a_store_refuse_and_create_nothing(tmp_path, day_one, command):
    home = tmp_path / "typo-home"
    args = [a.format(file=day_one["files"]["validation"], out=tmp_path / "out.x") for a in command]
    line = one_line_error(run(*args, "--home", home))
    assert f"no store at {home} {NO_STORE}" in line
    assert not home.exists() and not (tmp_path / "out.x").exists()


def test_a_forgotten_home_creates_no_magcal_data_folder(tmp_path):
    for command in (["fleet"], ["history", "--vehicle", "AUV-01"]):
        line = one_line_error(run(*command, cwd=tmp_path))
        assert f"no store at {tmp_path / 'magcal-data'} {NO_STORE}" in line
    assert list(tmp_path.iterdir()) == []


def test_a_writing_command_creates_the_store_and_says_so(tmp_path, day_one):
    home = tmp_path / "new-home"
    proc = run("ingest", day_one["files"]["calibration"], "--vehicle", "AUV-05", "--kind", "calibration",
               "--home", home)
    assert proc.returncode == 0, proc.stderr
    assert f"created a new store at {home}" in proc.stderr and (home / "catalog.duckdb").is_file()
    again = run("ingest", day_one["files"]["out_and_back"], "--vehicle", "AUV-05", "--kind", "out_and_back",
                "--home", home)
    assert again.returncode == 0 and "created a new store" not in again.stderr


# ---- item 4: one answer for unknown vehicles ----------------------------------------------------

VEHICLE_COMMANDS = [
    ["history", "--vehicle", "{v}"], ["coefficients", "--vehicle", "{v}"],
    ["coefficients", "--vehicle", "{v}", "--version", "1"],
    ["apply", "--vehicle", "{v}", "{file}", "-o", "{out}"], ["report", "--vehicle", "{v}", "-o", "{out}"],
    ["calibrate", "--vehicle", "{v}"], ["token", "create", "--role", "vehicle", "--vehicle", "{v}"],
]


@pytest.mark.parametrize("typed, hint", [("auv-01", "did you mean AUV-01?"), ("AUV-1", "did you mean AUV-01?"),
                                         ("ZZ-9000", "known: AUV-01, AUV-02")])
def test_every_vehicle_command_answers_an_unknown_id_the_same_way(tmp_path, day_one, typed, hint):
    lines = set()
    for command in VEHICLE_COMMANDS:
        args = [a.format(v=typed, file=day_one["files"]["validation"], out=tmp_path / "out.x") for a in command]
        line = one_line_error(run(*args, home=day_one["home"]))
        lines.add(line.split("; a token for a vehicle")[0])  # token create adds how to go ahead anyway
    assert lines == {f"magcal: error: no vehicle {typed} in the store at {day_one['home']} ({hint})"}
    assert not (tmp_path / "out.x").exists()


def test_a_vehicle_token_for_an_unknown_vehicle_needs_the_flag(tmp_path, day_one):
    line = one_line_error(run("token", "create", "--role", "vehicle", "--vehicle", "AUV-77", home=day_one["home"]))
    assert "--allow-unknown-vehicle" in line
    proc = run("token", "create", "--role", "vehicle", "--vehicle", "AUV-77", "--allow-unknown-vehicle",
               "--output", tmp_path / "t77", home=day_one["home"])
    assert proc.returncode == 0, proc.stderr
    listed = json.loads(run("token", "list", "--json", home=day_one["home"]).stdout)
    assert any(t["vehicle_id"] == "AUV-77" and t["active"] for t in listed)


# ---- item 1: flow commands refuse before Prefect -----------------------------------------------

def _main_in_fresh_interpreter(args: list[str]) -> subprocess.CompletedProcess:
    code = (f"import sys; from services.cli import main; rc = main({args!r}); "
            "print('prefect imported' if 'prefect' in sys.modules else 'no prefect'); print('rc', rc)")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_API", "MAGCAL_"))}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, env=env,
                          timeout=120)


@pytest.mark.parametrize("vehicle, extra, expected", [
    ("AUV-02", [], "vehicle AUV-02 has no calibration and no out_and_back trial; ingest one before calibrating"),
    ("AUV-01", ["--calibration-trial", "t_0123456789abcdef"], "--calibration-trial: no trial t_0123456789abcdef"),
    ("AUV-01", ["--out-and-back-trial", "{calibration}"], "is a calibration trial, not a out_and_back trial"),
    ("AUV-01", ["--validation-trial", "{mission}"], "belongs to vehicle AUV-02, not AUV-01"),
    ("AUV-01", ["--validation-trial", "nonsense"], "trial id 'nonsense' is not a trial id"),
    ("auv-01", [], "no vehicle auv-01 in the store"),
])
def test_calibrate_refuses_in_one_line_before_prefect(day_one, vehicle, extra, expected):
    extra = [a.format(**day_one["trials"]) for a in extra]
    args = ["calibrate", "--vehicle", vehicle, *extra, "--home", str(day_one["home"])]
    proc = _main_in_fresh_interpreter(args)
    assert "no prefect" in proc.stdout and "rc 2" in proc.stdout, (proc.stdout, proc.stderr)
    lines = [l for l in proc.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("magcal: error: ") and expected in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_ingest_process_and_watch_refuse_before_prefect(tmp_path, day_one):
    for args in (["ingest", str(tmp_path / "missing.csv"), "--vehicle", "AUV-01", "--kind", "calibration",
                  "--process"],
                 ["ingest", str(day_one["files"]["calibration"]), "--vehicle", "../x", "--kind", "calibration",
                  "--process"],
                 ["watch", str(tmp_path / "no-inbox"), "--once"]):
        proc = _main_in_fresh_interpreter(args + ["--home", str(day_one["home"])])
        assert "no prefect" in proc.stdout and "rc 2" in proc.stdout, (args, proc.stdout, proc.stderr)
        lines = [l for l in proc.stderr.splitlines() if l.strip()]
        assert len(lines) == 1 and lines[0].startswith("magcal: error: "), proc.stderr


def test_verbose_shows_the_traceback_of_a_refusal(day_one):
    proc = run("calibrate", "--vehicle", "AUV-02", "-v", home=day_one["home"])
    assert proc.returncode == 2 and "Traceback" in proc.stderr
    assert proc.stderr.rstrip().splitlines()[-1].startswith("magcal: error: vehicle AUV-02 has no calibration")
    env_proc = run("calibrate", "--vehicle", "AUV-02", home=day_one["home"], env={"MAGCAL_LOG_LEVEL": "DEBUG"})
    assert env_proc.returncode == 2 and "Traceback" in env_proc.stderr


def test_a_real_bug_shows_its_traceback_and_an_expected_refusal_does_not(capsys):
    from services.cli.exits import EXIT_USAGE, NoStoreError, error_exit

    assert error_exit(NoStoreError("no store at /x (set MAGCAL_HOME or --home)"), verbose=False) == EXIT_USAGE
    err = capsys.readouterr().err
    assert err == "magcal: error: no store at /x (set MAGCAL_HOME or --home)\n"
    try:
        {}["missing"]
    except KeyError as e:
        assert error_exit(e, verbose=False) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "Traceback" in err and "KeyError" in err and err.rstrip().splitlines()[-1].startswith("magcal: error: KeyError")


# test_suggestions moved to tests/storage/test_vehicle_ids.py with suggest_vehicle (issue 26 item 6).


# ---- item 3: token files -----------------------------------------------------------------------

def test_token_create_output_writes_the_secret_alone(tmp_path, day_one):
    from storage.store import Store, hash_secret

    path = tmp_path / "token"
    proc = run("token", "create", "--role", "vehicle", "--vehicle", "AUV-01", "--output", path, home=day_one["home"])
    assert proc.returncode == 0, proc.stderr
    data = path.read_text()
    secret = data.strip()
    assert data == secret + "\n" and secret.startswith("mc_") and "\n" not in secret
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert secret not in proc.stdout and secret not in proc.stderr
    snapshot = Store.open(day_one["home"]).tokens.read_snapshot()["tokens"]
    assert snapshot[hash_secret(secret)]["vehicle_id"] == "AUV-01"
    # --json says where, not what
    proc = run("token", "create", "--role", "engineer", "--output", tmp_path / "eng", "--json", home=day_one["home"])
    out = json.loads(proc.stdout)
    assert "secret" not in out and out["secret_file"] == str(tmp_path / "eng")
    # never overwritten
    line = one_line_error(run("token", "create", "--role", "engineer", "--output", path, home=day_one["home"]))
    assert "exists already" in line and path.read_text() == data


def test_vehicle_sync_refuses_a_token_file_of_several_lines(tmp_path, day_one):
    from storage.store import Store
    token_id, secret = Store.open(day_one["home"]).tokens.create("vehicle", vehicle_id="AUV-01")
    pem = tmp_path / "public.pem"
    pem.write_text(json.loads(run("keys", "public", "--json", home=day_one["home"]).stdout)["public_key_pem"])
    bad = tmp_path / "token"
    bad.write_text(f"token {token_id} (vehicle AUV-01)\n{secret}\nthe secret is shown only now: keep it\n")
    proc = run("vehicle-sync", "--url", "http://127.0.0.1:9", "--vehicle", "AUV-01", "--token-file", bad,
               "--public-key", pem, "--cache", tmp_path / "cache", "--timeout", "2")
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert f"token file {bad} holds 3 non-empty lines" in proc.stderr and "--output" in proc.stderr
    assert secret not in proc.stdout + proc.stderr and "Traceback" not in proc.stderr
    # A token with a space inside (pasted with something else) is refused without quoting it.
    proc = run("vehicle-sync", "--url", "http://127.0.0.1:9", "--vehicle", "AUV-01", "--token", f"{secret} x",
               "--public-key", pem, "--cache", tmp_path / "cache", "--timeout", "2")
    assert proc.returncode == 2 and secret not in proc.stdout + proc.stderr
    # The first line of a file with a trailing blank line is the token.
    from vehicle.client import read_token_file
    good = tmp_path / "good"
    good.write_text(f"{secret}\n\n")
    assert read_token_file(good) == secret


# ---- item 10: tables people read ---------------------------------------------------------------

def test_fleet_shows_ages_in_hours_or_days():
    from services.cli.text import age_text
    assert age_text(6.511e-05) == "0.0 h" and age_text(0.25) == "6.0 h" and age_text(1.99) == "47.8 h"
    assert age_text(2.0) == "2.0 d" and age_text(12.34) == "12.3 d" and age_text(None) == ""


def test_history_columns_have_one_meaning(day_one):
    text = run("history", "--vehicle", "AUV-01", home=day_one["home"]).stdout
    lines = text.splitlines()
    header = lines[1]
    status_at = header.index("status")
    run_at = header.index("run_id")
    for line in lines[2:]:
        status = line[status_at:run_at].strip()
        assert status in ("", "published", "rejected", "superseded", "succeeded", "failed", "running", "ok",
                          "flagged"), line
        assert "[]" not in line and '["' not in line
    ingested = [l for l in lines if "trial_ingested" in l]
    assert len(ingested) == 2 and all("trial from" in l for l in ingested)
    rejected = next(l for l in lines if "version_created" in l and "rejected" in l)
    assert "heading RMS 2.4 deg exceeds 2 deg; swing residual 3 deg" in rejected


def test_config_descriptions_are_not_cut():
    from config.settings import settings_table
    text = run("config").stdout
    assert "..." not in text
    for _, _, description in settings_table():
        assert description in text


def test_ingest_refuses_a_case_variant_of_a_known_vehicle_and_names_a_new_one(tmp_path, day_one):
    line = one_line_error(run("ingest", day_one["files"]["validation"], "--vehicle", "auv-01", "--kind", "mission",
                              home=day_one["home"]))
    assert "no vehicle auv-01 in the store" in line and "did you mean AUV-01?" in line
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv
    write_trial_csv(tmp_path / "other.csv", simulate_fleet_vehicle("AUV-09", seed=21).validation.trial)
    proc = run("ingest", tmp_path / "other.csv", "--vehicle", "AUV-09", "--kind", "mission", home=day_one["home"])
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"^magcal: new vehicle AUV-09 \(the store knew \d: AUV-01, AUV-02", proc.stderr, re.M), proc.stderr
    again = run("ingest", tmp_path / "other.csv", "--vehicle", "AUV-09", "--kind", "mission", home=day_one["home"])
    assert again.returncode == 0 and "new vehicle" not in again.stderr


def test_ingest_of_an_id_one_edit_from_a_known_vehicle_asks_for_new_vehicle(tmp_path, day_one):
    """Issue 27: AUV-022 beside AUV-02 is refused in one line, nothing stored; --new-vehicle creates it."""
    import shutil

    from storage.store import Store

    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv

    home = shutil.copytree(day_one["home"], tmp_path / "home")  # the module's store stays as it is
    write_trial_csv(tmp_path / "mission.csv", simulate_fleet_vehicle("AUV-022", seed=22).validation.trial)
    before = Store.open(home).list_vehicles()
    proc = run("ingest", tmp_path / "mission.csv", "--vehicle", "AUV-022", "--kind", "mission", home=home)
    line = one_line_error(proc)
    assert "no vehicle AUV-022 in the store, and it is one edit from the known AUV-02" in line
    assert "--new-vehicle" in line
    assert Store.open(home).list_vehicles() == before
    proc = run("ingest", tmp_path / "mission.csv", "--vehicle", "AUV-022", "--new-vehicle", "--kind", "mission",
               home=home)
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"^magcal: new vehicle AUV-022 ", proc.stderr, re.M), proc.stderr
    assert "AUV-022" in [v["vehicle_id"] for v in Store.open(home).list_vehicles()]
