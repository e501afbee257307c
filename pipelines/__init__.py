"""Prefect around the application's services (fleet/): the flows, their tasks, the worker.

- :mod:`pipelines.flows` — every flow: ``calibrate(level, …)`` (the one calibration flow),
  ``process_trial``, ``drift_check``, the ingests;
- :mod:`pipelines.tasks` — a service's stage as a Prefect task, the store opened once per flow;
- :mod:`pipelines.deploy` — the worker: the store's deployments and its background task;
- :mod:`pipelines.submission` — a flow submitted to that worker, the caller following the run
  in the store;
- :mod:`pipelines.automation` — the automatic processing after each upload, the API's "start a
  calibration" (both handed to the worker);
- :mod:`pipelines.inbox` — the inbox watcher; :mod:`pipelines.demo` — the demo.

May import: calibration, config, storage, fleet, reports, prefect, the standard library.
"""
