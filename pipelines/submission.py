"""A flow submitted to the worker that serves this store, and the caller following its run there.

A flow runs one of two ways (docs/running.md, "Two ways to run a flow"):

- **in the calling process**: a plain call of the flow (``calibrate("swing", ...)``);
- **submitted** (this module): :func:`submit` hands the flow and its parameters to the worker
  that serves this store (``magcal worker``: in ``magcal up`` and in the compose stack) and
  returns at once; :func:`follow` then waits on the calibration run *in the store* and yields
  one progress line per step the run records (its name and duration; for ``backstep`` each
  pass's return-leg step [nT]) and one for the outcome; :func:`run_submitted` does both for a
  caller that waits (the CLI) and returns what the run stored (:class:`SubmittedOutcome`: the
  run record and its version).

How a flow is handed over is Prefect's own warm mechanism, its **background tasks**: the worker
serves one task per store (:func:`submitted_flow_task`, ``prefect.task_worker``, beside the
store's deployments in the same process: :func:`pipelines.deploy.serve_deployments`), and
:func:`submit` is that task's ``delay(flow_name, parameters)``; the worker calls the flow in a
thread of its own process, which imported Prefect, the numerics and the store once. The
deployments' way (``run_deployment(..., timeout=0)``: Prefect's ``serve()`` starts each flow run
in a new Python process, which imports all of it again) cost ~15-20 s from submission to the
first step on this machine, against ~1 s for the background task (docs/benchmarks.md). The
deployments stay for what they do well: ``process_trial`` on each ``trial.ingested`` event, and
running a flow from Prefect's UI. The parameters wait for the worker in the store
(:data:`TASK_STORAGE_DIR`: Prefect keeps a background task's parameters in its result storage,
which the caller and the worker must share).

The caller waits on the store, not on Prefect: the run record is where the steps, the version
and the refusal are written (and what the API serves at GET /v1/calibrations/{run_id}), so
the lines are the record's own, whoever runs the flow. Prefect is asked only when the store
shows no progress for :data:`QUIET_S` seconds, so that a flow run that ended without finishing
its run (crashed, failed before it claimed the run, cancelled) ends the follower with
:class:`FlowRunEndedError` instead of a wait without end; a run whose process died (the
worker killed mid-run) is found by its lease (:meth:`storage.repositories.runs.RunRepository.mark_abandoned`:
a dead owner on this host at once, one on another host when its lease runs out) and ends it
with :class:`SubmittedRunFailedError`. ``timeout_s`` bounds the wait (:class:`FollowTimeoutError`;
the run carries on in the worker). Ctrl-C stops the follower, not the run: once the worker has
claimed it the run carries on; before, the run is this process's and is found abandoned when
it exits.

**No worker serving the store: refused, never run elsewhere.** The API's "start a calibration"
answers 503 (code ``worker_unavailable``) and creates no run; an upload's automatic processing
is not started (the trials stay stored). Running the flow in a background thread of the API
process instead was rejected, for a production service:

- the API is sized for short requests: a calibration's seconds of numerics in its threads take
  the GIL and the cores from every request beside it (vehicles fetching coefficients), with no
  limit on how many run at once — the worker's ``limit`` and Prefect's concurrency are the
  service's admission control, and a second, unlimited place to run defeats them;
- a flow without a Prefect server starts a temporary one inside the API process (10-16 s, a
  SQLite file of its own): its runs would be invisible to the service's Prefect UI and logs;
- a run in an API thread dies with every restart or redeploy of the API (its lease then marks
  it failed), and with several API processes or replicas nobody owns the work;
- a missing worker is a fault of the deployment that the operator must see at once: a 503 with
  its code says so on the first request, where a silent fallback hides it until the API is
  saturated.

The CLI, a person waiting at a terminal, is the one caller that runs a flow in its own process
when no worker serves the store (``magcal calibrate`` without ``magcal up``).

May import: calibration, storage, pipelines (names; the flows in the worker), prefect, the standard library.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)

from prefect import Task, task
from prefect.client.orchestration import get_client
from prefect.client.schemas.objects import DeploymentStatus, StateType
from prefect.settings import (PREFECT_LOGGING_TO_API_WHEN_MISSING_FLOW, PREFECT_RESULTS_LOCAL_STORAGE_PATH,
                              get_current_settings, temporary_settings)
from prefect.states import Cancelled

from calibration.record import RunRecord, StepRecord
from pipelines.names import SERVED_FLOWS, deployment_name, submitted_task_name
from storage.errors import ConflictError, NotFoundError
from storage.names import FINAL_RUN_STATUSES
from storage.paths import resolve_home
from storage.store import Store

#: Seconds between two reads of the run in the store while following it [s]: each is one
#: shared catalog read (~30 ms), taken between the worker's writes.
POLL_S = 0.25
#: Seconds without a new step before Prefect is asked how the flow run stands, and between
#: two such questions while the store stays quiet [s].
QUIET_S = 5.0
#: Seconds the Prefect server may stay unreachable, the run not yet started, before the
#: follower gives up on a flow run that no worker can now take [s].
UNREACHABLE_S = 30.0


class SubmissionError(Exception):
    """A submitted flow could not be started, or its run could not be followed to its end
    (code ``submission_failed``); the message says which run and what to do."""

    code = "submission_failed"


class WorkerUnavailableError(SubmissionError, ConnectionError):
    """No worker serves this store's deployment of the flow: nothing was started (code
    ``worker_unavailable``; the API answers 503)."""

    code = "worker_unavailable"


class SubmittedRunFailedError(SubmissionError):
    """The submitted run ended ``failed`` in the store: an error that is not the data's, or its
    process died (code ``run_failed``)."""

    code = "run_failed"


class FlowRunEndedError(SubmittedRunFailedError):
    """The submitted flow ended (crashed, failed, cancelled) without finishing its run; the
    follower marked the run failed (code ``flow_run_ended``)."""

    code = "flow_run_ended"


class FollowTimeoutError(SubmissionError, TimeoutError):
    """The run was still going when the follower's ``timeout_s`` ran out (code
    ``follow_timeout``); it carries on in the worker."""

    code = "follow_timeout"


@dataclass(frozen=True)
class SubmittedOutcome:
    """What a submitted run stored: its record (status succeeded or rejected), the coefficient
    version it stored or reused (None when it stored none), and the background task run it was
    submitted as (the flow run is that task run's child in Prefect's UI)."""

    run: RunRecord
    version: dict | None
    submission_id: str


# --------------------------------------------------------------------------------------------
# The worker's side: one background task runs any submitted flow


#: Where a submitted flow's parameters wait for the worker (Prefect's storage of background
#: tasks' parameters and results), under the store: the caller and the worker must share it,
#: and every process of a store — in ``magcal up`` and in the compose stack — sees the store.
TASK_STORAGE_DIR = "prefect-tasks"
#: Submitted flows one worker runs at once (threads of its process); more wait their turn.
TASK_WORKER_LIMIT = 4


def task_settings(home) -> dict:
    """Prefect's settings for submitting to and serving this home's background task: its
    storage in the store, and no warning for the task's own log lines (a background task runs
    outside any flow run)."""
    return {PREFECT_RESULTS_LOCAL_STORAGE_PATH: Path(resolve_home(home)) / TASK_STORAGE_DIR,
            PREFECT_LOGGING_TO_API_WHEN_MISSING_FLOW: "ignore"}


def _run_flow(flow_name: str, parameters: dict) -> dict | None:
    """Run the flow ``flow_name`` here, in the worker's process (warm: it imported every flow
    once); return what identifies its outcome (a background task's result is kept)."""
    # the flows (the numerics and the store, ~2 s): imported by the worker, never by a caller
    from pipelines.flows import SERVED
    outcome = SERVED[flow_name](**parameters)
    return {k: outcome.get(k) for k in ("run_id", "version", "status")} if isinstance(outcome, dict) else None


def submitted_flow_task(home) -> Task:
    """The background task this home's worker serves (``prefect.task_worker``) and a caller
    submits to (``Task.delay``): one per home, so that a worker takes only its own store's flows.
    Prefect hands a task run to the workers subscribed to its task's key, which it makes of the
    function's name (and code): the function is named for the store
    (:func:`pipelines.names.submitted_task_name`)."""
    def run_flow(flow_name: str, parameters: dict) -> dict | None:
        return _run_flow(flow_name, parameters)

    run_flow.__name__ = run_flow.__qualname__ = submitted_task_name(home)
    return task(run_flow, name=submitted_task_name(home), task_run_name="{flow_name}", retries=0)


# --------------------------------------------------------------------------------------------
# Submitting


def prefect_api_url() -> str | None:
    """The Prefect server this process talks to (PREFECT_API_URL, as Prefect's settings read
    it); None: none set, Prefect would start a temporary one, where no worker serves anything."""
    return get_current_settings().api.url or None


def _full_name(home, flow_name: str) -> str:
    return f"{flow_name}/{deployment_name(home)}"


def deployment_served(home, flow_name: str) -> bool:
    """True when PREFECT_API_URL is set and a worker serves this home's deployment of
    ``flow_name`` there (Prefect marks a deployment READY while a runner polls it for runs):
    what a ``trial.ingested`` event needs to start ``process_trial``."""
    if prefect_api_url() is None:
        return False
    try:
        with get_client(sync_client=True) as client:
            deployment = client.read_deployment_by_name(_full_name(home, flow_name))
    except Exception:  # no server answering, no such deployment: nothing serves it
        return False
    return deployment.status == DeploymentStatus.READY


def worker_serves(home) -> bool:
    """True when PREFECT_API_URL is set and a worker of this home is subscribed there to its
    background task (:func:`submitted_flow_task`): what :func:`submit` hands a flow to."""
    if prefect_api_url() is None:
        return False
    try:
        with get_client(sync_client=True) as client:
            return _task_workers(client, home) > 0
    except Exception:  # no server answering: nothing serves it
        return False


def _task_workers(client, home) -> int:
    response = client.request("POST", "/task_workers/filter",
                              json={"task_worker_filter": {"task_keys": [submitted_flow_task(home).task_key]}})
    response.raise_for_status()
    return len(response.json())


def _no_worker(home, what: str = "") -> str:
    where = prefect_api_url()
    if not where:
        why = (f"no worker serves {resolve_home(home)}: PREFECT_API_URL is unset; start `magcal up` on this store, "
               "or `magcal worker` with PREFECT_API_URL set")
    else:
        why = f"no worker of {resolve_home(home)} serves {what or 'its flows'} on the Prefect server at {where}; " \
              "start `magcal up` on this store, or `magcal worker`"
    return why


def require_worker(home, *, what: str, deployment: str | None = None) -> None:
    """WorkerUnavailableError, its message starting with ``what`` ("calibration of AUV-01 not
    started"), unless a worker serves this home: its background task (:func:`worker_serves`),
    or, given ``deployment`` (a flow's name), that deployment (:func:`deployment_served`)."""
    served = worker_serves(home) if deployment is None else deployment_served(home, deployment)
    if not served:
        raise WorkerUnavailableError(f"{what}: {_no_worker(home, deployment or '')}")


def submit(home, flow_name: str, parameters: dict) -> str:
    """Hand the flow ``flow_name`` (one of :data:`pipelines.names.SERVED_FLOWS`) with
    ``parameters`` to the worker that serves this home and return at once the id of the
    background task run it runs in (Prefect's ``Task.delay``; the worker calls the flow in its
    own warm process). WorkerUnavailableError when no worker serves the home.

    A ``run_id`` among the parameters is the store's run the flow records into: it is marked
    failed when the submission itself fails.
    """
    if flow_name not in SERVED_FLOWS:
        raise ValueError(f"flow_name must be one of {', '.join(SERVED_FLOWS)}, got {flow_name!r}")
    run_id = parameters.get("run_id")
    try:
        require_worker(home, what=f"{flow_name} not submitted")
        with temporary_settings(task_settings(home)):
            future = submitted_flow_task(home).delay(flow_name, dict(parameters))
    except BaseException as e:
        if run_id:  # created for this flow, which never started: not left running
            _fail_unfinished(Store.open(home), run_id, f"the flow {flow_name} could not be submitted: "
                                                       f"{type(e).__name__}: {e}")
        raise
    return str(future.task_run_id)


# --------------------------------------------------------------------------------------------
# Following


def step_line(run: RunRecord, step: StepRecord) -> str:
    """One progress line for a recorded step: its name and duration [s]; a refusal's error;
    for ``backstep``, the return-leg step each pass left [nT]."""
    took = f"{step.duration_s:.2f} s" if step.duration_s is not None else "no duration"
    if step.refused:
        return f"{step.step}: refused after {took}: {step.outputs.error}"
    if step.step == "backstep" and run.passes:
        steps_nT = " → ".join(f"{p.step_nT:.1f}" for p in run.passes if p.step_nT is not None)
        return f"{step.step}: {took}; return-leg step per pass {steps_nT} nT"
    return f"{step.step}: {took}"


def outcome_line(run: RunRecord) -> str:
    """The last line: how the run ended, with its version or its error."""
    version = "" if run.version is None else f": version {run.version}"
    if run.status == "failed":
        return f"run {run.run_id} failed: {run.error}"
    if run.status == "rejected":
        return f"run {run.run_id} rejected{version}" + (f": {run.error}" if run.error else "")
    return f"run {run.run_id} {run.status}{version}"


def follow(home, run_id: str, submission_id: str, *, timeout_s: float | None = None) -> Iterator[str]:
    """Yield one line per step the run records (:func:`step_line`), as the steps land in the
    store, then :func:`outcome_line`; end when the run is finished (succeeded, rejected or
    failed). ``submission_id``: the task run :func:`submit` returned. Raises FlowRunEndedError
    when the submitted flow ended without finishing the run (which is then marked failed),
    WorkerUnavailableError when no worker can take it any more (the Prefect server stopped
    answering, or its worker left, before the run started), FollowTimeoutError after
    ``timeout_s`` [s] (None: no limit)."""
    store = Store.open(home)
    started = last_change = last_asked = time.monotonic()
    unreachable_since: float | None = None
    shown = 0
    with get_client(sync_client=True) as client:
        while True:
            run = store.runs.get_record(run_id)
            for step in run.steps[shown:]:
                yield step_line(run, step)
            if len(run.steps) > shown:
                shown, last_change = len(run.steps), time.monotonic()
            if run.status in FINAL_RUN_STATUSES:
                yield outcome_line(run)
                return
            now = time.monotonic()
            if timeout_s is not None and now - started > timeout_s:
                raise FollowTimeoutError(f"run {run_id} is still running after {timeout_s:g} s (submitted as task run "
                                         f"{submission_id}); it carries on in the worker: follow it with "
                                         f"`magcal runs --vehicle {run.vehicle_id}` or GET /v1/calibrations/{run_id}")
            if now - max(last_change, last_asked) >= QUIET_S:
                last_asked = now
                unreachable_since = _check_quiet_run(store, client, home, run, submission_id, shown, now,
                                                     unreachable_since)
            time.sleep(POLL_S)


def _check_quiet_run(store, client, home, run: RunRecord, submission_id: str, n_steps: int, now: float,
                     unreachable_since: float | None) -> float | None:
    """The store shows no progress: end a run whose process is gone (its lease), whose
    submission Prefect says has ended, or that no worker can take any more; return since when
    Prefect has not answered (None: it answers)."""
    store.runs.mark_abandoned()  # a dead owner on this host, or a lease run out: 'failed' at the next read
    try:
        submitted = client.read_task_run(uuid.UUID(submission_id))
        waiting = submitted.state is not None and submitted.state.type == StateType.SCHEDULED
        workers = _task_workers(client, home) if waiting else 1
    except Exception as e:
        since = now if unreachable_since is None else unreachable_since
        if n_steps == 0 and now - since >= UNREACHABLE_S:
            error = (f"the Prefect server at {prefect_api_url()} stopped answering ({type(e).__name__}) "
                     f"before a worker started the flow (task run {submission_id})")
            _fail_unfinished(store, run.run_id, error)
            raise WorkerUnavailableError(f"run {run.run_id} failed: {error}") from None
        return since
    state = submitted.state
    if waiting and workers == 0:
        # Waiting for a worker that is gone: cancelled, so that no worker starting later runs it unasked.
        error = f"no worker of {resolve_home(home)} is left to take the flow (task run {submission_id})"
        client.set_task_run_state(submitted.id, Cancelled(message=error), force=True)
        _fail_unfinished(store, run.run_id, error)
        raise WorkerUnavailableError(f"run {run.run_id} failed: {error}")
    if state is None or not state.is_final():
        return None
    if store.runs.get(run.run_id)["status"] in FINAL_RUN_STATUSES:
        return None  # finished meanwhile: the next read shows it
    message = f": {' '.join(str(state.message).split())}" if state.message else ""
    error = f"the submitted flow (task run {submission_id}) ended {state.name} before the run finished{message}"
    _fail_unfinished(store, run.run_id, error)
    raise FlowRunEndedError(f"run {run.run_id} failed: {error}")


def _fail_unfinished(store, run_id: str, error: str) -> None:
    """Mark a run nobody will finish 'failed' (left alone when it finished meanwhile)."""
    try:
        store.runs.finish(run_id, "failed", metrics={}, gates=[], error=error)
    except (ConflictError, NotFoundError):
        pass


def run_submitted(home, flow_name: str, parameters: dict, progress: Callable[[str], None], *,
                  timeout_s: float | None = None) -> SubmittedOutcome:
    """Submit ``flow_name`` to the worker that serves this home, stream its run's progress
    lines through ``progress`` (:func:`follow`) and return what the run stored.

    ``parameters`` name the store's run the flow records into (``run_id``: created by the
    caller, e.g. :func:`pipelines.automation.create_calibration_run`). The Prefect server is the
    one of this process's settings: set PREFECT_API_URL before Prefect is imported (the CLI does,
    from a running ``magcal up``: ``services.cli.service_file.adopt_running_service``). Raises
    WorkerUnavailableError (nothing started), SubmittedRunFailedError when the run failed
    (its error), FlowRunEndedError, FollowTimeoutError — each a SubmissionError with its code.
    """
    run_id = parameters.get("run_id")
    if not run_id:
        raise ValueError(f"run_submitted needs the run the flow records into: parameters has no run_id ({flow_name})")
    submission_id = submit(home, flow_name, parameters)
    progress(f"submitted {flow_name} to the worker of {resolve_home(home)} (task run {submission_id}); "
             f"following run {run_id}")
    for line in follow(home, run_id, submission_id, timeout_s=timeout_s):
        progress(line)
    store = Store.open(home)
    run = store.runs.get_record(run_id)
    if run.status == "failed":
        raise SubmittedRunFailedError(f"run {run_id} failed: {run.error}")
    version = None if run.version is None else store.versions.get(run.vehicle_id, run.version)
    return SubmittedOutcome(run, version, submission_id)


__all__ = ["submit", "follow", "run_submitted", "deployment_served", "worker_serves", "require_worker",
           "submitted_flow_task", "task_settings", "step_line", "outcome_line", "TASK_STORAGE_DIR", "TASK_WORKER_LIMIT",
           "SubmittedOutcome", "SubmissionError", "WorkerUnavailableError", "SubmittedRunFailedError",
           "FlowRunEndedError", "FollowTimeoutError", "POLL_S", "QUIET_S", "UNREACHABLE_S"]
