"""Automatic processing after each log lands, and the API's "start a calibration": both handed
to the worker that serves this store, never run elsewhere.

``process_trial(home, trial_id)`` decides what a newly ingested trial calls for:

- a calibration, out_and_back or validation trial: when the vehicle now has a complete set
  (spin test and out-and-back, a validation trial if it has one) that was never calibrated
  with these settings, ``calibrate`` on it;
- a mission: when the vehicle has published coefficients, ``drift_check`` on it.

``on_trial_ingested(home, trial_id)`` is what an uploader (the API) calls (``on_trials_ingested``
for the trials of one log: an ArduPilot log's compasses); it returns at once: with
PREFECT_API_URL set and this home's deployment served (``magcal worker``, in ``magcal up`` and
the compose stack: :mod:`pipelines.deploy`), a Prefect event ``trial.ingested`` per trial
(payload {home, trial_id}); the deployment's DeploymentEventTrigger starts ``process_trial`` on
the worker, ~3 s later. ``start_calibration`` checks the request, creates the run and submits the
level's flow to that worker (:func:`pipelines.submission.submit`) and returns;
``calibrate_and_follow`` (``magcal calibrate`` while ``magcal up`` runs) does the same and
follows the run to its end. Without a worker serving this home both refuse
(:class:`pipelines.submission.WorkerUnavailableError`, code ``worker_unavailable``; the reasons
are in :mod:`pipelines.submission`'s docstring): nothing is started and, for a calibration, no
run is created.

It imports Prefect: the API imports it at its first upload or calibration, never at its start.

May import: calibration, fleet, storage, pipelines (names, submission), prefect, the standard library.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)

from prefect.events import emit_event
from prefect.events.worker import EventsWorker

from calibration.names import LevelName
from fleet.calibration_run import CalibrationOutcome
from fleet.run_inputs import RunInputs
from pipelines.names import CALIBRATE_FLOW, EVENT_NAME, FLOW_NAME, SERVED_FLOWS, deployment_name, submitted_task_name
from pipelines.submission import require_worker, run_submitted, submit
from storage.paths import resolve_home
from storage.store import Store


def emit_ingested(home, trial_id: str) -> None:
    """Emit this store's ``trial.ingested`` event for one trial (the deployment's trigger)."""
    home = str(resolve_home(home))
    emit_event(event=EVENT_NAME, resource={"prefect.resource.id": f"magcal.trial.{trial_id}",
                                           "magcal.home": deployment_name(home)},
               payload={"home": home, "trial_id": trial_id})
    try:  # a short-lived caller (the CLI) must not exit before the event is sent
        EventsWorker.drain_all(timeout=5)
    except Exception:
        pass


def on_trial_ingested(home: Path, trial_id: str) -> str:
    """Start the automatic processing of a newly ingested trial and return at once: ``"event"``
    (the served deployment picks it up). WorkerUnavailableError when no worker serves this home."""
    return on_trials_ingested(home, [trial_id])


def on_trials_ingested(home: Path, trial_ids: list[str]) -> str:
    """Start the automatic processing of the trials one log made (an ArduPilot log: one per
    compass, issue 17) and return at once: one ``trial.ingested`` event per trial for the served
    deployment, which processes each on its own (a failure of one not stopping the others).

    Returns ``"event"``. WorkerUnavailableError (code ``worker_unavailable``) when no worker
    serves this home: nothing is started (the trials stay stored; ``magcal ingest --process`` or
    the inbox processes a log in the calling process).
    """
    require_worker(home, what=f"trial(s) {', '.join(trial_ids)} stored but not processed", deployment=FLOW_NAME)
    for trial_id in trial_ids:
        emit_ingested(home, trial_id)
    return "event"


@dataclass(frozen=True)
class PreparedCalibration:
    """A checked calibration request (:func:`prepare_calibration`): the open store, the run's
    inputs (level, trials, settings) and, when these inputs were calibrated before, the version
    they made (``reused``: that run finished; nothing is to be run)."""

    store: Store = field(compare=False, repr=False)
    inputs: RunInputs
    tolerance_nT: float | None = None
    reused: dict | None = None

    #: The flow a prepared calibration runs: the one calibration flow, at the inputs' level.
    flow_name = CALIBRATE_FLOW

    @property
    def home(self) -> str:
        return str(self.store.home)

    @property
    def vehicle_id(self) -> str:
        return self.inputs.vehicle_id

    @property
    def reused_run_id(self) -> str | None:
        return str(self.reused["run_id"]) if self.reused is not None else None

    def flow_parameters(self, run_id: str) -> dict:
        """:func:`pipelines.flows.calibrate`'s parameters, recording into ``run_id``
        (:func:`create_calibration_run`)."""
        t = self.inputs.trials
        return {"level": self.inputs.level.name.value, "vehicle_id": self.vehicle_id,
                "calibration_trial": t["calibration"], "out_and_back_trial": t.get("out_and_back"),
                "validation_trial": t.get("validation"), "tolerance_nt": self.tolerance_nT, "home": self.home,
                "run_id": run_id}


def prepare_calibration(store: Store, vehicle_id: str, trials: dict | None = None, tolerance_nT: float | None = None,
                        level: str = LevelName.SWING) -> PreparedCalibration:
    """Check a calibration request on an open store before anything runs (nothing is written).

    The trials (default: the vehicle's latest complete set; at level ``spin`` its newest spin
    test) are checked here, so a bad request fails now rather than in the worker. When these
    inputs were calibrated before at this level, ``reused`` is the version they made (the flows'
    idempotency, decided the same way by :class:`fleet.run_inputs.RunInputs`).
    """
    inputs = RunInputs.resolve(store, vehicle_id, level, trials, tolerance_nT)
    found = store.versions.find_by_input_key(vehicle_id, inputs.key)
    reused = found if found is not None and found.get("run_id") else None
    return PreparedCalibration(store, inputs, tolerance_nT, reused)


def create_calibration_run(prepared: PreparedCalibration) -> str:
    """Create the run a prepared calibration records into; this process owns it (and renews its
    lease) until the flow claims it. Returns its id."""
    inputs = prepared.inputs
    return prepared.store.runs.create(inputs.vehicle_id, inputs={"trials": inputs.trials},
                                      parameters=inputs.parameters())


def start_calibration(home, vehicle_id: str, trials: dict | None = None, tolerance_nT: float | None = None,
                      level: str = LevelName.SWING) -> str:
    """Start calibrating a vehicle on the worker that serves this home and return at once with
    the id of the run to follow (the API's "start a calibration").

    A repeat of inputs calibrated before returns that run's id and starts nothing
    (:func:`prepare_calibration`). Otherwise a run is created and the level's flow submitted
    (:func:`pipelines.submission.submit`) to record into it. WorkerUnavailableError (code
    ``worker_unavailable``) when no worker serves this home: no run is created.
    """
    prepared = prepare_calibration(Store.open(resolve_home(home)), vehicle_id, trials, tolerance_nT, level)
    if prepared.reused_run_id is not None:
        return prepared.reused_run_id
    require_worker(prepared.home, what=f"calibration of {vehicle_id} not started")
    run_id = create_calibration_run(prepared)
    submit(prepared.home, prepared.flow_name, prepared.flow_parameters(run_id))
    return run_id


def calibrate_and_follow(store, vehicle_id: str, trials: dict | None, tolerance_nT: float | None, level: str,
                         progress) -> dict:
    """``magcal calibrate`` submitted: check the request on the open store, reuse the version of
    inputs calibrated before or create the run and :func:`pipelines.submission.run_submitted` the
    one calibration flow into it, its progress lines through ``progress``; the outcome as the flow
    returns it (:meth:`fleet.calibration_run.CalibrationOutcome.to_dict`)."""
    prepared = prepare_calibration(store, vehicle_id, trials, tolerance_nT, level)
    level = prepared.inputs.level.name
    if prepared.reused is not None:
        return CalibrationOutcome.of_version(prepared.reused, level, reused=True).to_dict()
    run_id = create_calibration_run(prepared)
    done = run_submitted(prepared.home, prepared.flow_name, prepared.flow_parameters(run_id), progress)
    return CalibrationOutcome.of_version(done.version, level).to_dict()


__all__ = ["calibrate_and_follow", "on_trial_ingested", "on_trials_ingested", "prepare_calibration", "PreparedCalibration",
           "create_calibration_run", "submitted_task_name",
           "start_calibration", "CALIBRATE_FLOW", "SERVED_FLOWS", "deployment_name", "EVENT_NAME",
           "emit_ingested"]
