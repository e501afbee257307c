"""Serve this store's flows against a Prefect server (``magcal worker``).

With PREFECT_API_URL pointing at a running ``prefect server start``, :func:`serve_deployments`
registers and serves, in this one process:

- ``process_trial/magcal-<home hash>``: triggered by the ``trial.ingested`` events of this
  store (DeploymentEventTrigger on the event name and the ``magcal.home`` resource label, the
  event payload's home and trial_id as parameters) — what :func:`pipelines.automation.on_trial_ingested` emits;
- ``calibrate/magcal-<home hash>`` (the API's calibrate, every level) and
  ``drift_check/magcal-<home hash>``: on demand
  (``prefect deployment run``, Prefect's UI), with this home as default;
- the background task submitted flows run in (:func:`pipelines.submission.submitted_flow_task`,
  Prefect's task worker): a flow submitted by the API or the CLI runs in a thread of this
  process, warm — the deployments' runs each start a new Python process, which imports Prefect,
  the numerics and the store again (seconds).

One worker serves one home. Serving polls for deployments' runs every
PREFECT_RUNNER_POLL_FREQUENCY seconds (set to 2 here unless set); background tasks arrive over
the task worker's websocket at once. May import: pipelines, prefect, the standard library.
"""

from __future__ import annotations

import argparse
import asyncio
import os

from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)

from prefect import aserve
from prefect.events import DeploymentEventTrigger
from prefect.settings import temporary_settings
from prefect.task_worker import aserve as serve_tasks

from pipelines.flows import SERVED, calibrate, drift_check, process_trial
from pipelines.names import EVENT_NAME, deployment_name
from pipelines.submission import TASK_WORKER_LIMIT, submitted_flow_task, task_settings
from storage.paths import resolve_home

def deployments(home: str):
    """This home's deployments, one per flow of :data:`pipelines.names.SERVED_FLOWS`:
    process_trial (run on each ``trial.ingested`` of the home), the calibration of each level and
    the drift check."""
    name = deployment_name(home)
    trigger = DeploymentEventTrigger(
        expect={EVENT_NAME}, match={"magcal.home": name},
        parameters={"home": "{{ event.payload.home }}", "trial_id": "{{ event.payload.trial_id }}"})
    return [
        process_trial.to_deployment(name=name, parameters={"home": home}, triggers=[trigger],
                                    description=f"Process each trial ingested into {home}"),
        calibrate.to_deployment(name=name, parameters={"home": home},
                                description=f"Calibrate a vehicle of {home} at a level (spin, backstep, swing)"),
        drift_check.to_deployment(name=name, parameters={"home": home},
                                  description=f"Drift-check a mission of {home}"),
    ]


def serve_deployments(home: str, *, limit: int | None = None) -> None:
    """Register this home's deployments on the server, run their flow runs and the flows
    submitted to this home's background task, until Ctrl-C or SIGTERM (blocks)."""
    if not os.environ.get("PREFECT_API_URL"):
        raise ValueError("magcal worker needs a Prefect server: start one with `prefect server start` and set "
                         "PREFECT_API_URL=http://127.0.0.1:4200/api")
    os.environ.setdefault("PREFECT_RUNNER_POLL_FREQUENCY", "2")
    served = deployments(home)  # built outside the loop: inside one, to_deployment is a coroutine
    try:
        with temporary_settings(task_settings(home)):
            asyncio.run(_serve(served, submitted_flow_task(home), limit))
    except KeyboardInterrupt:  # Ctrl-C, or `magcal up` stopping: both servers stopped with the loop
        pass


async def _serve(served: list, background_task, limit: int | None) -> None:
    await asyncio.gather(aserve(*served, limit=limit, print_starting_message=True),
                         serve_tasks(background_task, limit=TASK_WORKER_LIMIT))


def main(argv=None) -> int:

    parser = argparse.ArgumentParser(prog="python -m pipelines.deploy")
    parser.add_argument("--home")
    args = parser.parse_args(argv)
    serve_deployments(str(resolve_home(args.home)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
