"""The application's services: what the fleet's calibration service does, without an orchestrator.

- :mod:`fleet.calibration_run` — one calibration at any level, for every caller (the run service);
- :mod:`fleet.run_inputs` — what a run is computed from: its level, trials, settings, input key;
- :mod:`fleet.calibration_request` — the refusals told before a calibration starts;
- :mod:`fleet.level_choice` — which level a vehicle's trials allow;
- :mod:`fleet.publication` — champion and challenger: may a new version replace the one in service;
- :mod:`fleet.apply` — a coefficient document applied to a log;
- :mod:`fleet.drift_check` — a mission's field and heading against the version in service;
- :mod:`fleet.trial_processing` — what a newly ingested trial calls for;
- :mod:`fleet.inbox_ingest` — a landed log ingested (or refused) as the inbox does it;
- :mod:`fleet.messages` — error messages that never carry a file's content;
- :mod:`fleet.report_sources` — the reports' inputs read from the store (no matplotlib);
- :mod:`fleet.report_pages` — the run, history and fleet pages drawn from a store;
- :mod:`fleet.errors` — the coded refusals of these services.

Prefect (pipelines/) wraps these services' stages as tasks; the CLI and the API (services/) call
them through the flows or, where no flow is needed, directly. A notebook or a test can call
them with a store and nothing else.

May import: calibration, storage, reports, config, the standard library (no Prefect, FastAPI or argparse).
"""
