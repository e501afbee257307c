"""Run every benchmark (or the ones named) and print their figures.

    python -m bench                 # all, at full size
    python -m bench calibration api # some
    python -m bench --quick         # all, at a small size (a smoke run)

Each benchmark module ``bench/bench_<name>.py`` has ``main(argv) -> dict``. The figures are
printed and written as JSON to ``bench/out/<name>.json``.
"""

from __future__ import annotations

import importlib
import json
import pathlib
import sys
import time

BENCHMARKS = ("calibration", "ingest", "pipeline", "api", "report", "models", "up")


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    quick = "--quick" in argv
    names = [a for a in argv if not a.startswith("-")] or list(BENCHMARKS)
    out_dir = pathlib.Path(__file__).parent / "out"
    out_dir.mkdir(exist_ok=True)
    failures = 0
    started_all = time.perf_counter()
    walls = {}
    for name in names:
        try:
            module = importlib.import_module(f"bench.bench_{name}")
        except ModuleNotFoundError as e:
            print(f"== {name}: not available ({e})")
            failures += 1
            continue
        print(f"== {name}")
        started = time.perf_counter()
        try:
            figures = module.main(["--quick"] if quick else [])
        # A failing benchmark must not hide the others' figures — nor one whose argparse refuses
        # its arguments (SystemExit, which is no Exception).
        except (Exception, SystemExit) as e:
            print(f"   {name} failed: {type(e).__name__}: {e}")
            failures += 1
            continue
        figures = dict(figures or {})
        figures["bench_wall_s"] = walls[name] = round(time.perf_counter() - started, 2)
        (out_dir / f"{name}.json").write_text(json.dumps(figures, indent=2, default=str))
    print(f"== {len(names) - failures} of {len(names)} benchmarks ran{' (--quick)' if quick else ''} in "
          f"{time.perf_counter() - started_all:.1f} s: " + ", ".join(f"{k} {v:.1f} s" for k, v in walls.items()))
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
