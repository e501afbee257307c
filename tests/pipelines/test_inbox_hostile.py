"""The inbox watcher against a hostile or careless inbox (issue 13, items 3-5).

Real flows (the session's Prefect harness), real files, real writer and deleter subprocesses,
and the store's own fault hooks (``MAGCAL_TEST_HOOK``) to hold an ingest at a known point.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from pipelines.inbox import InboxWatcher, result_name
from fleet.messages import content_excerpt, safe_error_text
from storage.errors import IngestError
from storage.store import Store

SECRET = "hunter2-very-secret"

#: A writer that appends chunks to a file with pauses: python -c WRITER target pause_s [marker] chunk...
#: With a marker path, it writes the first chunk, waits for the marker to exist, then the rest.
WRITER = r"""
import os, sys, time
target, pause, marker, chunks = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4:]
for i, chunk in enumerate(chunks):
    if i and marker != "-":
        while not os.path.exists(marker):
            time.sleep(0.05)
    elif i:
        time.sleep(pause)
    with open(target, "ab") as f:
        f.write(open(chunk, "rb").read())
"""

#: Waits for a marker file, then deletes a file: python -c DELETER marker target
DELETER = r"""
import os, sys, time
marker, target = sys.argv[1], sys.argv[2]
while not os.path.exists(marker):
    time.sleep(0.05)
os.remove(target)
"""


def _chunks(source: Path, folder: Path, n: int) -> list[Path]:
    """``source``'s bytes cut into ``n`` pieces at line ends, each in its own file."""
    data = source.read_bytes()
    cuts, step = [0], len(data) // n
    for i in range(1, n):
        cuts.append(data.index(b"\n", i * step) + 1)
    cuts.append(len(data))
    paths = []
    for i in range(n):
        paths.append(folder / f"chunk{i}")
        paths[-1].write_bytes(data[cuts[i]:cuts[i + 1]])
    return paths


def _rows(path: Path) -> int:
    return sum(1 for line in path.read_bytes().splitlines() if line.strip()) - 1


def _poll_until(watcher: InboxWatcher, done, deadline_s: float = 240.0) -> list[dict]:
    results, deadline = [], time.monotonic() + deadline_s
    while not done():
        assert time.monotonic() < deadline, results
        results += watcher.poll()
        time.sleep(watcher.interval_s)
    return results


def _trials(home: Path, vehicle_id: str):
    return Store.open(home).trials.list(vehicle_id)[0]


def test_a_slowly_written_file_is_taken_whole(tmp_path, axis_aligned_set):
    """4 chunks cut at line ends, 2 s apart: with a 3 s settle rule it is taken only when complete."""
    _, files = axis_aligned_set
    inbox, home = tmp_path / "inbox", tmp_path / "home"
    folder = inbox / "AUV-11" / "calibration"
    folder.mkdir(parents=True)
    target = folder / "spin.csv"
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(target), "2.0", "-",
                               *map(str, _chunks(files["calibration"], tmp_path, 4))])
    watcher = InboxWatcher(inbox, str(home), interval_s=0.25, settle_s=3.0)
    results = _poll_until(watcher, lambda: (folder / "processed" / result_name("spin.csv")).exists())
    writer.wait(timeout=60)
    assert [r["status"] for r in results] == ["processed"]
    full = _rows(files["calibration"])
    assert results[0]["n_rows"] == full
    assert [t.n_rows for t in _trials(home, "AUV-11")] == [full]
    assert (folder / "processed" / "spin.csv").read_bytes() == files["calibration"].read_bytes()


def test_a_file_that_grows_during_its_ingest_is_taken_back_and_retried(tmp_path, axis_aligned_set, monkeypatch):
    """The ingest is held before its commit while a writer appends the rest: the truncated trial
    is taken back, the file stays, and the whole file is stored once it settles."""
    _, files = axis_aligned_set
    inbox, home = tmp_path / "inbox", tmp_path / "home"
    folder = inbox / "AUV-12" / "calibration"
    folder.mkdir(parents=True)
    Store.open(home)
    marker = home / ".hook-ingest_before_commit"
    monkeypatch.setenv("MAGCAL_TEST_HOOK", "ingest_before_commit")
    monkeypatch.setenv("MAGCAL_TEST_HOOK_SLEEP", "1.5")
    target = folder / "spin.csv"
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(target), "0", str(marker),
                               *map(str, _chunks(files["calibration"], tmp_path, 2))])
    lines = []
    watcher = InboxWatcher(inbox, str(home), interval_s=0.2, settle_s=0.5, echo=lines.append)
    results = _poll_until(watcher, lambda: (folder / "processed" / result_name("spin.csv")).exists())
    writer.wait(timeout=60)
    deferred = [r for r in results if r["status"] == "deferred"]
    assert len(deferred) == 1 and "changed while it was being ingested" in deferred[0]["reason"]
    assert "taken back" in deferred[0]["reason"]
    assert any(line.startswith("deferred   AUV-12/calibration/spin.csv") for line in lines)
    done = [r for r in results if r["status"] == "processed"]
    full = _rows(files["calibration"])
    assert len(done) == 1 and done[0]["n_rows"] == full
    assert [t.n_rows for t in _trials(home, "AUV-12")] == [full]  # the truncated trial is gone
    stored = Store.open(home)
    assert not any(p.name.startswith("discard-") for p in (stored.home / "tmp").iterdir())
    assert len(list((stored.home / "trials" / "vehicle=AUV-12").iterdir())) == 1


