"""``python -m pipelines.process --home H --trial T [--trial T2 …]``: run process_trial for each
trial, in order (the background path of :func:`pipelines.automation.on_trial_ingested`; several
trials are one log's compasses, each processed even when another fails, one JSON line printed
per trial); ``--calibrate JSON``: run the calibration flow of the parameters' ``level`` (spin,
backstep or swing, the default: calibrate_vehicle) with the other parameters (the background
path of :func:`pipelines.automation.start_calibration`). Exit 0 on success, 2 on error (any
trial's)."""

from __future__ import annotations

import argparse
import json
import sys

from pipelines import _env  # noqa: F401  (Prefect's environment before prefect)
from pipelines.flows import calibrate
from pipelines.flows import process_each_compass
from storage.store import Store



def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipelines.process")
    parser.add_argument("--home", required=True)
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--trial", action="append", help="a trial to process (repeat for the trials of one log)")
    what.add_argument("--calibrate", help="the calibration flow's parameters as JSON, with its level")
    args = parser.parse_args(argv)
    if args.trial is not None:
        failed = False
        for outcome in process_each_compass(args.trial, home=args.home):
            if "processing_error" in outcome:
                failed = True
                print(f"process_trial failed: {outcome['error_type']}: {outcome['processing_error']}", file=sys.stderr)
            else:
                print(json.dumps(outcome["processing"], default=str))
        return 2 if failed else 0
    parameters = dict(json.loads(args.calibrate), home=args.home)
    try:
        out = calibrate(**parameters)
    except Exception as e:
        print(f"{calibrate.name} failed: {type(e).__name__}: {e}", file=sys.stderr)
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
