"""Fixtures of the API tests: seeded stores, in-process clients and a real uvicorn server.

A seeded store holds simulated trial logs of AUV-01 (calibration, out-and-back, validation),
three coefficient versions of AUV-01 (v1 superseded, v2 published, v3 rejected) built from a
real calibration of those logs, one published version of AUV-02, a finished calibration run,
and tokens of every role (plus a revoked one). No Prefect: versions are stored directly.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
# Other folders' tests import this module (tests.services.conftest): its helpers must resolve then too.
if str(Path(__file__).parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).parent))

from service_helpers import Seed, copy_seed, make_client  # noqa: E402,F401  (fixtures below use them)
from calibration.method import run_record  # noqa: E402
from calibration.record import record_json  # noqa: E402
from storage.store import Store  # noqa: E402


@pytest.fixture(scope="session")
def trial_files(tmp_path_factory) -> dict:
    """AUV-01's simulated logs as CSV (and the spin test as Parquet), and a real calibration of them."""
    from calibration.method import calibrate
    from calibration.simulate import simulate_fleet_vehicle, write_trial_csv

    folder = tmp_path_factory.mktemp("trials")
    sim = simulate_fleet_vehicle("AUV-01")
    trials = {"calibration": sim.calibration.trial, "out_and_back": sim.out_and_back.trial,
              "validation": sim.validation.trial}
    files = {}
    for kind, trial in trials.items():
        files[kind] = folder / f"{kind}.csv"
        write_trial_csv(files[kind], trial)
    # A second, different spin test as Parquet (different bytes → a different trial).
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq
    other = simulate_fleet_vehicle("AUV-01", seed=7).calibration.trial
    write_trial_csv(folder / "other.csv", other)
    files["parquet"] = folder / "other.parquet"
    pq.write_table(pcsv.read_csv(folder / "other.csv"), files["parquet"])
    result = calibrate(trials["calibration"], trials["out_and_back"], trials["validation"])
    return {"files": files, "result": result}


def seed_store(home: Path, trial_files: dict) -> Seed:
    store = Store.open(home)
    seed = Seed(home=store.home, files=dict(trial_files["files"]))
    for kind in ("calibration", "out_and_back", "validation"):
        rec = store.trials.ingest_file(seed.files[kind], vehicle_id="AUV-01", kind=kind, source_name=f"{kind}.csv")
        seed.trial_ids[kind] = rec.trial_id
    result = trial_files["result"]
    doc = result.document(vehicle_id="AUV-01", trials=dict(seed.trial_ids))
    record = run_record(result, vehicle_id="AUV-01")  # the steps as the flow records them
    run_id = store.runs.create("AUV-01", inputs={"trials": dict(seed.trial_ids)},
                              parameters=record_json(record.parameters))
    for step in record.steps:  # the backstep step's passes are recorded with it
        store.runs.record_step(run_id, dataclasses.replace(step, duration_s=0.1))
    store.versions.add("AUV-01", dict(doc, bias=[b + 1.0 for b in doc["bias"]]), status="published")   # v1
    v2 = store.versions.add("AUV-01", doc, status="published", run_id=run_id)                             # v2
    store.versions.add("AUV-01", dict(doc, bias=[b - 1.0 for b in doc["bias"]]), status="rejected",
                      reasons=[{"code": "validation_heading_rms", "message": "heading RMS 2.4 deg > 2.0 deg"}])  # v3
    store.runs.finish(run_id, "succeeded", metrics=record_json(record.metrics), gates=record_json(record.gates),
                     version=v2["version"])
    store.versions.add("AUV-02", dict(doc, vehicle_id="AUV-02"), status="published")
    seed.run_id = run_id
    for name, role, vehicle in (("admin", "admin", None), ("engineer", "engineer", None),
                                ("vehicle1", "vehicle", "AUV-01"), ("vehicle2", "vehicle", "AUV-02"),
                                ("vehicle3", "vehicle", "AUV-03"), ("revoked", "engineer", None)):
        token_id, secret = store.tokens.create(role, vehicle_id=vehicle, label=f"test {name}")
        seed.tokens[name], seed.token_ids[name] = secret, token_id
    store.tokens.revoke(seed.token_ids["revoked"])
    return seed


@pytest.fixture(scope="session")
def template(tmp_path_factory, trial_files) -> Seed:
    """One seeded store, copied for each user (seeding costs seconds, a copy milliseconds)."""
    return seed_store(tmp_path_factory.mktemp("template") / "home", trial_files)


@pytest.fixture(scope="module")
def seeded(tmp_path_factory, template) -> Seed:
    """A seeded store shared by a module's read-only tests."""
    return copy_seed(template, tmp_path_factory.mktemp("seeded") / "home")


@pytest.fixture
def fresh(tmp_path, template) -> Seed:
    """A seeded store of one test's own (for tests that change it)."""
    return copy_seed(template, tmp_path / "home")


@pytest.fixture(scope="module")
def client(seeded):
    with make_client(seeded) as c:
        yield c


@pytest.fixture
def fresh_client(fresh):
    with make_client(fresh) as c:
        yield c


# ---- a real uvicorn server -------------------------------------------------------------------

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveServer:
    def __init__(self, home: Path, *, workers: int = 1, env: dict | None = None):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        e = dict(os.environ)
        e["PYTHONPATH"] = str(REPO) + os.pathsep + e.get("PYTHONPATH", "")
        e["MAGCAL_HOME"] = str(home)
        e.update(env or {})
        self.log = open(Path(home) / "server.log", "wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "services.server", "--home", str(home), "--host",
                                      "127.0.0.1", "--port", str(self.port), "--workers", str(workers)],
                                     cwd=REPO, env=e, stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 30
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited: {(Path(home) / 'server.log').read_text()[-2000:]}")
            try:
                if httpx.get(self.url + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("the server did not answer /healthz within 30 s")
            time.sleep(0.1)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


@pytest.fixture(scope="session")
def live(tmp_path_factory, template):
    """A seeded store served by a real uvicorn process on a free loopback port (one per session:
    test_live.py runs before test_schemathesis.py, whose fuzzing may change the store)."""
    seed = copy_seed(template, tmp_path_factory.mktemp("live") / "home")
    server = LiveServer(seed.home)
    try:
        yield seed, server
    finally:
        server.stop()
