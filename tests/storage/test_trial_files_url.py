"""Trial files by URL (MAGCAL_TRIALS_URL, storage.trial_files): a local path elsewhere than the
home, a file:// URL, and the object-store protocol (unique names, the catalog row as the commit
point) on a real local file system. Runs on both catalog backends."""

from __future__ import annotations

import pyarrow.parquet as pq
import pytest

from storage_helpers import trial_columns, write_csv
from storage.store import Store
from storage.repair import check_store
from storage.trial_files import TrialFiles


@pytest.mark.parametrize("as_url", [False, True], ids=["path", "file-url"])
def test_trials_live_where_the_url_says_and_every_reader_finds_them(tmp_path, monkeypatch, catalog_backend, as_url):
    where = tmp_path / "elsewhere" / "trials"
    monkeypatch.setenv("MAGCAL_TRIALS_URL", where.as_uri() if as_url else str(where))
    store = Store.open(tmp_path / "home")
    rec = store.trials.ingest_file(write_csv(tmp_path / "a.csv", trial_columns(250, seed=7)), vehicle_id="V-1",
                            kind="calibration")
    stored = where / f"vehicle=V-1/trial={rec.trial_id}/part-0.parquet"
    assert stored.is_file() and pq.read_metadata(stored).num_rows == 250
    assert not any((tmp_path / "home" / "trials").iterdir())
    assert store.trials.path(rec.trial_id) == stored and store.trials.load(rec.trial_id).mag.shape == (250, 3)
    assert store.sql("SELECT count(*) AS n FROM samples").column("n")[0].as_py() == 250
    assert check_store(store.home).ok
    stored.unlink()
    assert [f.code for f in check_store(store.home).findings] == ["trial_row_without_file"]


def test_the_object_store_protocol_writes_unique_names_and_the_row_commits(tmp_path, catalog_backend):
    store = Store.open(tmp_path / "home")
    store.trials.files = TrialFiles(store.home, str(tmp_path / "bucket"), object_store=True)
    rec = store.trials.ingest_file(write_csv(tmp_path / "a.csv", trial_columns(180, seed=8)), vehicle_id="V-2", kind="mission")
    objects = list((tmp_path / "bucket").glob("vehicle=V-2/trial=*/part-*.parquet"))
    assert len(objects) == 1 and objects[0].name != "part-0.parquet"
    assert rec.data_path == f"trials/vehicle=V-2/trial={rec.trial_id}/{objects[0].name}"
    assert store.trials.load(rec.trial_id).mag.shape == (180, 3)
    # The samples view scans them through pyarrow (DuckDB has no httpfs offline), same rows.
    assert store.sql("SELECT count(*) AS n, min(trial_id) AS t FROM samples").to_pylist() == [{"n": 180, "t": rec.trial_id}]
    # An object whose writer died before its commit: never read, reported, catalogued only by repair.
    orphan = objects[0].with_name("part-0123456789abcdef.parquet")
    orphan.write_bytes(objects[0].read_bytes())
    files = store.trials.files
    assert sorted(files.list_data_paths()) == sorted([rec.data_path, f"trials/vehicle=V-2/trial={rec.trial_id}/{orphan.name}"])
    placed = files.place(_staged(tmp_path, objects[0]), "V-2", rec.trial_id)
    assert files.exists(placed.data_path)
    placed.discard()
    assert not files.exists(placed.data_path) and files.exists(rec.data_path)


def _staged(tmp_path, source):
    folder = tmp_path / "staging"
    folder.mkdir()
    (folder / "part-0.parquet").write_bytes(source.read_bytes())
    return folder
