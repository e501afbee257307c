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
from storage.atomic import HOST, PENDING_PREFIX
from storage_helpers import document
from test_store_check_repair import populated


def _codes(report) -> set[str]:
    return {f.code for f in report.findings}


def _edit_catalog(home, sql: str) -> None:
    """Change the catalog behind the files' back (either backend)."""
    with Store.open(home)._catalog.exclusive() as con, transaction(con):
        con.execute(sql)


def _trial_file(home, vehicle="AUV-01"):
    [folder] = sorted((home / "trials" / f"vehicle={vehicle}").iterdir())[:1]
    return folder / DATA_FILE


def test_a_second_check_reads_only_what_changed(tmp_path):
    home = populated(tmp_path)
    first = check_store(home)
    assert first.ok, first.findings
    n_records = len(list((home / "versions").glob("*/v*.json")))
    n_audits = len(list((home / "versions").glob("*/audit.json")))
    n_published = len(list((home / "published").rglob("*.json")))
    assert n_published == 2  # AUV-01's and AUV-02's
    assert first.checked["files read"] == first.checked["trial files"] + n_records + n_audits + n_published
    remembered = load_verified(home)
    assert set(remembered.folders) == {"vehicle=AUV-01"}  # settled whole
    assert len(remembered.trial_stamps("vehicle=AUV-01")) == first.checked["trial files"]
    assert len(remembered.records) == n_records + n_audits + n_published
    again = check_store(home)
    assert again.ok and again.checked["files read"] == 0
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
    remembered = load_verified(home)
    assert path.parent.relative_to(home).as_posix() not in remembered.trial_stamps("vehicle=AUV-01")
    assert len(remembered.trial_stamps("vehicle=AUV-01")) == report.checked["trial files"] - 1
    assert remembered.folders == {}  # a folder with a finding is compared file by file again
    assert _codes(check_store(home)) == {"trial_file_unreadable"}


def test_a_file_gone_from_a_settled_folder_is_told(tmp_path):
    home = populated(tmp_path)
    assert check_store(home).ok
    assert "vehicle=AUV-01" in load_verified(home).folders
    path = _trial_file(home)
    path.unlink()
    report = check_store(home)
    assert _codes(report) == {"trial_row_without_file"}, report.findings
    assert report.checked["files read"] == 0  # the other file of the folder is unchanged: not read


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
    _edit_catalog(home, "UPDATE trials SET file_sha256 = repeat('0', 64) WHERE trial_id = "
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


def test_a_publication_reads_that_vehicles_audit_file_again(tmp_path):
    """An audit file is stamped with its vehicle's audit rows: a new row (a publication) makes
    the check read that vehicle's audit file and version record, not the other vehicle's."""
    home = populated(tmp_path)
    assert check_store(home).ok
    Store.open(home).versions.add("AUV-02", document(bias=(7, 8, 9)), status="published", input_key="k9")
    report = check_store(home)
    assert report.ok, report.findings
    assert report.checked["files read"] == 3  # AUV-02's new record, its audit file and published document
    assert check_store(home).checked["files read"] == 0


def test_an_audit_row_edited_in_the_catalog_is_told(tmp_path):
    """The file did not change, the catalog's rows did: the fingerprint differs, the file is read."""
    home = populated(tmp_path)
    assert check_store(home).ok
    _edit_catalog(home, "UPDATE audit_log SET actor = 'mallory' WHERE id = (SELECT max(id) FROM audit_log "
                        "WHERE vehicle_id = 'AUV-01')")
    report = check_store(home)
    assert _codes(report) == {"audit_record_mismatch"}, report.findings
    assert [f.path for f in report.findings] == ["versions/AUV-01/audit.json"]
    assert _codes(check_store(home)) == {"audit_record_mismatch"}  # not remembered as agreeing


def test_an_audit_file_edited_in_place_is_told(tmp_path):
    home = populated(tmp_path)
    assert check_store(home).ok
    audit = home / "versions" / "AUV-01" / "audit.json"
    body = json.loads(audit.read_text())
    body["entries"] = body["entries"][:-1]
    audit.write_text(json.dumps(body))
    assert _codes(check_store(home)) == {"audit_record_mismatch"}


def test_a_folder_a_live_ingest_is_committing_is_not_an_orphan(tmp_path):
    """A trial folder renamed into place with a live writer's pending marker, no row yet: not
    data yet (the check asks only of folders the catalog does not know)."""
    home = populated(tmp_path)
    assert check_store(home).ok
    src = _trial_file(home).parent
    twin = src.parent / "trial=t_00000000000000ff"
    twin.mkdir()
    (twin / DATA_FILE).write_bytes((src / DATA_FILE).read_bytes())
    (twin / f"{PENDING_PREFIX}{os.getpid()}@{HOST}").touch()
    assert check_store(home).ok
    next(twin.glob(PENDING_PREFIX + "*")).unlink()
    assert _codes(check_store(home)) == {"trial_file_without_row"}


def test_a_published_document_edited_in_the_catalog_is_told(tmp_path):
    """The file did not change; the catalog's published row did (its document): read and told."""
    home = populated(tmp_path)
    assert check_store(home).ok
    _edit_catalog(home, "UPDATE coefficient_versions SET document = replace(document, 'axis-aligned', "
                        "'axis-skewed') WHERE vehicle_id = 'AUV-02' AND status = 'published'")
    report = check_store(home)
    assert _codes(report) >= {"published_mismatch"}, report.findings
    assert "published/AUV-02.json" in [f.path for f in report.findings]


def test_a_damaged_memory_means_a_full_check(tmp_path):
    home = populated(tmp_path)
    first = check_store(home)
    verified_path(home).write_text("{not json")
    assert check_store(home).checked["files read"] == first.checked["files read"]
    verified_path(home).write_text(json.dumps({"format": "something else", "trials": {}, "records": {}}))
    assert check_store(home).checked["files read"] == first.checked["files read"]
