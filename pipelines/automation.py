"""Automatic processing after each log lands: ingest → calibrate or drift-check, no person.

``process_trial(home, trial_id)`` decides what a newly ingested trial calls for:

- a calibration, out_and_back or validation trial: when the vehicle now has a complete set
  (spin test and out-and-back, a validation trial if it has one) that was never calibrated
  with these settings, ``calibrate`` on it;
- a mission: when the vehicle has published coefficients, ``drift_check`` on it.

``on_trial_ingested(home, trial_id)`` is what an uploader (the API, the CLI) calls
(``on_trials_ingested`` for the trials of one log: an ArduPilot log's compasses); it returns
at once and processing happens elsewhere:

- PREFECT_API_URL set and the deployment of this home served (``magcal worker``,
  :mod:`pipelines.deploy`): a Prefect event ``trial.ingested`` (payload {home, trial_id}); the
  deployment's DeploymentEventTrigger starts ``process_trial`` on the worker, ~3 s later;
- otherwise: a detached subprocess ``python -m pipelines.process --home H --trial T`` runs
  ``process_trial`` on Prefect's ephemeral backend (10-16 s of Prefect start-up, then the
  flow), logging to ``<home>/logs/``.

May import: calibration, storage, pipelines, prefect (lazily in on_trial_ingested), stdlib.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from calibration.names import LevelName
from fleet.run_inputs import RunInputs
from storage.paths import resolve_home
from storage.store import Store

EVENT_NAME = "trial.ingested"
FLOW_NAME = "process_trial"
#: The one calibration flow (pipelines.flows.calibrate, every level), by its Prefect name.
CALIBRATE_FLOW = "calibrate"
#: Every flow a worker serves for a home (pipelines.deploy.deployments), by its Prefect name.
SERVED_FLOWS = (FLOW_NAME, CALIBRATE_FLOW, "drift_check")


def deployment_name(home) -> str:
    """The deployment of ``process_trial`` for one store: one worker serves one home."""
    return "magcal-" + hashlib.sha256(str(resolve_home(home)).encode()).hexdigest()[:10]


def __getattr__(name):
    # ``pipelines.automation.process_trial`` is imported on first use, so importing this
    # module (the API does, for on_trial_ingested) does not import Prefect.
    if name == "process_trial":
        from pipelines.flows import process_trial  # Prefect (~2 s): only when asked for
        return process_trial
    raise AttributeError(name)


def _deployment_served(home, flow_name: str = FLOW_NAME) -> bool:
    """True when PREFECT_API_URL is set and this home's deployment of ``flow_name`` exists there."""
    if not os.environ.get("PREFECT_API_URL"):
        return False
    try:
        # Prefect loads in ~2 s: the API and the quick commands import this module without it
        from pipelines import _env  # noqa: F401
        from prefect.client.orchestration import get_client
        with get_client(sync_client=True) as client:
            client.read_deployment_by_name(f"{flow_name}/{deployment_name(home)}")
        return True
    except Exception:  # no server, no deployment: fall back to the local subprocess
        return False


def emit_ingested(home, trial_id: str) -> None:
    # Prefect loads in ~2 s: the API and the quick commands import this module without it
    from pipelines import _env  # noqa: F401
    from prefect.events import emit_event

    home = str(resolve_home(home))
    emit_event(event=EVENT_NAME, resource={"prefect.resource.id": f"magcal.trial.{trial_id}",
                                           "magcal.home": deployment_name(home)},
               payload={"home": home, "trial_id": trial_id})
    try:  # a short-lived caller (the CLI) must not exit before the event is sent
        # Prefect loads in ~2 s: the API and the quick commands import this module without it
        from prefect.events.worker import EventsWorker
        EventsWorker.drain_all(timeout=5)
    except Exception:
        pass


