"""Serve the automatic processing against a Prefect server (``magcal worker``).

With PREFECT_API_URL pointing at a running ``prefect server start``, :func:`serve_deployments`
registers and serves, in this process:

- ``process_trial/magcal-<home hash>``: triggered by the ``trial.ingested`` events of this
  store (DeploymentEventTrigger on the event name and the ``magcal.home`` resource label, the
  event payload's home and trial_id as parameters) — what :func:`pipelines.automation.on_trial_ingested` emits;
- ``calibrate/magcal-<home hash>`` (the API's calibrate, every level) and
  ``drift_check/magcal-<home hash>``: on demand
  (``prefect deployment run`` or ``run_deployment``), with this home as default.

One worker serves one home. Serving polls for runs every PREFECT_RUNNER_POLL_FREQUENCY seconds
(set to 2 here unless set). May import: pipelines, prefect, the standard library.
"""

from __future__ import annotations

import argparse
import os

from prefect import serve
from prefect.events import DeploymentEventTrigger
from pipelines import _env  # noqa: F401

from pipelines.automation import EVENT_NAME, deployment_name
from pipelines.flows import calibrate, drift_check, process_trial
from storage.paths import resolve_home


def deployments(home: str):
    """This home's deployments, one per flow of :data:`pipelines.automation.SERVED_FLOWS`:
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
    """Register this home's deployments on the server and run their flow runs (blocks)."""
    if not os.environ.get("PREFECT_API_URL"):
        raise ValueError("magcal worker needs a Prefect server: start one with `prefect server start` and set "
                         "PREFECT_API_URL=http://127.0.0.1:4200/api")
    os.environ.setdefault("PREFECT_RUNNER_POLL_FREQUENCY", "2")
    serve(*deployments(home), limit=limit, print_starting_message=True)


def main(argv=None) -> int:

    parser = argparse.ArgumentParser(prog="python -m pipelines.deploy")
    parser.add_argument("--home")
    args = parser.parse_args(argv)
    serve_deployments(str(resolve_home(args.home)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
