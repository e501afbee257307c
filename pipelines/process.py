"""``python -m pipelines.process --home H --trial T``: run process_trial once (the background
path of :func:`pipelines.automation.on_trial_ingested`); ``--calibrate JSON``: run
calibrate_vehicle with those parameters (the background path of
:func:`pipelines.automation.start_calibration`). Exit 0 on success, 2 on error."""

from __future__ import annotations

import argparse
import json
import sys

from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)
from pipelines.flows import calibrate_vehicle
from pipelines.processing import process_trial
from storage.store import Store


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipelines.process")
    parser.add_argument("--home", required=True)
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--trial")
    what.add_argument("--calibrate", help="calibrate_vehicle's parameters as JSON")
    args = parser.parse_args(argv)
    try:
        if args.calibrate is not None:
            out = calibrate_vehicle(**dict(json.loads(args.calibrate), home=args.home))
        else:
            out = process_trial(args.trial, home=args.home)
    except Exception as e:
        what = "calibrate_vehicle" if args.calibrate is not None else "process_trial"
        print(f"{what} failed: {type(e).__name__}: {e}", file=sys.stderr)
        if args.calibrate is not None:
            _fail_prepared_run(args.home, json.loads(args.calibrate).get("run_id"), e)
        return 2
    print(json.dumps(out, default=str))
    return 0


def _fail_prepared_run(home: str, run_id: str | None, error: Exception) -> None:
    """A run created by start_calibration whose flow never got going is marked failed, not left running."""
    if not run_id:
        return
    store = Store.open(home)
    if store.runs.get(run_id).get("status") == "running":
        store.runs.finish(run_id, "failed", metrics={}, gates=[], error=f"{type(error).__name__}: {error}")


if __name__ == "__main__":
    raise SystemExit(main())
