"""The analytics views (issue 29, docs/queries.md) on both catalog backends: what each answers.

On the DuckDB file they are read from the analytics copy the last commit published; on
PostgreSQL from the catalog read through the driver when the query runs. Either way the same
names, columns and numbers, and never a token.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import duckdb

from calibration.record import StepRecord
import numpy as np
import pytest

from storage_helpers import REPO, document, trial_columns, write_csv


def _fleet(store, tmp_path):
    """AUV-01: a spin test in µT with two versions (v2 published from a run with steps and gates), a
    drift check; AUV-02: a spin test in counts, one version of its sensor 'aft' published."""
    columns = trial_columns(120, seed=5)
    # trial_columns reads the earth's field in mG (~490): in µT that is a tenth (ingest checks a
    # physical unit against the IGRF intensity, issue 24).
    columns = {**columns, **{c: columns[c] / 10.0 for c in ("mag_x", "mag_y", "mag_z")}}
    spin = store.trials.ingest_file(write_csv(tmp_path / "spin.csv", columns), vehicle_id="AUV-01",
                                    kind="calibration", units="uT")
    counts = store.trials.ingest_file(write_csv(tmp_path / "counts.csv", trial_columns(80, seed=6)),
                                      vehicle_id="AUV-02", kind="calibration")
    run_id = store.runs.create("AUV-01", inputs={"trials": {"calibration": spin.trial_id}}, parameters={})
    for step, seconds in (("load", 0.25), ("spin", 1.5), ("coefficients", 0.5)):
        store.runs.record_step(run_id, StepRecord(step, inputs={}, outputs={}, duration_s=seconds))
    gates = [{"name": "heading_rms", "passed": True, "code": "ok", "message": "1.2 deg <= 2 deg"},
             {"name": "coverage", "passed": False, "code": "coverage", "message": "210 deg < 300 deg"}]
    store.runs.finish(run_id, "succeeded", metrics={}, gates=gates)
    store.versions.add("AUV-01", document(), status="published")
    store.versions.add("AUV-01", document(bias=(1.0, 2.0, 3.0), quality={"validation": {"heading_rms_deg": 1.2}}),
                       status="published", run_id=run_id)
    store.versions.add("AUV-02", document(sensor_id="aft"), status="published")
    store.drift.record("AUV-01", spin.trial_id, 2, {"heading_rms_deg": 3.5}, True, [])
    token_id, secret = store.tokens.create("engineer", label="notebook")
    return {"spin": spin, "counts": counts, "columns": columns, "run_id": run_id, "secret": secret}


def test_the_views_answer_what_the_catalog_holds(store, tmp_path):
    fleet = _fleet(store, tmp_path)
    with store.analytics() as con:
        published = con.execute("SELECT vehicle_id, sensor_id, version, n_gates_failed FROM published "
                                "ORDER BY vehicle_id").fetchall()
        assert published == [("AUV-01", "default", 2, 1), ("AUV-02", "aft", 1, 0)]
        versions = con.execute("SELECT version, status, n_gates, json_extract(quality, '$.validation.heading_rms_deg')"
                               "::DOUBLE FROM versions WHERE vehicle_id = 'AUV-01' ORDER BY version").fetchall()
        assert versions == [(1, "superseded", 0, None), (2, "published", 2, 1.2)]
        gates = con.execute("SELECT [g.name FOR g IN gates] FROM versions WHERE version = 2 AND vehicle_id = 'AUV-01'"
                            ).fetchone()[0]
        assert gates == ["heading_rms", "coverage"]
        run = con.execute("SELECT status, n_steps, [s.step FOR s IN steps], list_sum([s.duration_s FOR s IN steps]) "
                          "FROM runs WHERE run_id = ?", [fleet["run_id"]]).fetchone()
        assert run == ("succeeded", 3, ["load", "spin", "coefficients"], pytest.approx(2.25))
        steps = con.execute("SELECT vehicle_id, seq, step FROM run_steps ORDER BY seq").fetchall()
        assert steps == [("AUV-01", 1, "load"), ("AUV-01", 2, "spin"), ("AUV-01", 3, "coefficients")]
        trials = dict((r[0], r[1:]) for r in con.execute(
            "SELECT vehicle_id, units, nT_per_unit, n_rows, site_lat_deg FROM trials").fetchall())
        assert trials["AUV-01"][:3] == ("uT", 1000.0, 120) and trials["AUV-02"][:3] == ("counts", None, 80)
        assert trials["AUV-01"][3] == pytest.approx(fleet["spin"].site_lat_deg)
        drift = con.execute("SELECT vehicle_id, version, flagged, metrics->>'$.heading_rms_deg' FROM drift_checks"
                            ).fetchall()
        assert drift == [("AUV-01", 2, True, "3.5")]
        # samples: the logged numbers and the same field in nT (1 µT = 1000 nT); counts have no nT.
        mag = np.array(con.execute("SELECT mag_x, mag_x_nT, mag_z_nT FROM samples WHERE vehicle_id = 'AUV-01' "
                                   "ORDER BY time").fetchall(), dtype=float)
        np.testing.assert_allclose(mag[:, 0], fleet["columns"]["mag_x"])
        np.testing.assert_allclose(mag[:, 1], 1000.0 * np.asarray(fleet["columns"]["mag_x"]))
        np.testing.assert_allclose(mag[:, 2], 1000.0 * np.asarray(fleet["columns"]["mag_z"]))
        assert con.execute("SELECT count(*), count(mag_x_nT) FROM samples WHERE vehicle_id = 'AUV-02'").fetchone() \
            == (80, 0)
        # No token in any form: no table, no column, no hash.
        names = {r[0] for r in con.execute("SELECT table_name FROM information_schema.tables").fetchall()}
        assert "tokens" not in names and {"versions", "published", "runs", "trials", "samples"} <= names
        columns = {r[0] for r in con.execute("SELECT column_name FROM information_schema.columns").fetchall()}
        assert not [c for c in columns if "secret" in c]


def test_no_reader_changes_what_the_others_read(store, tmp_path):
    """The copy's file is opened read-only; PostgreSQL's views are one reader's own memory."""
    _fleet(store, tmp_path)
    with store.analytics() as con:
        try:
            con.execute("DELETE FROM raw.trials")
            refused = False
        except duckdb.Error:
            refused = True
    assert refused == (store.catalog_dialect == "duckdb")
    with store.analytics() as con:
        assert con.execute("SELECT count(*) FROM trials").fetchone()[0] == 2
    assert len(store.trials.list("AUV-01")[0]) == 1