def start_background_process(home, trial_id: str | list[str] | None = None, *,
                             calibrate: dict | None = None) -> subprocess.Popen:
    """``python -m pipelines.process`` detached, its output in ``<home>/logs/``: process a trial
    (or, a list, the trials of one log, in order), or (``calibrate``: the flow's parameters as a
    dict) run a calibration flow."""
    home = resolve_home(home)
    logs = home / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    trial_ids = [trial_id] if isinstance(trial_id, str) else list(trial_id or [])
    what = trial_ids[0] if calibrate is None else f"calibrate-{calibrate['vehicle_id']}"
    log = open(logs / f"process-{what}-{int(time.time())}.log", "ab")
    args = [a for t in trial_ids for a in ("--trial", t)] if calibrate is None else ["--calibrate",
                                                                                    json.dumps(calibrate)]
    env = dict(os.environ)
    # importing _env sets Prefect's environment defaults in this process: only where Prefect starts
    from pipelines._env import DEFAULTS
    for k, v in DEFAULTS.items():
        env.setdefault(k, v)
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    try:
        return subprocess.Popen([sys.executable, "-m", "pipelines.process", "--home", str(home), *args],
                                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True, cwd=str(home))
    finally:
        log.close()


def on_trial_ingested(home: Path, trial_id: str) -> str:
    """Start the automatic processing of a newly ingested trial and return at once.

    Returns how: ``"event"`` (a served deployment will pick it up) or ``"subprocess"``.
    """
    return on_trials_ingested(home, [trial_id])


def on_trials_ingested(home: Path, trial_ids: list[str]) -> str:
    """Start the automatic processing of the trials one log made (an ArduPilot log: one per
    compass, issue 17) and return at once: one ``trial.ingested`` event per trial for a served
    deployment, else one background process that processes them in order, a failure of one not
    stopping the others (:func:`pipelines.flows.process_each_compass`).

    Returns how: ``"event"`` or ``"subprocess"``.
    """
    if _deployment_served(home):
        for trial_id in trial_ids:
            emit_ingested(home, trial_id)
        return "event"
    start_background_process(home, list(trial_ids))
    return "subprocess"


def start_calibration(home, vehicle_id: str, trials: dict | None = None, tolerance_nT: float | None = None,
                      level: str = LevelName.SWING) -> str:
    """Start calibrating a vehicle and return at once with the id of the run to follow.

    The trials (default: the vehicle's latest complete set; at level ``spin`` its newest spin
    test) are checked here, so a bad request fails now rather than in the background. When
    these inputs were calibrated before at this level, that run's id is returned and nothing new
    starts (the flows' idempotency, decided the same way by
    :class:`fleet.run_inputs.RunInputs`). Otherwise a run is created and the calibration flow
    (:data:`CALIBRATE_FLOW`, at ``level``) records into it: on the served deployment when a worker serves this
    home, else in a detached background process on the ephemeral backend.
    """

    home = str(resolve_home(home))
    store = Store.open(home)
    inputs = RunInputs.resolve(store, vehicle_id, level, trials, tolerance_nT)
    found = store.versions.find_by_input_key(vehicle_id, inputs.key)
    if found is not None and found.get("run_id"):
        return str(found["run_id"])
    run_id = store.runs.create(vehicle_id, inputs={"trials": inputs.trials}, parameters=inputs.parameters())
    t = inputs.trials
    parameters = {"level": inputs.level.name.value, "vehicle_id": vehicle_id, "calibration_trial": t["calibration"],
                  "out_and_back_trial": t.get("out_and_back"), "validation_trial": t.get("validation"),
                  "tolerance_nt": tolerance_nT, "home": home, "run_id": run_id}
    if _deployment_served(home, CALIBRATE_FLOW):
        # Prefect loads in ~2 s: the API and the quick commands import this module without it
        from prefect.deployments import run_deployment
        run_deployment(f"{CALIBRATE_FLOW}/{deployment_name(home)}", parameters=parameters, timeout=0)
    else:
        start_background_process(home, calibrate=parameters)
    return run_id


__all__ = ["on_trial_ingested", "on_trials_ingested", "start_calibration", "CALIBRATE_FLOW", "process_trial", "deployment_name", "EVENT_NAME", "emit_ingested",
           "start_background_process"]
