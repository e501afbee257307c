"""Issue 13 item 1: a missing (or emptied) catalog is an error naming the fix, never a sweep of the data."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import duckdb
import pytest

from storage_helpers import document, trial_columns, write_csv
from storage.store import Store
from storage.errors import CatalogMissingError
from storage.atomic import PENDING_PREFIX


def _files(home: Path) -> dict[str, bytes]:
    """Every data file of a store (trials, published, auth) with its bytes."""
    return {p.relative_to(home).as_posix(): p.read_bytes()
            for folder in ("trials", "published", "auth") for p in sorted((home / folder).rglob("*")) if p.is_file()}


def _populated(tmp_path: Path) -> Path:
    home = tmp_path / "home"
    store = Store.open(home)
    for i, kind in enumerate(("calibration", "out_and_back")):
        store.trials.ingest_file(write_csv(tmp_path / f"{kind}.csv", trial_columns(500, seed=i)), vehicle_id="AUV-01",
                          kind=kind, units="mG")
    store.versions.add("AUV-01", document(), status="published")
    store.tokens.create("engineer", label="ops")
    return home


def test_cli_refuses_a_store_whose_catalog_is_missing_and_deletes_nothing(tmp_path, subprocess_env):
    home = _populated(tmp_path)
    before = _files(home)
    assert len([n for n in before if n.endswith(".parquet")]) == 2
    assert json.loads(before["auth/tokens.json"])["tokens"]
    (home / "catalog.duckdb").unlink()

    out = subprocess.run([sys.executable, "-m", "services.cli", "fleet", "--home", str(home)], env=subprocess_env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr
    assert "catalog.duckdb is missing" in lines[0] and "magcal store repair" in lines[0]
    assert "2 trial folders" in lines[0] and "1 published documents" in lines[0] and "1 active tokens" in lines[0]
    assert _files(home) == before  # every trial file, the published document and the tokens are still there
    assert not (home / "catalog.duckdb").exists()  # and no empty catalog was started beside them


def test_store_open_refuses_a_missing_catalog_in_process(tmp_path):
    home = _populated(tmp_path)
    before = _files(home)
    (home / "catalog.duckdb").unlink()
    with pytest.raises(CatalogMissingError, match="magcal store repair"):
        Store.open(home)
    assert _files(home) == before
    assert CatalogMissingError.code == "catalog_missing"


def test_an_empty_catalog_beside_data_is_refused_too(tmp_path):
    home = _populated(tmp_path)
    before = _files(home)
    (home / "catalog.duckdb").unlink()
    duckdb.connect(str(home / "catalog.duckdb")).close()  # e.g. a DuckDB CLI started on the missing path
    with pytest.raises(CatalogMissingError, match="is empty"):
        Store.open(home)
    assert _files(home) == before


def test_a_new_store_and_a_store_without_data_still_open(tmp_path):
    assert Store.open(tmp_path / "new").trials.list()[1] == 0
    home = tmp_path / "tokens-only-snapshot"
    Store.open(home)
    (home / "catalog.duckdb").unlink()  # the empty token snapshot of a new store is no data
    assert Store.open(home).list_vehicles() == []


def test_a_trial_folder_without_a_row_is_kept_not_swept(tmp_path):
    home = _populated(tmp_path)
    store = Store.open(home)
    trial = store.trials.list()[0][0]
    stray = home / "trials" / "vehicle=AUV-01" / "trial=t_00000000000000aa"
    stray.mkdir()
    (stray / "part-0.parquet").write_bytes((home / trial.data_path / "part-0.parquet").read_bytes())
    Store.open(home)
    assert (stray / "part-0.parquet").exists()
    assert store.trials.list()[1] == 2  # not catalogued either: `magcal store check` reports it


def test_only_a_pending_folder_of_a_dead_ingest_is_removed(tmp_path):
    home = _populated(tmp_path)
    dead = home / "trials" / "vehicle=AUV-01" / "trial=t_00000000000000bb"
    live = home / "trials" / "vehicle=AUV-01" / "trial=t_00000000000000cc"
    host = __import__("storage.atomic", fromlist=["HOST"]).HOST
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    for folder, pid in ((dead, proc.pid), (live, __import__("os").getpid())):
        folder.mkdir()
        (folder / "part-0.parquet").write_bytes(b"PAR1")
        (folder / f"{PENDING_PREFIX}{pid}@{host}").touch()
    Store.open(home)
    assert not dead.exists()  # its writer is gone: the store's own leftover
    assert (live / "part-0.parquet").exists()  # its writer (this process) is alive
