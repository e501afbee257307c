"""Issue 13 item 2: `magcal store check` names each disagreement; `magcal store repair` rebuilds the catalog."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from storage_helpers import document, trial_columns, write_csv
from storage.store import Store
from storage import ingest as ingest_module
from storage.catalog import transaction
from storage.errors import CatalogDamagedError
from storage.catalog import migrations
from storage.repair import check_store, repair_store
from storage.schema import TRIAL_SCHEMA


def magcal(env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], env=env, capture_output=True, text=True,
                          timeout=180)


def populated(tmp_path: Path) -> Path:
    """Two trials, versions 1..3 of AUV-01 (v1 rolled back to: published; v2 superseded; v3 rejected),
    one of AUV-02, a finished run, a drift check, two tokens (one revoked)."""
    home = tmp_path / "home"
    store = Store.open(home)
    ids = []
    for i, kind in enumerate(("calibration", "out_and_back")):
        ids.append(store.trials.ingest_file(write_csv(tmp_path / f"{kind}.csv", trial_columns(400, seed=i)),
                                     vehicle_id="AUV-01", kind=kind, units="mG", metadata={"compass": i}).trial_id)
    run_id = store.runs.create("AUV-01", inputs={"trials": ids}, parameters={"tolerance_nT": 20})
    store.runs.finish(run_id, "succeeded", metrics={"heading_rms_deg": 0.3},
                     gates=[{"name": "g", "passed": True, "code": "sphere_residual", "message": "ok"}])
    store.versions.add("AUV-01", document(), status="published", run_id=run_id, input_key="k1")
    store.versions.add("AUV-01", document(bias=(1, 2, 3)), status="published", input_key="k2")
    store.versions.add("AUV-01", document(bias=(4, 5, 6)), status="rejected", reasons=[{"code": "validation_heading_rms", "message": "heading RMS too large"}])
    store.versions.rollback("AUV-01", 1, actor="alice", reason="heading error on the mission")
    store.versions.add("AUV-02", document(), status="published")
    store.drift.record("AUV-01", ids[0], 1, {"heading_rms_deg": 0.4}, False, [])
    store.tokens.create("engineer", label="ops")
    revoked, _ = store.tokens.create("admin")
    store.tokens.revoke(revoked)
    return home


def catalog_content(home: Path) -> dict:
    """What repair must give back, table by table (ids of sequences left out)."""
    con = duckdb.connect(str(home / "catalog.duckdb"), read_only=True)
    try:
        return {
            "trials": con.execute("SELECT * EXCLUDE (ingested_at), epoch_us(ingested_at) FROM trials "
                                  "ORDER BY trial_id").fetchall(),
            "versions": con.execute("SELECT * FROM coefficient_versions ORDER BY ALL").fetchall(),
            "audit": con.execute("SELECT * EXCLUDE (id) FROM audit_log ORDER BY id").fetchall(),
            "tokens": con.execute("SELECT token_id, role, vehicle_id, secret_sha256 FROM tokens "
                                  "WHERE revoked_at IS NULL ORDER BY ALL").fetchall(),
            "vehicles": con.execute("SELECT vehicle_id FROM vehicles ORDER BY ALL").fetchall(),
        }
    finally:
        con.close()


def test_check_agrees_on_a_healthy_store(tmp_path, subprocess_env):
    home = populated(tmp_path)
    out = magcal(subprocess_env, "store", "check", "--home", str(home))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "catalog and files agree" in out.stdout and "2 trial files" in out.stdout


def test_check_names_every_disagreement_and_exits_1(tmp_path, subprocess_env):
    home = populated(tmp_path)
    store = Store.open(home)
    trials = {t.kind: t for t in store.trials.list()[0]}
    gone = home / trials["calibration"].data_path / "part-0.parquet"
    orphan = home / "trials" / "vehicle=AUV-09" / "trial=t_00000000000000aa"
    orphan.mkdir(parents=True)
    (orphan / "part-0.parquet").write_bytes(gone.read_bytes())
    gone.unlink()
    changed = home / trials["out_and_back"].data_path / "part-0.parquet"
    table = pq.read_table(changed)
    pq.write_table(table.set_column(1, "mag_x", pa.array(np.zeros(table.num_rows))), changed)  # same rows, other data
    published = home / "published" / "AUV-01.json"
    published.write_text(json.dumps(dict(json.loads(published.read_text()), version=2)))
    (home / "versions" / "AUV-02" / "v000001.json").unlink()

    out = magcal(subprocess_env, "store", "check", "--home", str(home))
    assert out.returncode == 1, out.stdout + out.stderr
    codes = sorted(line.split(":")[0] for line in out.stdout.splitlines()[:-1])
    assert codes == ["published_mismatch", "trial_file_without_row", "trial_hash_mismatch", "trial_row_without_file",
                     "version_record_missing"]
    assert "5 disagreement(s)" in out.stdout.splitlines()[-1]
    assert check_store(home).to_dict()["ok"] is False


def test_repair_rebuilds_a_lost_catalog_as_it_was(tmp_path, subprocess_env):
    home = populated(tmp_path)
    before = catalog_content(home)
    served = Store.open(home).versions.read_published("AUV-01")
    (home / "catalog.duckdb").unlink()

    out = magcal(subprocess_env, "store", "repair", "--home", str(home))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "was missing; rebuilt" in out.stdout
    assert "could not: calibration runs" in out.stdout  # runs and drift checks lived only in the catalog
    after = catalog_content(home)
    for table in before:
        assert after[table] == before[table], table
    assert magcal(subprocess_env, "store", "check", "--home", str(home)).returncode == 0
    store = Store.open(home)
    assert store.versions.read_published("AUV-01") == served
    assert [v["status"] for v in store.versions.list("AUV-01")] == ["published", "superseded", "rejected"]
    assert store.versions.rollback("AUV-01", 2, actor="bob", reason="after the repair")["status"] == "published"
    assert store.versions.add("AUV-01", document(), status="rejected")["version"] == 4  # numbering goes on
    assert store.trials.load(store.trials.list(kind="calibration")[0][0].trial_id).n_samples == 400


@pytest.mark.parametrize("damage", ["empty", "bad header", "truncated", "corrupt page"])
def test_a_damaged_catalog_gets_repair_advice_and_is_moved_aside(tmp_path, subprocess_env, damage):
    home = populated(tmp_path)
    before = catalog_content(home)
    path = home / "catalog.duckdb"
    data = path.read_bytes()
    path.write_bytes({"empty": b"", "bad header": b"\0" * 4096 + data[4096:], "truncated": data[:len(data) // 3],
                      # a block whose checksum no longer matches: DuckDB raises a plain duckdb.Error (issue 25 item 7)
                      "corrupt page": data[:16384] + b"\x5a" * 4096 + data[20480:]}[damage])
    damaged = path.read_bytes()
    with pytest.raises(CatalogDamagedError, match="is damaged") as e:
        Store.open(home)
    assert "another program" not in str(e.value) and "magcal store repair" in str(e.value)

    out = magcal(subprocess_env, "fleet", "--home", str(home))
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
    assert "is damaged" in out.stderr and "magcal store repair" in out.stderr and "another program" not in out.stderr

    out = magcal(subprocess_env, "store", "repair", "--home", str(home))
    assert out.returncode == 0, out.stdout + out.stderr
    aside = [p for p in home.iterdir() if p.name.startswith("catalog.duckdb.damaged-")]
    assert len(aside) == 1 and aside[0].read_bytes() == damaged  # kept as it was, never deleted
    assert catalog_content(home)["versions"] == before["versions"]
    assert catalog_content(home)["trials"] == before["trials"]


def test_repair_adopts_older_trial_files_from_their_path_and_data(tmp_path):
    home = populated(tmp_path)
    folder = home / "trials" / "vehicle=AUV-07" / "trial=t_0123456789abcdef"
    folder.mkdir(parents=True)
    batch = ingest_module.conform_batch(pa.table(trial_columns(250, seed=9)), "old", 0)
    table = pa.Table.from_batches([batch]).cast(TRIAL_SCHEMA)
    pq.write_table(table, folder / "part-0.parquet", compression="zstd")  # no magcal.trial footer: an old file
    assert [f.code for f in check_store(home).findings] == ["trial_file_without_row"]

    report = repair_store(home)
    assert report.catalog_was == "readable" and report.moved_aside.startswith("catalog.duckdb.readable-")
    assert any("t_0123456789abcdef" in line and "kind, units" in line for line in report.could_not)
    store = Store.open(home)
    trial = store.trials.get("t_0123456789abcdef")
    assert (trial.vehicle_id, trial.kind, trial.n_rows) == ("AUV-07", "mission", 250)
    assert trial.start_time.startswith("2021-06-01T10:00:00") and abs(trial.site_lat_deg - 36.57) < 0.01
    assert store.runs.list()[1] == 1 and store.drift.list()[1] == 1  # salvaged from the readable catalog
    assert check_store(home).ok


def test_repair_puts_back_a_row_the_catalog_lost_and_keeps_everything_else(tmp_path):
    home = populated(tmp_path)
    before = catalog_content(home)
    store = Store.open(home)
    with store._catalog.exclusive() as con, transaction(con):
        con.execute("DELETE FROM trials WHERE kind = 'out_and_back'")
    assert [f.code for f in check_store(home).findings] == ["trial_file_without_row"]
    assert repair_store(home).restored["trials from their files"] == 1
    assert catalog_content(home) == before
    assert store.runs.list()[1] == 1 and store.versions.audit_log("AUV-01")[-1]["actor"] == "alice"
    assert repair_store(home).repaired is False  # nothing left to repair: nothing is moved


def test_check_and_repair_of_a_folder_that_is_no_store_are_one_line_errors(tmp_path, subprocess_env):
    for action in ("check", "repair"):
        out = magcal(subprocess_env, "store", action, "--home", str(tmp_path / "nowhere"))
        assert out.returncode == 2 and out.stderr.strip() == f"magcal: error: there is no store at " \
                                                             f"{tmp_path / 'nowhere'}: check --home or MAGCAL_HOME"


def test_check_while_another_process_ingests_reports_nothing(tmp_path, subprocess_env):
    home = populated(tmp_path)
    script = (f"import sys; sys.path[:0] = [{str(Path(__file__).parent)!r}]\n"
              "from storage_helpers import trial_columns, write_csv\nfrom storage.store import Store\n"
              f"store = Store.open({str(home)!r})\n"
              "for i in range(12):\n"
              f"    p = write_csv(__import__('pathlib').Path({str(tmp_path)!r}) / f'c{{i}}.csv', trial_columns(3000, seed=50 + i))\n"
              "    store.trials.ingest_file(p, vehicle_id='AUV-05', kind='mission')\n")
    proc = subprocess.Popen([sys.executable, "-c", script], env=subprocess_env, stderr=subprocess.PIPE, text=True)
    checks = []
    while proc.poll() is None:
        checks.append([f.line() for f in check_store(home).findings])
    assert proc.wait() == 0, proc.stderr.read()
    proc.stderr.close()
    assert len(checks) >= 1 and all(found == [] for found in checks), [c for c in checks if c]
    assert Store.open(home).trials.list(vehicle_id="AUV-05")[1] == 12 and check_store(home).ok


def test_check_and_repair_refuse_a_catalog_of_a_newer_schema_as_every_command_does(tmp_path, subprocess_env):
    """Issue 25 item 7: ``store check`` said "agree" on a catalog written by a newer magcal."""
    home = populated(tmp_path)
    con = duckdb.connect(str(home / "catalog.duckdb"))
    con.execute("INSERT INTO schema_version VALUES (999, 'from_the_future', now())")
    con.close()
    before = (home / "catalog.duckdb").read_bytes()
    for args in (["fleet"], ["store", "check"], ["store", "repair"]):
        out = magcal(subprocess_env, *args, "--home", str(home))
        assert out.returncode == 2, (args, out.stdout, out.stderr)
        assert out.stderr.strip().splitlines() == [
            "magcal: error: the catalog has schema version 999, newer than this magcal knows "
            f"({max(n for n, _, _ in migrations())}); upgrade magcal"], args
    assert (home / "catalog.duckdb").read_bytes() == before
    assert not [p for p in home.iterdir() if ".readable-" in p.name or ".damaged-" in p.name]


def test_repair_parks_one_copy_per_damage_not_one_per_run(tmp_path, subprocess_env):
    """Issue 25 item 7: a damage repair cannot mend (a trial file destroyed) parked another full
    copy of the catalog at every run."""
    home = populated(tmp_path)
    victim = sorted((home / "trials").rglob("*.parquet"))[0]
    victim.write_bytes(b"junk\n")
    parked = lambda: sorted(p.name for p in home.iterdir() if p.name.startswith("catalog.duckdb.readable-"))

    first = repair_store(home)
    assert first.repaired and len(parked()) == 1
    assert [line.split(":")[0] for line in first.unmended] == ["trial_file_unreadable"]
    for _ in range(2):
        again = repair_store(home)
        assert not again.repaired and again.unmended == first.unmended
        assert again.moved_aside == first.moved_aside == parked()[0]
    assert len(parked()) == 1
    out = magcal(subprocess_env, "store", "repair", "--home", str(home))
    assert out.returncode == 0 and "exactly as after the last repair" in out.stdout
    assert len(parked()) == 1
    # Another damage is repaired (and parked) again.
    (home / "published" / "AUV-02.json").unlink()
    assert repair_store(home).repaired and len(parked()) == 2
