"""``python -m pipelines.process --home H --trial T``: run process_trial once (the background
path of :func:`pipelines.automation.on_trial_ingested`). Exit 0 on success, 2 on error."""

from __future__ import annotations

import argparse
import json
import sys


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipelines.process")
    parser.add_argument("--home", required=True)
    parser.add_argument("--trial", required=True)
    args = parser.parse_args(argv)
    from pipelines import _env  # noqa: F401
    from pipelines.automation import process_trial
    try:
        out = process_trial(args.trial, home=args.home)
    except Exception as e:
        print(f"process_trial failed: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    print(json.dumps(out, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
