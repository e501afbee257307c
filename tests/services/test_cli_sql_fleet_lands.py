"""Issue 29, done when: an engineer holds the analytics copy open for the whole test while the
fleet keeps landing — ``magcal ingest``, ``magcal calibrate`` (a publication) and the inbox
(``magcal watch --once``) — and every one goes on without a refusal or a wait; a reader opening
the copy sees the new version within a second of its publication; ``magcal sql`` answers.

All real processes: the holder (a DuckDB connection kept open read-only, queried every 0.2 s),
a poller (a fresh read-only connection every 50 ms), and the ``magcal`` commands with Prefect's
temporary server.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
MAGCAL = REPO / ".venv" / "bin" / "magcal"

#: Holds the copy open on one connection; every 0.2 s counts the trials it sees (or the error);
#: prints the set of counts seen and the errors when its stdin closes.
_HOLDER = r"""
import sys, threading, time, json, duckdb
started = time.monotonic()
con = duckdb.connect(sys.argv[1], read_only=True)
seen, errors, stop = set(), [], threading.Event()
def poll():
    while not stop.is_set():
        try:
            seen.add(con.execute("SELECT count(*) FROM trials").fetchone()[0])
        except Exception as e:
            errors.append(str(e))
        stop.wait(0.2)
thread = threading.Thread(target=poll); thread.start()
print("ready", flush=True)
sys.stdin.read()
stop.set(); thread.join()
print(json.dumps({"seen": sorted(seen), "errors": errors, "held_s": time.monotonic() - started}), flush=True)
"""

#: Opens the copy afresh every 50 ms until AUV-01 has a published version; prints when it first
#: saw it and the version's publication time (the catalog's, UTC).
_POLLER = r"""
import sys, time, json, duckdb
deadline = time.monotonic() + float(sys.argv[2])
while time.monotonic() < deadline:
    con = duckdb.connect(sys.argv[1], read_only=True)
    try:
        row = con.execute("SELECT version, epoch(published_at) FROM published WHERE vehicle_id = 'AUV-01'").fetchone()
    finally:
        con.close()
    if row is not None:
        print(json.dumps({"version": row[0], "published_at": row[1], "seen_at": time.time()}), flush=True)
        break
    time.sleep(0.05)
"""


def _env(tmp_path: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API") and k != "MAGCAL_CATALOG_URL"}
    env.update(PREFECT_HOME=str(tmp_path / "prefect-home"), PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="300",
               PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1", OPENBLAS_NUM_THREADS="1",
               PYTHONPATH=str(REPO))
    return env


def _magcal(tmp_path: Path, *args, timeout=600) -> subprocess.CompletedProcess:
    command = [str(MAGCAL)] if MAGCAL.exists() else [sys.executable, "-m", "services.cli"]
    return subprocess.run(command + [str(a) for a in args], capture_output=True, text=True, env=_env(tmp_path),
                          cwd=REPO, timeout=timeout)


def _landed(proc: subprocess.CompletedProcess, code: int = 0) -> None:
    assert proc.returncode == code, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    assert "Could not set lock" not in proc.stderr and "cannot be opened" not in proc.stderr, proc.stderr


def test_the_fleet_lands_while_an_engineer_holds_the_copy_open(tmp_path, trial_files):
    files, home, inbox = trial_files["files"], tmp_path / "home", tmp_path / "inbox"
    _landed(_magcal(tmp_path, "ingest", files["calibration"], "--vehicle", "AUV-01", "--kind", "calibration",
                    "--home", home))
    path = _magcal(tmp_path, "sql", "--path", "--home", home)
    _landed(path)
    copy = Path(path.stdout.strip())
    assert copy == home / "analytics.duckdb" and copy.exists()

    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(copy)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=_env(tmp_path))
    poller = None
    try:
        assert holder.stdout.readline().strip() == "ready"
        for kind in ("out_and_back", "validation"):
            started = time.monotonic()
            _landed(_magcal(tmp_path, "ingest", files[kind], "--vehicle", "AUV-01", "--kind", kind, "--home", home))
            assert time.monotonic() - started < 60.0
        poller = subprocess.Popen([sys.executable, "-c", _POLLER, str(copy), "900"], stdout=subprocess.PIPE,
                                  text=True, env=_env(tmp_path))
        calibrated = _magcal(tmp_path, "calibrate", "--vehicle", "AUV-01", "--json", "--home", home)
        _landed(calibrated)
        seen = json.loads(poller.communicate(timeout=120)[0])
        assert seen["version"] == 1
        # The publication, as vehicles see it: the published document, written once the version's
        # transaction committed (published_at, the catalog's clock inside that transaction, is earlier).
        published = (home / "published" / "AUV-01.json").stat().st_mtime
        lag_s = seen["seen_at"] - published
        assert lag_s < 1.0, f"the copy showed the new version {lag_s:.2f} s after its publication"
        print(f"\nthe copy showed version 1 {lag_s:.3f} s after the published document was written, "
              f"{seen['seen_at'] - seen['published_at']:.3f} s after its transaction's clock")  # pytest -s

        answer = _magcal(tmp_path, "sql", "--json", "--home", home,
                         "SELECT vehicle_id, version, n_gates_failed FROM published")
        _landed(answer)
        assert json.loads(answer.stdout) == [{"vehicle_id": "AUV-01", "version": 1, "n_gates_failed": 0}]

        spin = inbox / "AUV-02" / "calibration"  # another vehicle's spin test lands in the inbox
        spin.mkdir(parents=True)
        (spin / "spin.parquet").write_bytes(files["parquet"].read_bytes())
        _landed(_magcal(tmp_path, "watch", inbox, "--once", "--settle", "0.5", "--home", home))
        assert (spin / "processed" / "spin.parquet").exists()
        counted = _magcal(tmp_path, "sql", "--csv", "--home", home,
                          "SELECT vehicle_id, count(*) AS n FROM trials GROUP BY ALL ORDER BY ALL")
        _landed(counted)
        assert counted.stdout.splitlines() == ["vehicle_id,n", "AUV-01,3", "AUV-02,1"]
    finally:
        if poller is not None and poller.poll() is None:
            poller.kill()
            poller.wait()
        out, _ = holder.communicate(input="", timeout=60)
    held = json.loads(out.strip().splitlines()[-1])
    assert held["errors"] == [] and held["seen"] == [1]  # its snapshot, whole, all along
    assert held["held_s"] > 10.0  # open through every command above


def test_magcal_sql_without_a_store_refuses_and_creates_nothing(tmp_path):
    home = tmp_path / "typo-home"
    for args in (["SELECT 1"], ["--path"], []):
        proc = _magcal(tmp_path, "sql", *args, "--home", home, timeout=120)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and lines == [f"magcal: error: no store at {home} (set MAGCAL_HOME or --home)"], \
            proc.stderr
    assert not home.exists()
