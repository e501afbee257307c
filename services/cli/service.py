"""The commands that run a part of the service: ``magcal watch`` (the inbox watcher), ``serve``
(the HTTP API), ``worker`` (the automatic processing on a Prefect server) and ``demo`` (a
simulated fleet through every flow). ``magcal up`` runs them together (:mod:`services.cli.up`).

The three that run Prefect flows import them once their own checks passed
(:func:`services.cli.prefect_setup.load_flows`, :func:`~services.cli.prefect_setup.prepare_prefect`).

May import: config.settings, services.server, services.cli (common, exits, lazy, prefect_setup), the
standard library; the flows through :func:`services.cli.lazy.load`.
"""

from __future__ import annotations

import signal
from pathlib import Path

from config.settings import get_settings
from services.cli import common as cli_common
from services.cli.exits import EXIT_OK
from services.cli.lazy import load
from services.cli.prefect_setup import load_flows, prepare_prefect
from services.server import serve


def cmd_watch(args, out) -> int:
    inbox = Path(args.dir)
    if not inbox.is_dir():
        raise FileNotFoundError(f"inbox folder {inbox} does not exist")
    cli_common.writable_store(args, out)
    inboxes = load_flows("pipelines.inbox", out, args.home_path)
    watcher = inboxes.InboxWatcher(inbox, args.home_path, interval_s=args.interval, settle_s=args.settle,
                           echo=(lambda m: None) if args.json else out.note)

    def on_sigterm(signum, frame):  # stop after the file in hand; atexit then stops Prefect's server
        if watcher.stopping:
            raise KeyboardInterrupt
        out.note("SIGTERM: stopping after the file in hand")
        watcher.stop()

    signal.signal(signal.SIGTERM, on_sigterm)
    if args.once:
        results = watcher.run_once()
        counts = inboxes.summary_counts(results)
        text = f"{counts['handled']} file(s) handled: {counts['processed']} processed, {counts['failed']} failed"
        if counts["deferred"]:
            text += f"; {counts['deferred']} still being written, left for the next run"
        out.result(results, text)
        if watcher.stopping:
            out.note("stopped by SIGTERM before every file was handled")
            return 1
        return 1 if counts["failed"] else EXIT_OK  # 1: a file failed (see failed/ and its result)
    out.note(f"watching {inbox.absolute()} every {args.interval:g} s, taking files unchanged for "
             f"{watcher.settle_s:g} s (Ctrl-C or SIGTERM to stop); drop files at "
             "<vehicle_id>/<kind>/<name>.csv|.parquet|.BIN|.tlog")
    try:
        handled = watcher.run(max_polls=args.max_polls)
    except KeyboardInterrupt:
        out.note("stopped")
        return EXIT_OK
    if watcher.stopping:
        out.note("stopped")
    out.result({"handled": handled}, f"{handled} file(s) handled")
    return EXIT_OK


def cmd_serve(args, out) -> int:
    settings = get_settings()
    cli_common.writable_store(args, out)
    serve(args.home_path, args.host or settings.api_host, args.port or settings.api_port,
          args.workers or settings.api_workers)
    return EXIT_OK


def cmd_worker(args, out) -> int:
    cli_common.writable_store(args, out)
    prepare_prefect(out, args.home_path)  # the worker keeps Prefect's own log lines: its log is up's
    load("pipelines.deploy:serve_deployments")(str(args.home_path))
    return EXIT_OK


def cmd_demo(args, out) -> int:
    demo = load_flows("pipelines.demo", out, args.home_path)
    summary = demo.run_demo(args.home_path, progress=out.progress, rate_hz=args.rate_hz)
    out.result(summary, demo.summary_text(summary))
    return EXIT_OK


__all__ = ["cmd_watch", "cmd_serve", "cmd_worker", "cmd_demo"]
