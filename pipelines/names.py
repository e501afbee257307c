"""The names Prefect knows this store's work by: the flows a worker serves, the deployment and
the background task of one store, the event an upload emits.

Light on purpose (the standard library and storage.paths): ``magcal up``, the worker and the
submitting caller name the same things without importing Prefect or one another.

May import: storage.paths, the standard library.
"""

from __future__ import annotations

import hashlib

from storage.paths import resolve_home

#: The event an upload emits per new trial (payload {home, trial_id}).
EVENT_NAME = "trial.ingested"
#: The flow that decides what a newly ingested trial calls for (pipelines.flows.process_trial).
FLOW_NAME = "process_trial"
#: The one calibration flow (pipelines.flows.calibrate, every level), by its Prefect name.
CALIBRATE_FLOW = "calibrate"
#: Every flow a worker serves for a home (pipelines.deploy.deployments), by its Prefect name.
SERVED_FLOWS = (FLOW_NAME, CALIBRATE_FLOW, "drift_check")


def deployment_name(home) -> str:
    """The name of this store's deployments: one worker serves one home."""
    return "magcal-" + hashlib.sha256(str(resolve_home(home)).encode()).hexdigest()[:10]


def submitted_task_name(home) -> str:
    """The name of the background task this home's worker runs submitted flows in
    (:func:`pipelines.submission.submitted_flow_task`): Prefect hands a task run to the workers
    subscribed to its task's key, made of this name, so each store has its own."""
    return "submitted_flow_" + deployment_name(home).removeprefix("magcal-")


__all__ = ["EVENT_NAME", "FLOW_NAME", "CALIBRATE_FLOW", "SERVED_FLOWS", "deployment_name", "submitted_task_name"]
