"""Issue 28 item 3: `magcal store check` reads again only what changed since a check found it in
agreement (storage.check_cache); `--full` reads every file. Real stores, real files."""

from __future__ import annotations

import json
import os

from storage.catalog import transaction
from storage.check_cache import load_verified, verified_path
from storage.ingest import DATA_FILE
from storage.repair import check_store
from storage.store import Store
from test_store_check_repair import populated


def _codes(report) -> set[str]:
    return {f.code for f in report.findings}


def _trial_file(home, vehicle="AUV-01"):
    [folder] = sorted((home / "trials" / f"vehicle={vehicle}").iterdir())[:1]
    return folder / DATA_FILE


def test_a_second_check_reads_only_what_changed(tmp_path):
    home = populated(tmp_path)
    first = check_store(home)
    assert first.ok, first.findings
    n_records = len(list((home / "versions").glob("*/v*.json")))
    n_audits = len(list((home / "versions").glob("*/audit.json")))
    assert first.checked["files read"] == first.checked["trial files"] + n_records + n_audits
    remembered = load_verified(home)
    assert len(remembered.trials) == first.checked["trial files"] and len(remembered.records) == n_records
    again = check_store(home)
    assert again.ok and again.checked["files read"] == n_audits  # audit files are rewritten: always read
    assert again.checked["trial files"] == first.checked["trial files"]
    full = check_store(home, full=True)
    assert full.ok and full.checked["files read"] == first.checked["files read"]


def test_a_rewritten_trial_file_is_read_again_and_told(tmp_path):
    home = populated(tmp_path)
    assert check_store(home).ok
    path = _trial_file(home)
    path.write_bytes(path.read_bytes() + b"\0")  # another size and time: read again
    report = check_store(home)
    assert _codes(report) == {"trial_file_unreadable"}, report.findings  # its footer is gone
    assert report.checked["files read"] >= 1
    # a file in disagreement is not remembered: the next check tells it again
    assert path.parent.relative_to(home).as_posix() not in load_verified(home).trials
    assert len(load_verified(home).trials) == report.checked["trial files"] - 1
    assert _codes(check_store(home)) == {"trial_file_unreadable"}


def test_a_change_that_keeps_size_and_time_needs_full(tmp_path):
    """Bit rot changes neither size nor time: the quick check trusts what it verified, --full reads."""
    home = populated(tmp_path)
    assert check_store(home).ok
    path = _trial_file(home)
    st = path.stat()
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert check_store(home).ok  # nothing it can see changed
    assert "trial_hash_mismatch" in _codes(check_store(home, full=True))


def test_a_catalog_row_whose_hash_changed_reads_the_file_again(tmp_path):
    home = populated(tmp_path)
    assert check_store(home).ok
    with Store.open(home)._catalog.exclusive() as con, transaction(con):  # either backend
        con.execute("UPDATE trials SET file_sha256 = repeat('0', 64) WHERE trial_id = "
                    "(SELECT min(trial_id) FROM trials)")
    assert "trial_hash_mismatch" in _codes(check_store(home))


def test_an_edited_version_record_is_read_again_and_told(tmp_path):
    home = populated(tmp_path)
    assert check_store(home).ok
    record = sorted((home / "versions" / "AUV-01").glob("v*.json"))[0]
    body = json.loads(record.read_text())
    body["document"]["bias"] = [9.0, 9.0, 9.0]
    record.write_text(json.dumps(body))
    assert "version_record_mismatch" in _codes(check_store(home))
    assert "version_record_mismatch" in _codes(check_store(home))  # not remembered as agreeing


def test_a_damaged_memory_means_a_full_check(tmp_path):
    home = populated(tmp_path)
    first = check_store(home)
    verified_path(home).write_text("{not json")
    assert check_store(home).checked["files read"] == first.checked["files read"]
    verified_path(home).write_text(json.dumps({"format": "something else", "trials": {}, "records": {}}))
    assert check_store(home).checked["files read"] == first.checked["files read"]
