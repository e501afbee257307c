"""Issue 13 reliability campaign for the store: lost and damaged catalogs, SIGKILLs at every fault
point and at random moments, killed calibrations. Prints one line per case family and a total,
as ``cases tried / held``; exit 1 when any case did not hold.

``python scripts/store_reliability.py [--rounds N]`` (real processes, real DuckDB files; a few
minutes on two cores). A case *holds* when nothing stored was lost, nothing half-done is visible,
the error (if any) is the right one-line advice, and afterwards ``check_store`` finds catalog and
files in agreement.
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests" / "storage")]

import duckdb  # noqa: E402

from storage_helpers import document, trial_columns, write_csv  # noqa: E402
from storage.store import Store  # noqa: E402
from storage.errors import CatalogDamagedError, CatalogMissingError  # noqa: E402
from storage.repair import check_store, repair_store  # noqa: E402

WORKER = str(REPO / "tests" / "storage" / "_worker.py")
RUN_WORKER = str(REPO / "tests" / "storage" / "_run_worker.py")
ENV = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
ENV.pop("MAGCAL_TEST_HOOK", None)


def populated(root: Path, seed: int) -> Path:
    home = root / "home"
    store = Store.open(home)
    for i, kind in enumerate(("calibration", "out_and_back", "validation")):
        store.trials.ingest_file(write_csv(root / f"{kind}.csv", trial_columns(600, seed=100 * seed + i)),
                          vehicle_id="AUV-01", kind=kind, units="mG")
    store.versions.add("AUV-01", document(), status="published")
    store.versions.add("AUV-01", document(bias=(1, 2, 3)), status="published")
    store.versions.add("AUV-01", document(bias=(4, 5, 6)), status="rejected")
    store.versions.rollback("AUV-01", 1, "ops", "campaign")
    store.tokens.create("engineer")
    return home


def content(home: Path) -> tuple:
    con = duckdb.connect(str(home / "catalog.duckdb"), read_only=True)
    try:
        return (con.execute("SELECT trial_id, vehicle_id, kind, n_rows, content_sha256, file_sha256 FROM trials "
                            "ORDER BY ALL").fetchall(),
                con.execute("SELECT vehicle_id, version, status, document FROM coefficient_versions "
                            "ORDER BY ALL").fetchall(),
                con.execute("SELECT action, version, previous_version FROM audit_log ORDER BY id").fetchall())
    finally:
        con.close()


def files(home: Path) -> dict:
    return {p.relative_to(home).as_posix(): p.read_bytes() for d in ("trials", "published", "auth")
            for p in (home / d).rglob("*") if p.is_file()}


def case_missing(root: Path, seed: int) -> bool:
    home = populated(root, seed)
    before, data = content(home), files(home)
    (home / "catalog.duckdb").unlink()
    out = subprocess.run([sys.executable, "-m", "services.cli", "fleet", "--home", str(home)], env=ENV,
                         capture_output=True, text=True, timeout=120)
    refused = (out.returncode == 2 and "magcal store repair" in out.stderr
               and len(out.stderr.strip().splitlines()) == 1 and files(home) == data)
    try:
        Store.open(home)
        refused = False
    except CatalogMissingError:
        pass
    repair_store(home)
    return refused and content(home) == before and check_store(home).ok


def case_damaged(root: Path, seed: int, how: str) -> bool:
    home = populated(root, seed)
    before = content(home)
    path = home / "catalog.duckdb"
    data = bytearray(path.read_bytes())
    if how == "empty":
        data = b""
    elif how == "bad header":
        data[:4096] = bytes(4096)
    elif how.startswith("truncated"):
        data = data[:int(len(data) * float(how.split()[1]))]
    elif how.startswith("bytes flipped"):
        at = int(len(data) * float(how.split()[2]))
        data[at:at + 64] = bytes(b ^ 0xFF for b in data[at:at + 64])
    path.write_bytes(bytes(data))
    try:
        store = Store.open(home)
        store.trials.list(), store.versions.list("AUV-01"), store.versions.audit_log(), store.tokens.list()
        advised = True  # the damage hit no block in use: nothing to advise, the store works
    except CatalogDamagedError as e:
        advised = "magcal store repair" in str(e) and "another program" not in str(e)
    except Exception:
        advised = False
    report = repair_store(home)
    kept = any(p.name.startswith("catalog.duckdb.") for p in home.iterdir()) or not report.repaired
    after = content(home)
    return advised and kept and after[0] == before[0] and after[1] == before[1] and check_store(home).ok


def kill_at_hook(home: Path, hook: str, cmd: list[str]) -> bool:
    proc = subprocess.Popen(cmd, env=dict(ENV, MAGCAL_TEST_HOOK=hook), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    marker = home / f".hook-{hook}"
    deadline = time.monotonic() + 120
    while not marker.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            return False
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    marker.unlink()
    return True


def case_hook(root: Path, seed: int, hook: str) -> bool:
    home = populated(root, seed)
    path = write_csv(root / "new.csv", trial_columns(5000, seed=999 + seed))
    n_trials = Store.open(home).trials.list()[1]
    if hook.startswith("ingest"):
        cmd = [sys.executable, WORKER, "ingest", str(home), str(path), "AUV-01"]
    elif hook == "repair_before_swap":
        (home / "catalog.duckdb").write_bytes(b"")
        cmd = [sys.executable, "-m", "services.cli", "store", "repair", "--home", str(home)]
    else:
        cmd = [sys.executable, WORKER, "publish", str(home), "AUV-01"]
    if not kill_at_hook(home, hook, cmd):
        return False
    if hook == "repair_before_swap":
        repair_store(home)
    store = Store.open(home)
    trials = store.trials.list()[1]
    expected = {"ingest_mid_write": n_trials, "ingest_before_commit": n_trials, "ingest_after_commit": n_trials + 1}
    ok = trials == expected.get(hook, n_trials)
    published = store.versions.latest_published("AUV-01")["version"]
    ok = ok and store.versions.read_published("AUV-01")["version"] == published
    return ok and check_store(home).ok


def case_random_kill(root: Path, seed: int) -> bool:
    """SIGKILL an ingest+publish worker at a random moment; whatever it got to must be whole."""
    home = populated(root, seed)
    path = write_csv(root / "big.csv", trial_columns(60_000, seed=5000 + seed))
    proc = subprocess.Popen([sys.executable, WORKER, "ingest", str(home), str(path), "AUV-02"], env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(random.Random(seed).uniform(0.3, 3.0))
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    store = Store.open(home)
    n = store.trials.list(vehicle_id="AUV-02")[1]
    whole = n == 0 or store.trials.load(store.trials.list(vehicle_id="AUV-02")[0][0].trial_id).n_samples == 60_000
    return whole and check_store(home).ok and list((home / "tmp").iterdir()) == []


def case_killed_run(root: Path, seed: int) -> bool:
    home = populated(root, seed)
    proc = subprocess.Popen([sys.executable, RUN_WORKER, str(home), "create", "AUV-01"], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    run_id = proc.stdout.readline().strip()
    running_before = Store.open(home).runs.list(status="running")[1]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stdout.close()
    store = Store.open(home)
    run = store.runs.get(run_id)
    return (running_before == 1 and run["status"] == "failed" and run["error"].startswith("abandoned")
            and store.runs.list(status="running")[1] == 0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--rounds", type=int, default=3)
    a = p.parse_args(argv)
    families = [("catalog removed: refused, then repaired", lambda r, s: case_missing(r, s))]
    for how in ("empty", "bad header", "truncated 0.1", "truncated 0.33", "truncated 0.5", "truncated 0.9",
                "bytes flipped 0.3", "bytes flipped 0.6"):
        families.append((f"catalog damaged ({how}): advice, moved aside, repaired",
                         lambda r, s, how=how: case_damaged(r, s, how)))
    for hook in ("ingest_mid_write", "ingest_before_commit", "ingest_after_commit", "publish_before_commit",
                 "publish_after_commit", "repair_before_swap"):
        families.append((f"SIGKILL at {hook}", lambda r, s, hook=hook: case_hook(r, s, hook)))
    families.append(("SIGKILL of an ingest at a random moment", case_random_kill))
    families.append(("SIGKILL of a calibrating process: run failed, not running", case_killed_run))
    tried = held = 0
    for name, case in families:
        ok = 0
        for s in range(a.rounds):
            root = Path(tempfile.mkdtemp(prefix="magcal-rel-"))
            try:
                ok += bool(case(root, s))
            except Exception as e:  # a crash of the case is a case that did not hold
                print(f"  {name} round {s}: {type(e).__name__}: {e}", file=sys.stderr)
            finally:
                shutil.rmtree(root, ignore_errors=True)
        tried, held = tried + a.rounds, held + ok
        print(f"{name}: {a.rounds} tried, {ok} held", flush=True)
    print(f"total: {tried} tried, {held} held")
    return 0 if held == tried else 1


if __name__ == "__main__":
    raise SystemExit(main())
