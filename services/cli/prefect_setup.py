"""Prefect for a flow command (calibrate, ingest --process, watch, demo, worker): which server it
uses, this machine's defaults, and progress on stderr without Prefect's chatter.

- **Before Prefect is imported** (:func:`prepare_prefect`, called once the command's preconditions
  passed): a running ``magcal up`` on the store lends its Prefect server when PREFECT_API_URL is
  unset (:func:`services.cli.service_file.adopt_running_service`); Prefect's environment defaults
  (:mod:`pipelines._env`) and, with ``-v``, its log level are set — Prefect reads them when it is
  imported; and a temporary local server, if one is to start, is announced (10-16 s) and ends
  with this process even when killed (:func:`pipelines.server_guard.guard_temporary_server`).
- **The flows** (:func:`load_flows`): imported then, through the CLI's one lazy import
  (:func:`services.cli.lazy.load`), so that a refusal answers in a second, before Prefect loads.
- **Progress** (:func:`quiet_prefect`): magcal's own progress lines from the flows (each step,
  every back-stepping pass with its step [nT], the gates' outcome) go to stderr as ``magcal: …``
  with or without a terminal; Prefect's own INFO lines only with ``-v``.

May import: pipelines._env (the standard library only), services.cli (exits, lazy, service_file), the
standard library; Prefect and the flows through :func:`services.cli.lazy.load` only.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

from pipelines import _env
from services.cli.exits import LOG_LEVEL_ENV, PROJECT_PACKAGES
from services.cli.lazy import load
from services.cli.service_file import adopt_running_service


def prepare_prefect(out, home) -> None:
    """Before a flow command imports Prefect: the server it uses (a running ``magcal up``'s on
    ``home`` when PREFECT_API_URL is unset), this machine's Prefect defaults, Prefect's log level
    with ``-v``; without a server, say what the temporary one costs and have it end with this
    process even when killed (issue 25)."""
    adopt_running_service(home, out.progress)
    _env.prefect_defaults()
    if out.verbose:
        os.environ.setdefault("PREFECT_LOGGING_LEVEL", "DEBUG" if os.environ.get(LOG_LEVEL_ENV, "").upper() == "DEBUG"
                              else "INFO")
    if not os.environ.get("PREFECT_API_URL"):
        out.progress("starting Prefect's temporary local server (10-16 s; set PREFECT_API_URL to a running "
                     "`prefect server start` to make this ~2 s)")
        load("pipelines.server_guard:guard_temporary_server")()


def load_flows(module: str, out, home):
    """The flows module ``module`` (``"pipelines.flows"``), imported once Prefect is prepared
    for this command (:func:`prepare_prefect`), with Prefect's lines quietened unless ``-v``."""
    prepare_prefect(out, home)
    flows = load(module)
    quiet_prefect(out.verbose)
    return flows


def _project_roots() -> tuple[str, ...]:
    here = Path(__file__).resolve().parents[2]
    return tuple(str(here / package) + os.sep for package in PROJECT_PACKAGES)


class _ProgressHandler(logging.Handler):
    """magcal's own lines logged in flows and tasks (their run loggers), as ``magcal: …`` on stderr."""

    def __init__(self, roots: tuple[str, ...]):
        super().__init__(logging.INFO)
        self.roots = roots

    def emit(self, record: logging.LogRecord) -> None:
        if not record.pathname.startswith(self.roots):
            return
        try:
            sys.stderr.write(f"magcal: {record.getMessage()}\n")
            sys.stderr.flush()
        except Exception:  # a closed stderr must not break a flow
            pass


class _QuietFilter(logging.Filter):
    """On Prefect's console handler without ``-v``: only Prefect's own warnings and errors that are
    not about a flow or task run (those reach the command as an exception and are told in one
    line; magcal's own run-logger lines are printed by the progress handler)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return False
        return not record.name.startswith(("prefect.flow_runs", "prefect.task_runs", "prefect.events"))


_INSTALLED: list = []


def quiet_prefect(verbose: bool) -> None:
    """Call after importing a flows module (Prefect sets up its logging when it is imported):
    without ``verbose`` Prefect's console shows only its own warnings, and magcal's progress lines
    from the flows go to stderr; with ``verbose`` Prefect's console shows everything, as Prefect
    formats it."""
    if _INSTALLED:
        return
    roots = _project_roots()
    if verbose:
        _INSTALLED.append(None)
        return
    progress = _ProgressHandler(roots)
    for name in ("prefect.flow_runs", "prefect.task_runs"):
        logging.getLogger(name).addHandler(progress)
    quiet = _QuietFilter()
    for handler in logging.getLogger().handlers:
        handler.addFilter(quiet)
    for name in ("uvicorn", "fastapi"):  # the ephemeral server's loggers, if it runs in this process
        for handler in logging.getLogger(name).handlers:
            handler.addFilter(quiet)
    _INSTALLED.append(progress)


__all__ = ["prepare_prefect", "load_flows", "quiet_prefect"]
