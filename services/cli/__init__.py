"""``magcal``: one command line for fleet engineers and for scripts.

Every command takes ``--home DIR`` (default ``$MAGCAL_HOME``, else ``./magcal-data``),
``--json`` (machine output on stdout) and ``-v`` (Prefect's own log lines and every traceback).
Errors are one line on stderr — ``magcal: error: …`` — and exit 2; a rejected calibration exits 1
(:mod:`services.cli.exits`). Commands that only read refuse a home without a store and create
nothing (:mod:`services.cli.common`).

The package, one module per command group: :mod:`~services.cli.parser` (every command's options),
:mod:`~services.cli.dispatch` (home, the command's function, refusals), then ``ingest``,
``calibrate``, ``records`` (coefficients, history, fleet), ``apply``, ``report``, ``tokens``,
``keys``, ``store``, ``vehicle``, ``segments``, ``sql``, ``admin`` (publish, reject, rollback,
trials, runs, min-level), ``simulate``, ``up``, ``service`` (watch, serve, worker, demo) and
``config``. Start-up is handled in one place, :mod:`services.cli.lazy`: this module and the parser
import nothing heavy, and a command's module is imported only when it runs, so ``magcal --help``,
``magcal config`` and ``magcal vehicle-sync`` answer without the store or Prefect.

The quick commands (coefficients, history, fleet, apply, report, token, config, ingest) call the
store directly and never import Prefect. The flow commands (calibrate, ingest --process, watch,
demo, worker) run Prefect flows (:mod:`services.cli.prefect_setup`): with no PREFECT_API_URL
Prefect starts a temporary local server in this process first (10-16 s on a small machine); with
PREFECT_API_URL set to a running ``prefect server start`` (or a running ``magcal up`` on the
store) each such command costs ~2-3 s of Prefect and its runs are kept there.

May import: services.cli.parser, services.cli.lazy, the standard library; everything else through
:func:`services.cli.lazy.load`.
"""

from __future__ import annotations

import sys

from services.cli.lazy import load
from services.cli.parser import build_parser


def main(argv: list[str] | None = None) -> int:
    """Run ``magcal`` with ``argv`` (default ``sys.argv[1:]``); the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["vehicle-sync"]:
        # The vehicle client parses its own options (argparse's REMAINDER drops a leading --help).
        return load("vehicle.client:main")(argv[1:], prog="magcal vehicle-sync")
    args = build_parser().parse_args(argv)  # --help and a usage error end here, having imported nothing heavy
    return load("services.cli.dispatch:run_command")(args)


__all__ = ["main", "build_parser"]
