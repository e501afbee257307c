"""Opening a large store reads only what may be behind (issue 28 item 3): the vehicle folders
changed since an open found them settled, and the version records, audit files and published
documents against the catalog in one query each — and still mends what a crash left."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from storage_helpers import Store, document, trial_columns, write_csv
from storage.atomic import HOST, PENDING_PREFIX
from storage.repair import check_store
from storage.trial_files import SETTLED_FILE

HOUR_NS = 3600 * 10 ** 9


def _age(folder, by_ns: int = HOUR_NS) -> None:
    st = folder.stat()
    os.utime(folder, ns=(st.st_atime_ns - by_ns, st.st_mtime_ns - by_ns))


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _pending_folder(vehicle_folder, name: str, pid: int):
    folder = vehicle_folder / f"trial={name}"
    folder.mkdir()
    (folder / "part-0.parquet").write_bytes(b"PAR1")
    (folder / f"{PENDING_PREFIX}{pid}@{HOST}").touch()
    return folder


def _settled(home) -> dict:
    path = home / "trials" / SETTLED_FILE
    return json.loads(path.read_bytes()) if path.exists() else {}


def _store_of_two_vehicles(tmp_path):
    home = tmp_path / "home"
    store = Store.open(home)
    for i, vehicle in enumerate(("AUV-01", "AUV-02")):
        store.trials.ingest_file(write_csv(tmp_path / f"{i}.csv", trial_columns(50, seed=i)), vehicle_id=vehicle,
                                 kind="calibration")
    return home


def test_an_open_records_the_settled_vehicle_folders_and_reads_only_the_changed_ones(tmp_path):
    home = _store_of_two_vehicles(tmp_path)
    trials = home / "trials"
    one, two = trials / "vehicle=AUV-01", trials / "vehicle=AUV-02"
    _age(one), _age(two)
    Store.open(home)
    settled = _settled(home)
    assert settled == {f.name: [f.stat().st_ino, f.stat().st_mtime_ns] for f in (one, two)}
    # A dead ingest's folder in AUV-02 (its mkdir changed the vehicle folder): found and removed.
    dead = _pending_folder(two, "t_00000000000000bb", _dead_pid())
    # The same in AUV-01, its folder's time put back as recorded: not read (the point: no listing of settled folders).
    hidden = _pending_folder(one, "t_00000000000000cc", _dead_pid())
    os.utime(one, ns=(one.stat().st_atime_ns, settled[one.name][1]))
    Store.open(home)
    assert not dead.exists() and hidden.exists()
    assert _settled(home)[one.name] == settled[one.name]


def test_a_live_writers_folder_keeps_its_vehicle_folder_unsettled(tmp_path):
    home = _store_of_two_vehicles(tmp_path)
    one = home / "trials" / "vehicle=AUV-01"
    live = _pending_folder(one, "t_00000000000000dd", os.getpid())
    _age(one)
    Store.open(home)
    assert (live / "part-0.parquet").exists()
    assert "vehicle=AUV-01" not in _settled(home)
    (live / f"{PENDING_PREFIX}{os.getpid()}@{HOST}").unlink()  # a row committed meanwhile would do the same
    _age(one)
    Store.open(home)
    assert "vehicle=AUV-01" in _settled(home)


def test_an_open_rewrites_the_files_a_crash_left_behind_the_catalog(tmp_path):
    home = tmp_path / "home"
    store = Store.open(home)
    for n in range(3):
        store.versions.add("AUV-01", document(bias=(n, 0, 0)), status="published")
    store.versions.add("AUV-02", document(), status="published")
    audit = home / "versions" / "AUV-01" / "audit.json"
    whole = json.loads(audit.read_bytes())
    audit.write_text(json.dumps(dict(whole, entries=whole["entries"][:2])))  # behind: a crash before the rewrite
    (home / "versions" / "AUV-01" / "v000002.json").unlink()
    (home / "published" / "AUV-02.json").unlink()
    stale = home / "published" / "AUV-01.json"
    stale.write_text(json.dumps(dict(json.loads(stale.read_bytes()), version=1)))
    assert not check_store(home).ok
    Store.open(home)
    assert json.loads(audit.read_bytes()) == whole
    assert json.loads(stale.read_bytes())["version"] == 3
    assert json.loads((home / "published" / "AUV-02.json").read_bytes())["version"] == 1
    assert check_store(home).ok