def _magcal(env, *args):
    command = [str(REPO / ".venv" / "bin" / "magcal")] if (REPO / ".venv" / "bin" / "magcal").exists() else \
        [sys.executable, "-m", "services.cli"]
    return subprocess.run(command + [str(a) for a in args], capture_output=True, text=True, env=env, cwd=REPO,
                          timeout=180)


def test_magcal_sql_answers_alike_on_both_backends(store, tmp_path, subprocess_env):
    """One command on the DuckDB file's copy and on PostgreSQL read through the driver."""
    _fleet(store, tmp_path)
    query = "SELECT vehicle_id, sensor_id, version FROM published ORDER BY vehicle_id"
    proc = _magcal(subprocess_env, "sql", "--home", store.home, "--json", query)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == [{"vehicle_id": "AUV-01", "sensor_id": "default", "version": 2},
                                       {"vehicle_id": "AUV-02", "sensor_id": "aft", "version": 1}]
    proc = _magcal(subprocess_env, "sql", "--home", store.home, "--csv",
                   "SELECT vehicle_id, n_rows, nT_per_unit FROM trials ORDER BY vehicle_id")
    assert proc.returncode == 0 and proc.stdout.splitlines() == ["vehicle_id,n_rows,nT_per_unit", "AUV-01,120,1000.0",
                                                                "AUV-02,80,"], proc.stderr
    proc = _magcal(subprocess_env, "sql", "--home", store.home, query)
    assert proc.returncode == 0 and proc.stdout.splitlines()[0].split() == ["vehicle_id", "sensor_id", "version"]
    assert proc.stdout.splitlines()[1].split() == ["AUV-01", "default", "2"]

    proc = _magcal(subprocess_env, "sql", "--home", store.home, "SELECT secret_sha256 FROM raw.tokens")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("magcal: error: the query failed: Catalog Error: Table with name tokens does not exist")

    proc = _magcal(subprocess_env, "sql", "--home", store.home, "--path")
    if store.catalog_dialect == "duckdb":
        assert proc.returncode == 0 and proc.stdout.strip() == str(store.home / "analytics.duckdb"), proc.stderr
    else:
        assert proc.returncode == 2 and proc.stderr.startswith("magcal: error: the catalog is in PostgreSQL"), \
            proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1


def test_magcal_sql_without_a_shell_says_what_to_install(store, tmp_path, subprocess_env):
    env = dict(subprocess_env, PATH=os.path.dirname(sys.executable))  # a PATH with python, without a duckdb CLI
    proc = _magcal(env, "sql", "--home", store.home)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    if store.catalog_dialect == "duckdb":
        assert "install the DuckDB CLI" in lines[0] and str(store.analytics_path) in lines[0]
    else:
        assert "the catalog is in PostgreSQL" in lines[0]