def test_symlinks_are_refused_and_never_followed(tmp_path, axis_aligned_set, caplog, capfd):
    _, files = axis_aligned_set
    inbox, home, outside = tmp_path / "inbox", tmp_path / "home", tmp_path / "outside"
    outside.mkdir()
    (outside / "spin.csv").write_bytes(files["calibration"].read_bytes())
    env = outside / ".env"
    env.write_text(f"POSTGRES_PASSWORD={SECRET}\nOTHER=1\n")
    (inbox / "AUV-13" / "mission").mkdir(parents=True)
    (inbox / "AUV-13" / "calibration").symlink_to(outside, target_is_directory=True)  # a kind folder
    (inbox / "AUV-14").symlink_to(outside, target_is_directory=True)                 # a vehicle folder
    (inbox / "AUV-13" / "mission" / "x.csv").symlink_to(env)
    (inbox / "AUV-13" / "mission" / "passwd.csv").symlink_to("/etc/passwd")
    (inbox / "AUV-13" / "mission" / "env.csv").write_text(env.read_text())  # a regular file: an excerpt
    lines = []
    results = InboxWatcher(inbox, str(home), interval_s=0.05, echo=lines.append).run_once(settle_s=0.1)

    by_source = {r["source"]: r for r in results}
    links = {"AUV-13/calibration": inbox / "AUV-13" / "failed" / "calibration",
             "AUV-14": inbox / "failed" / "AUV-14",
             "AUV-13/mission/x.csv": inbox / "AUV-13" / "mission" / "failed" / "x.csv",
             "AUV-13/mission/passwd.csv": inbox / "AUV-13" / "mission" / "failed" / "passwd.csv"}
    assert set(by_source) == set(links) | {"AUV-13/mission/env.csv"}
    for source, moved in links.items():
        r = by_source[source]
        assert r["status"] == "failed" and r["error_code"] == "symlink", r
        assert source in r["error"] and "symbolic link" in r["error"]
        assert moved.is_symlink() and r["moved_to"] == str(moved)  # the link itself, in failed/
        sidecar = json.loads((moved.parent / result_name(moved.name)).read_text())
        assert sidecar["source"] == source and sidecar["error_code"] == "symlink"
    assert os.readlink(links["AUV-13/mission/passwd.csv"]) == "/etc/passwd"
    # Nothing outside the inbox was read, moved or created.
    assert sorted(p.name for p in outside.iterdir()) == [".env", "spin.csv"]
    assert env.read_text().startswith("POSTGRES_PASSWORD=")
    assert _trials(home, "AUV-13") == [] and _trials(home, "AUV-14") == []
    # The regular file inside the inbox is no trial log: its name and line, none of its words (issue 25 item 6).
    env_result = by_source["AUV-13/mission/env.csv"]
    assert env_result["status"] == "failed" and "env.csv: line 1: does not look like a trial log" in env_result["error"]
    assert "POSTGRES" not in env_result["error"]
    logged = caplog.text + "".join(capfd.readouterr())
    written = [p.read_text() for p in inbox.rglob("*.result.json")] + lines + [logged]
    assert len(written) >= 11 and "env.csv" in logged  # Prefect logged the refused ingest
    for text in written:
        assert SECRET not in text and "root:x:0:0" not in text and "/bin/bash" not in text, text


TOKEN = "mgc_Zq8LrT5vXw2yB9nK4pD7sF1hJ6mC3aE0gUoIiQxx"  # 46 characters, as the attack's token file


