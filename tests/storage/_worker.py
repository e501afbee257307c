"""A separate process that uses a store, for the concurrency and crash tests (run as a script)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from storage_helpers import document, trial_columns, write_csv  # noqa: E402
from storage.store import Store  # noqa: E402


def load(home: str, worker: int, n_ingest: int, n_publish: int, shared_csv: str, go: str) -> dict:
    while not Path(go).exists():
        time.sleep(0.005)
    store = Store.open(home)
    out = {"trials": [], "versions": [], "shared_created": None}
    for i in range(n_ingest):
        path = write_csv(Path(home).parent / f"w{worker}-{i}.csv", trial_columns(300, seed=1000 * worker + i))
        out["trials"].append(store.trials.ingest_file(path, vehicle_id=f"V-{worker}", kind="calibration").trial_id)
        doc = store.versions.add("FLEET-1", document(bias=(worker, i, 0)), status="published",
                                input_key=f"w{worker}-{i}")
        out["versions"].append(doc["version"])
        store.versions.latest_published("FLEET-1")
        store.sql("SELECT count(*) FROM samples")
    for i in range(n_publish):
        store.versions.add(f"V-{worker}", document(), status="published" if i % 2 == 0 else "rejected")
    out["shared_created"] = store.trials.ingest_file(shared_csv, vehicle_id="SHARED", kind="mission").created
    return out


def main(argv: list[str]) -> None:
    action, home, *rest = argv
    if action == "load":
        worker, n_ingest, n_publish, shared_csv, go = rest
        result = load(home, int(worker), int(n_ingest), int(n_publish), shared_csv, go)
    elif action == "ingest":
        path, vehicle_id = rest
        result = Store.open(home).trials.ingest_file(path, vehicle_id=vehicle_id, kind="calibration").to_dict()
    elif action == "publish":
        (vehicle_id,) = rest
        result = Store.open(home).versions.add(vehicle_id, document(bias=(9, 9, 9)), status="published")
    elif action == "store_new_version":  # the publication decision of every level, as the flow's task runs it
        vehicle_id, input_key = rest
        from calibration.coefficients import CoefficientSet
        from fleet.calibration_run import CalibrationRun
        store = Store.open(home)
        found = store.versions.find_by_input_key(vehicle_id, input_key)  # as CalibrationRun.start looks first
        if found is not None:
            print(json.dumps({"reused": True, "version": found["version"], "status": found["status"]}))
            return
        run_id = store.runs.create(vehicle_id, inputs={"trials": {}}, parameters={})
        print(json.dumps({"run_id": run_id}), flush=True)
        doc = document(quality={"gates_passed": True})
        stored, _ = CalibrationRun(store).decide_and_store(run_id, vehicle_id, doc, CoefficientSet.from_document(doc),
                                                           [], {}, input_key, 0.1)
        result = {"reused": False, "run_id": run_id, "version": stored["version"], "status": stored["status"]}
    elif action == "rollback":
        vehicle_id, version = rest
        result = Store.open(home).versions.rollback(vehicle_id, int(version), "crash-test", "testing a kill")
    else:
        raise SystemExit(f"unknown action {action}")
    print(json.dumps(result))


if __name__ == "__main__":
    main(sys.argv[1:])
