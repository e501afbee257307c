"""A calibration submitted to a real ``magcal up``'s worker (pipelines/submission.py): the caller
streams one line per step the run records and ends with the stored version; the API starts one
on the worker and answers with its run at once; a flow that fails before its run starts ends
the follower with the flow's state instead of a wait without end. (A worker killed mid-run:
test_up_worker_killed.py.)
"""

from __future__ import annotations

import json
import time
import urllib.request
import uuid

import pytest

from service_helpers import up_running
from storage.store import Store

pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="module")
def served(tmp_path_factory, trial_files):
    """A store with AUV-01's three trials and ``magcal up`` running on it."""
    root = tmp_path_factory.mktemp("submitted")
    store = Store.open(root / "home")
    for kind in ("calibration", "out_and_back", "validation"):
        store.trials.ingest_file(trial_files["files"][kind], vehicle_id="AUV-01", kind=kind, source_name=f"{kind}.csv")
    with up_running(store.home, root / "up.log") as (up, info, api_url):
        yield {"home": store.home, "info": info, "api_url": api_url, "up": up}
    assert up.returncode == 0, (root / "up.log").read_text()[-3000:]


@pytest.fixture
def on_up(served):
    """This process talks to up's Prefect server, as the CLI does once it has found up."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    with temporary_settings({PREFECT_API_URL: served["info"]["prefect_api_url"]}):
        yield served


def _prepared_run(home, tolerance_nT: float):
    from pipelines.automation import create_calibration_run, prepare_calibration

    prepared = prepare_calibration(Store.open(home), "AUV-01", None, tolerance_nT, "swing")
    assert prepared.reused_run_id is None  # a new tolerance: new inputs, a real calibration
    return prepared, create_calibration_run(prepared)


def test_a_submitted_calibration_streams_its_steps_and_ends_with_the_stored_version(on_up):
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import FlowFilter, FlowFilterName
    from prefect.client.schemas.objects import StateType

    from pipelines.submission import run_submitted, worker_serves

    home = on_up["home"]
    assert worker_serves(home)
    prepared, run_id = _prepared_run(home, 20.0)
    lines: list[str] = []
    outcome = run_submitted(home, prepared.flow_name, prepared.flow_parameters(run_id), lines.append)

    run = outcome.run
    assert (run.run_id, run.status, run.vehicle_id) == (run_id, "succeeded", "AUV-01")
    stored = Store.open(home).versions.get("AUV-01", run.version)
    assert outcome.version == stored and stored["status"] == "published" and stored["run_id"] == run_id
    # The first line says where it went, the last how it ended, and one line per recorded step between.
    assert lines[0] == (f"submitted calibrate to the worker of {home} (task run {outcome.submission_id}); "
                        f"following run {run_id}")
    assert lines[-1] == f"run {run_id} succeeded: version {run.version}"
    steps = lines[1:-1]
    assert [s.step for s in run.steps][:5] == ["sphere_fit", "backstep", "swing_fit", "validation", "gates"]
    assert len(steps) == len(run.steps) and run.steps[-1].step == "coefficients"
    for line, step in zip(steps, run.steps):  # each step's name and its recorded duration [s]
        assert line.startswith(f"{step.step}: {step.duration_s:.2f} s"), (line, step.duration_s)
    [backstep] = [line for line in steps if line.startswith("backstep:")]
    assert run.passes and backstep.endswith(
        "return-leg step per pass " + " → ".join(f"{p.step_nT:.1f}" for p in run.passes) + " nT")
    # Prefect ran it on the worker: the background task completed, and in it one flow run of this run.
    with get_client(sync_client=True) as client:
        submitted = client.read_task_run(uuid.UUID(outcome.submission_id))
        flow_runs = client.read_flow_runs(flow_filter=FlowFilter(name=FlowFilterName(any_=["calibrate"])))
    assert submitted.state.type == StateType.COMPLETED and submitted.name == "calibrate"
    assert [(f.name, f.state.type) for f in flow_runs if f.parameters.get("run_id") == run_id] == [
        ("calibrate-swing-AUV-01", StateType.COMPLETED)]


def _api(method: str, url: str, secret: str, body: dict | None = None) -> tuple[int, dict]:
    request = urllib.request.Request(url, method=method, data=None if body is None else json.dumps(body).encode(),
                                     headers={"Authorization": f"Bearer {secret}", "Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=30) as r:
        return r.status, json.loads(r.read())


def test_the_api_starts_a_calibration_on_the_worker_and_answers_with_its_run(served):
    """up's API (real uvicorn) submits to up's worker: 202 with the run, which the worker finishes."""
    home, api = served["home"], served["api_url"]
    _, secret = Store.open(home).tokens.create("engineer")
    status, accepted = _api("POST", f"{api}/v1/vehicles/AUV-01/calibrations", secret, {"tolerance_nT": 21.0})
    assert status == 202 and accepted["status"] == "accepted" and accepted["level"] == "swing"
    run_id = accepted["run_id"]
    deadline = time.monotonic() + 600
    while (run := _api("GET", f"{api}/v1/calibrations/{run_id}", secret)[1])["status"] == "running":
        assert time.monotonic() < deadline, run
        time.sleep(1)
    assert run["status"] == "succeeded" and run["version"] is not None and run["gates"], run
    assert {"sphere_fit", "backstep", "swing_fit", "validation", "gates", "coefficients"} <= {
        s["step"] for s in run["steps"]}
    assert Store.open(home).versions.get("AUV-01", run["version"])["run_id"] == run_id
    # The same request again: these inputs were calibrated, so the same run comes back and nothing starts.
    runs_before = Store.open(home).runs.list(vehicle_id="AUV-01")[1]
    status, again = _api("POST", f"{api}/v1/vehicles/AUV-01/calibrations", secret, {"tolerance_nT": 21.0})
    assert status == 202 and again["run_id"] == run_id
    assert Store.open(home).runs.list(vehicle_id="AUV-01")[1] == runs_before


def test_a_flow_that_fails_before_its_run_starts_ends_the_follower_with_its_state(on_up):
    """The flow fails in its first task (the trials are another vehicle's), before it takes the
    run over: the store cannot tell, Prefect can. The follower asks, marks the run failed and
    ends with the flow's state."""
    from pipelines.submission import FlowRunEndedError, run_submitted

    home = on_up["home"]
    prepared, run_id = _prepared_run(home, 22.0)
    parameters = dict(prepared.flow_parameters(run_id), vehicle_id="AUV-77")
    lines: list[str] = []
    with pytest.raises(FlowRunEndedError) as raised:
        run_submitted(home, prepared.flow_name, parameters, lines.append)
    message = str(raised.value)
    assert raised.value.code == "flow_run_ended" and message.startswith(f"run {run_id} failed: the submitted flow ")
    assert "ended Failed before the run finished" in message and "not AUV-77" in message, message
    assert len(lines) == 1  # submitted; no step was recorded
    run = Store.open(home).runs.get(run_id)
    assert run["status"] == "failed" and "ended Failed before the run finished" in run["error"], run


def test_a_store_no_worker_serves_is_refused_on_a_running_server(on_up, tmp_path, trial_files):
    """up's worker serves up's store only: another store's calibration, on the same Prefect
    server, is refused (503 in the API) and creates no run."""
    from pipelines.automation import start_calibration
    from pipelines.submission import WorkerUnavailableError, worker_serves

    other = Store.open(tmp_path / "other")
    for kind in ("calibration", "out_and_back"):
        other.trials.ingest_file(trial_files["files"][kind], vehicle_id="AUV-01", kind=kind, source_name=f"{kind}.csv")
    assert worker_serves(on_up["home"]) and not worker_serves(other.home)
    with pytest.raises(WorkerUnavailableError) as raised:
        start_calibration(other.home, "AUV-01")
    assert str(raised.value) == (
        f"calibration of AUV-01 not started: no worker of {other.home} serves its flows on the Prefect server at "
        f"{on_up['info']['prefect_api_url']}; start `magcal up` on this store, or `magcal worker`")
    assert other.runs.list() == ([], 0)