def test_a_token_file_dropped_as_csv_leaks_none_of_its_characters(tmp_path, caplog, capfd):
    """Issue 25 item 6: ``token.csv`` put 23 of its 46 characters into the watcher's log and a
    world-readable ``failed/token.csv.result.json``."""
    inbox, home = tmp_path / "inbox", tmp_path / "home"
    (inbox / "AUV-16" / "calibration").mkdir(parents=True)
    (inbox / "AUV-16" / "calibration" / "token.csv").write_text(TOKEN + "\n")
    lines = []
    results = InboxWatcher(inbox, str(home), interval_s=0.05, echo=lines.append).run_once(settle_s=0.1)

    assert [r["status"] for r in results] == ["failed"]
    assert results[0]["error"].startswith("token.csv: line 1: does not look like a trial log")
    sidecar = inbox / "AUV-16" / "calibration" / "failed" / "token.csv.result.json"
    assert stat.S_IMODE(sidecar.stat().st_mode) == 0o600
    written = [sidecar.read_text(), *lines, caplog.text, "".join(capfd.readouterr())]
    assert any("token.csv" in text for text in written[1:])
    for text in written:  # not even four characters of it in a row
        assert not any(TOKEN[i:i + 4] in text for i in range(len(TOKEN) - 3)), text


#: Polls an inbox as the user ``nobody`` (root, as the tests run, may list any folder):
#: python -c UNPRIVILEGED_POLLS inbox home
UNPRIVILEGED_POLLS = r"""
import json, os, sys
from pipelines.inbox import InboxWatcher
os.setgid(65534)
os.setuid(65534)
lines = []
InboxWatcher(sys.argv[1], sys.argv[2], interval_s=0.01, settle_s=0, echo=lines.append).run(max_polls=3)
print(json.dumps(lines))
"""


def test_an_unreadable_inbox_folder_is_reported_once_and_skipped():
    base = Path(tempfile.mkdtemp(prefix="hardening-inbox-", dir="/tmp"))  # pytest's tmp_path is root's only (0700)
    try:
        base.chmod(0o755)
        inbox = base / "inbox"
        (inbox / "AUV-17" / "calibration").mkdir(parents=True)
        (inbox / "AUV-18").mkdir()
        (inbox / "AUV-18" / "loose.csv").write_text("time\n")  # refused on sight: moved to AUV-18/failed/
        for folder in (base, inbox, inbox / "AUV-18"):
            folder.chmod(0o777)
        (inbox / "AUV-17").chmod(0o000)
        out = subprocess.run([sys.executable, "-c", UNPRIVILEGED_POLLS, str(inbox), str(base / "home")],
                             capture_output=True, text=True, timeout=120,
                             env=dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2])))
        assert out.returncode == 0, out.stderr[-2000:]
        lines = json.loads(out.stdout.strip().splitlines()[-1])
        unreadable = [line for line in lines if "AUV-17" in line]
        assert len(unreadable) == 1, lines  # once, not at every poll
        assert unreadable[0].startswith("skipped    AUV-17: the watcher cannot list this folder (Permission denied)")
        assert not any("poll failed" in line for line in lines), lines
        # The rest of the inbox is still watched: the misplaced log beside it was handled.
        assert any(line.startswith("failed     AUV-18/loose.csv") for line in lines), lines
        assert (inbox / "AUV-18" / "failed" / "loose.csv").exists()
    finally:
        (inbox / "AUV-17").chmod(0o755)
        shutil.rmtree(base)


