"""Run every benchmark (or the ones named) and print their figures.

    python -m bench                 # all, at full size
    python -m bench calibration api # some
    python -m bench --quick         # all, at a small size (a smoke run)
    python -m bench models --no-magyc   # options go on to the benchmarks that take them

Each benchmark module ``bench/bench_<name>.py`` has ``main(argv) -> dict``. The figures are
printed and written as JSON to ``bench/out/<name>.json``.

Every option is passed on, in order and with its value (``--duration 5``, ``--rows=1000``), to
each benchmark whose module names it; ``--quick`` goes to all. An option no benchmark to run
names is refused (exit 2) rather than silently dropped.
"""

from __future__ import annotations

import importlib
import inspect
import json
import pathlib
import sys
import time

BENCHMARKS = ("calibration", "marginal", "ingest", "pipeline", "api", "report", "models", "up", "catalog", "analytics",
              "fleet")


def split_arguments(argv: list[str]) -> tuple[list[str], list[list[str]]]:
    """The benchmark names and the options of a ``python -m bench`` command line: each option as
    its words (``["--duration", "5"]``); a word after an option that is no benchmark name and does
    not start with ``-`` is that option's value."""
    names, options = [], []
    for word in argv:
        if word.startswith("-"):
            options.append([word])
        elif word in BENCHMARKS or not options:
            names.append(word)
        else:
            options[-1].append(word)
    return names, options


def options_for(module, options: list[list[str]]) -> list[str]:
    """The words of ``options`` the benchmark ``module`` takes: ``--quick``, and every option its module's
    source names (argparse or a plain ``"--flag" in argv``)."""
    try:
        source = inspect.getsource(module)
    except (OSError, TypeError):
        source = ""
    words = []
    for option in options:
        flag = option[0].split("=", 1)[0]
        if flag == "--quick" or f'"{flag}"' in source or f"'{flag}'" in source:
            words += option
    return words


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    quick = "--quick" in argv
    names, options = split_arguments(argv)
    names = names or list(BENCHMARKS)
    modules = {}
    for name in names:
        try:
            modules[name] = importlib.import_module(f"bench.bench_{name}")
        except ModuleNotFoundError as e:
            modules[name] = e
    taken = {o[0].split("=", 1)[0] for name, m in modules.items() if not isinstance(m, Exception)
             for o in options if options_for(m, [o])}
    unknown = [o[0] for o in options if o[0].split("=", 1)[0] not in taken]
    if unknown:
        print(f"bench: {', '.join(unknown)} is taken by none of: {', '.join(names)}", file=sys.stderr)
        return 2
    out_dir = pathlib.Path(__file__).parent / "out"
    out_dir.mkdir(exist_ok=True)
    failures = 0
    started_all = time.perf_counter()
    walls = {}
    for name in names:
        module = modules[name]
        if isinstance(module, Exception):
            print(f"== {name}: not available ({module})")
            failures += 1
            continue
        print(f"== {name}")
        started = time.perf_counter()
        try:
            figures = module.main(options_for(module, options))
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
