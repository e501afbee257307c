"""``magcal watch`` and ``magcal apply`` as users run them (issue 13 items 4-5, issue 15 item 7).

Real ``magcal`` subprocesses, each with its own Prefect home and Prefect's temporary server
(no PREFECT_API_URL): SIGTERM must stop the watcher and that server; ``watch --once`` says how
many files failed and exits 1 then; ``apply`` of a file that is no trial log never quotes it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from service_helpers import process_alive, process_cmdline

REPO = Path(__file__).resolve().parents[2]
MAGCAL = REPO / ".venv" / "bin" / "magcal"
SECRET = "hunter2-very-secret"
HEADER = "mag_x,mag_y,mag_z,roll_deg,pitch_deg"


def _env(tmp_path: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    env.update(PREFECT_HOME=str(tmp_path / "prefect-home"), PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="90",
               PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1", OPENBLAS_NUM_THREADS="1")
    return env


def _command() -> list[str]:
    return [str(MAGCAL)] if MAGCAL.exists() else [sys.executable, "-m", "services.cli"]


def magcal(tmp_path: Path, *args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run(_command() + [str(a) for a in args], capture_output=True, text=True, env=_env(tmp_path),
                          cwd=REPO, timeout=timeout)


def _children() -> dict[int, list[int]]:
    """Parent pid → child pids, of every process on the machine (from /proc)."""
    tree: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            text = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(text.rsplit(")", 1)[1].split()[1])
        tree.setdefault(ppid, []).append(int(entry))
    return tree


def _descendants(pid: int) -> list[int]:
    tree, found, todo = _children(), [], [pid]
    while todo:
        for child in tree.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def _drop(inbox: Path, vehicle: str, kind: str, name: str, data: bytes) -> Path:
    folder = inbox / vehicle / kind
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_bytes(data)
    return folder / name


def test_sigterm_stops_the_watcher_and_the_prefect_server_it_started(tmp_path, trial_files):
    inbox, home = tmp_path / "inbox", tmp_path / "home"
    folder = _drop(inbox, "AUV-31", "mission", "survey.csv", trial_files["files"]["validation"].read_bytes()).parent
    log = open(tmp_path / "watch.err", "w")
    proc = subprocess.Popen(_command() + ["watch", str(inbox), "--home", str(home), "--interval", "0.5",
                                          "--settle", "0.5"], stdout=subprocess.PIPE, stderr=log, text=True,
                            env=_env(tmp_path), cwd=REPO)
    survivors = []
    try:
        deadline = time.monotonic() + 240
        while not (folder / "processed" / "survey.csv.result.json").exists():
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "watch.err").read_text()
            time.sleep(0.25)
        children = _descendants(proc.pid)
        assert any("uvicorn" in process_cmdline(pid) for pid in children), [process_cmdline(p) for p in children]
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=90)
        deadline = time.monotonic() + 15  # the server's own shutdown, then its reaping
        while any(process_alive(pid) for pid in children) and time.monotonic() < deadline:
            time.sleep(0.2)
        survivors = [(pid, process_cmdline(pid)) for pid in children if process_alive(pid)]
        assert survivors == []
        err = (tmp_path / "watch.err").read_text()
        assert code == 0, err
        assert "SIGTERM: stopping" in err and "stopped" in err and "Traceback" not in err
        result = json.loads((folder / "processed" / "survey.csv.result.json").read_text())
        assert result["status"] == "processed" and result["processing"]["action"] == "waiting"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid, _ in survivors:  # orphans of this test's own watcher, by their id
            os.kill(pid, signal.SIGKILL)
        log.close()


def test_watch_once_exits_1_when_a_file_failed_and_says_how_many(tmp_path, trial_files):
    inbox, home = tmp_path / "inbox", tmp_path / "home"
    files = trial_files["files"]
    _drop(inbox, "AUV-32", "mission", "good.csv", files["validation"].read_bytes())
    _drop(inbox, "AUV-32", "mission", "bad.csv", (files["validation"].read_text()[:200] + ",,\n").encode())
    proc = magcal(tmp_path, "watch", inbox, "--once", "--settle", "0.5", "--home", home)
    assert proc.returncode == 1, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "2 file(s) handled: 1 processed, 1 failed"
    assert "Traceback" not in proc.stderr
    assert (inbox / "AUV-32" / "mission" / "failed" / "bad.csv").exists()

    _drop(inbox, "AUV-32", "mission", "next.csv", files["out_and_back"].read_bytes())
    proc = magcal(tmp_path, "watch", inbox, "--once", "--settle", "0.5", "--home", home, "--json")
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout)
    assert [(r["file"], r["status"]) for r in results] == [("next.csv", "processed")]


@pytest.mark.parametrize("name, content", [
    (".env", f"POSTGRES_PASSWORD={SECRET}\nOTHER=1\n"),
    ("values.csv", f"{HEADER}\nTOKEN={SECRET},1,2,3,4\n"),
    ("ragged.csv", f"{HEADER}\n1,2,3,4,5\nPOSTGRES_PASSWORD={SECRET}\n"),
    ("pipes.csv", f"{HEADER}\n1,2,3,4,5\n1,2,3,4,{SECRET}\n"),
])
def test_apply_of_a_file_that_is_no_trial_log_does_not_quote_it(seeded, tmp_path, name, content):
    source = tmp_path / name
    source.write_text(content)
    proc = magcal(tmp_path, "apply", "--vehicle", "AUV-01", source, "-o", tmp_path / "out.csv", "--home",
                  seeded.home, timeout=120)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("magcal: error: "), proc.stderr
    assert name in lines[0] and SECRET not in proc.stderr + proc.stdout and "POSTGRES_PASSWORD" not in lines[0]
    assert not (tmp_path / "out.csv").exists()


def test_sigterm_in_the_middle_of_an_ingest_leaves_the_file_for_the_next_start(tmp_path, trial_files):
    """The ingest is held inside its flow (the store's fault hook) when SIGTERM arrives: Prefect's
    own SIGTERM bridge ends the flow, the watcher stops quietly, the file stays where it was."""
    inbox, home = tmp_path / "inbox", tmp_path / "home"
    target = _drop(inbox, "AUV-33", "mission", "survey.csv", trial_files["files"]["validation"].read_bytes())
    env = dict(_env(tmp_path), MAGCAL_TEST_HOOK="ingest_mid_write", MAGCAL_TEST_HOOK_SLEEP="120")
    log = open(tmp_path / "watch.err", "w")
    proc = subprocess.Popen(_command() + ["watch", str(inbox), "--home", str(home), "--interval", "0.5",
                                          "--settle", "0.5"], stdout=subprocess.PIPE, stderr=log, text=True,
                            env=env, cwd=REPO)
    survivors = []
    try:
        deadline = time.monotonic() + 240
        while not (home / ".hook-ingest_mid_write").exists():
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "watch.err").read_text()
            time.sleep(0.25)
        children = _descendants(proc.pid)
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=90)
        deadline = time.monotonic() + 15
        while any(process_alive(pid) for pid in children) and time.monotonic() < deadline:
            time.sleep(0.2)
        survivors = [(pid, process_cmdline(pid)) for pid in children if process_alive(pid)]
        assert survivors == []
        err = (tmp_path / "watch.err").read_text()
        assert code == 0 and "stopped" in err and "Traceback" not in err, err
        assert target.exists() and not (target.parent / "processed").exists()
        assert not (target.parent / "failed").exists()
        from storage.store import Store
        assert Store.open(home).trials.list("AUV-33")[1] == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid, _ in survivors:
            os.kill(pid, signal.SIGKILL)
        log.close()