def test_odd_entries_each_get_a_result_and_nothing_jams(tmp_path, axis_aligned_set):
    _, files = axis_aligned_set
    inbox, home = tmp_path / "inbox", tmp_path / "home"
    mission = inbox / "AUV-15" / "mission"
    mission.mkdir(parents=True)
    (mission / "failed").write_text("not a folder\n")           # in the way of failed/
    (mission / "processed").write_text("not a folder either\n")  # in the way of processed/
    long_name = "m" * 250 + ".csv"                               # 254 characters
    (mission / long_name).write_bytes(files["validation"].read_bytes())
    (mission / "dir.csv").mkdir()
    (mission / "dir.csv" / "inner.csv").write_text("time\n")
    os.mkfifo(mission / "pipe.csv")
    (inbox / "root.csv").write_bytes(files["out_and_back"].read_bytes())
    (inbox / "AUV-15" / "loose.csv").write_text("time\n")
    (inbox / "README.txt").write_text("drop logs at <vehicle>/<kind>/\n")
    (mission / "still.csv.part").write_text("time,")
    (mission / "still.csv.tmp").write_text("time,")
    lines = []
    watcher = InboxWatcher(inbox, str(home), interval_s=0.05, echo=lines.append)
    results = watcher.run_once(settle_s=0.1)

    by_source = {r["source"]: r for r in results}
    assert set(by_source) == {"AUV-15/mission/failed", "AUV-15/mission/processed", f"AUV-15/mission/{long_name}",
                              "AUV-15/mission/dir.csv", "AUV-15/mission/pipe.csv", "root.csv", "AUV-15/loose.csv"}
    codes = {s: r.get("error_code") for s, r in by_source.items()}
    assert codes == {"AUV-15/mission/failed": "in_the_way", "AUV-15/mission/processed": "in_the_way",
                     f"AUV-15/mission/{long_name}": None, "AUV-15/mission/dir.csv": "not_a_file",
                     "AUV-15/mission/pipe.csv": "not_a_file", "root.csv": "misplaced", "AUV-15/loose.csv": "misplaced"}
    assert (mission / "failed").is_dir() and (mission / "processed").is_dir()
    assert (mission / "failed" / "failed").read_text() == "not a folder\n"
    assert (mission / "failed" / "processed").read_text() == "not a folder either\n"
    assert (mission / "failed" / "dir.csv" / "inner.csv").exists()
    assert (inbox / "failed" / "root.csv").exists() and (inbox / "AUV-15" / "failed" / "loose.csv").exists()
    # The 254-character name is processed; its result file has a shortened name that says the full one.
    done = by_source[f"AUV-15/mission/{long_name}"]
    assert done["status"] == "processed" and done["processing"]["action"] == "waiting"
    assert (mission / "processed" / long_name).exists()
    sidecar_name = result_name(long_name)
    assert len(sidecar_name.encode()) <= 250 and sidecar_name.endswith(".result.json") and done["result_file"] == sidecar_name
    assert json.loads((mission / "processed" / sidecar_name).read_text())["file"] == long_name
    # Every case is logged; writers' names and a README are left alone; the next poll finds nothing to do.
    for source in by_source:
        assert any(source in line for line in lines), (source, lines)
    assert (mission / "still.csv.part").exists() and (mission / "still.csv.tmp").exists()
    assert (inbox / "README.txt").exists()
    time.sleep(0.15)
    assert watcher.poll() == []


def test_a_file_deleted_mid_ingest_does_not_stop_the_watcher(tmp_path, axis_aligned_set, monkeypatch):
    _, files = axis_aligned_set
    inbox, home = tmp_path / "inbox", tmp_path / "home"
    folder = inbox / "AUV-16" / "mission"
    folder.mkdir(parents=True)
    Store.open(home)
    monkeypatch.setenv("MAGCAL_TEST_HOOK", "ingest_mid_write")
    monkeypatch.setenv("MAGCAL_TEST_HOOK_SLEEP", "1.5")
    target = folder / "gone.csv"
    target.write_bytes(files["validation"].read_bytes())
    deleter = subprocess.Popen([sys.executable, "-c", DELETER, str(home / ".hook-ingest_mid_write"), str(target)])
    lines = []
    watcher = InboxWatcher(inbox, str(home), interval_s=0.3, settle_s=0.2, echo=lines.append)
    handled = watcher.run(max_polls=3)
    deleter.wait(timeout=60)
    assert handled == 1 and not target.exists()
    sidecar = json.loads((folder / "processed" / result_name("gone.csv")).read_text())
    assert sidecar["status"] == "processed" and "removed" in sidecar["warning"]
    assert [t.n_rows for t in _trials(home, "AUV-16")] == [_rows(files["validation"])]
    # ...and it goes on with the next file.
    monkeypatch.delenv("MAGCAL_TEST_HOOK")
    (folder / "next.csv").write_bytes(files["out_and_back"].read_bytes())
    assert watcher.run(max_polls=3) == 1 and (folder / "processed" / "next.csv").exists()


@pytest.mark.parametrize("text, expected", [
    ("POSTGRES_PASSWORD=hunter2", "POSTGRES_PASSWORD=…"),
    ("root:x:0:0:root:/root:/bin/bash", "root:x:0:0:root:/root:/…"),
    ("a\x00b\nc", "a?b?c"),
    ("12.5", "12.5"),
])
def test_content_excerpt(text, expected):
    assert content_excerpt(text) == expected


def test_safe_error_text_drops_what_pyarrow_quoted():
    e = IngestError(f"cannot be read as CSV: CSV parse error: Expected 8 columns, got 3: TOKEN={SECRET},1,2",
                    file="x.csv")
    assert safe_error_text(e) == "x.csv: cannot be read as CSV"
    e = IngestError("is not a number", file="x.csv", column="mag_x", row=3, value=f"TOKEN={SECRET}")
    assert safe_error_text(e) == "x.csv: column 'mag_x', data row 3, value 'TOKEN=…': is not a number"
