"""One parsed ``magcal`` command, run: its home resolved, its function imported
(:func:`services.cli.lazy.load` of ``args.function``) and called, and whatever it raises told in
one line (:func:`services.cli.exits.error_exit`). Every command runs in its own process.

May import: storage.paths, services.cli (exits, lazy, output), the standard library.
"""

from __future__ import annotations

import sys

from services.cli.exits import EXIT_INTERRUPTED, error_exit, verbose_from_env
from services.cli.lazy import load
from services.cli.output import Out
from storage.paths import resolve_home


def run_command(args) -> int:
    """Run the command ``args`` names (``args.function``: ``"module:function"``); its exit code."""
    verbose = bool(getattr(args, "verbose", False)) or verbose_from_env()
    out = Out(getattr(args, "json", False), verbose=verbose)
    try:
        args.home_path = resolve_home(args.home)
        args.home = str(args.home_path)
        return load(args.function)(args, out)
    except KeyboardInterrupt:
        sys.stderr.write("magcal: interrupted\n")
        return EXIT_INTERRUPTED
    except Exception as e:
        return error_exit(e, verbose)


__all__ = ["run_command"]
