"""What every ``magcal`` command shares: finding the store and the vehicle, refusing in one line,
and progress on stderr without Prefect's chatter.

- **The store.** A command that only reads opens the store with :func:`open_existing_store`: no
  store at the home is a refusal (``no store at PATH (set MAGCAL_HOME or --home)``), and nothing
  is created. Only a writing command (ingest, watch, demo, serve, worker, token create) creates
  one, with :func:`open_store_for_writing`, and says so when it does.
- **The vehicle.** Every ``--vehicle`` of an existing vehicle goes through :func:`known_vehicle`:
  an unknown id is one answer everywhere, with "did you mean AUV-01?" for a case difference or
  a near miss (difflib).
- **Preconditions of the flow commands** (:func:`services.cli.calibrate.level_preconditions`) are checked with
  the store alone, before Prefect is imported: a simple mistake answers in a second, in one line.
- **Refusals and exit codes** (:func:`error_exit`): an expected refusal is one line on stderr,
  ``magcal: error: …``, no traceback; a real bug (an exception type no layer raises on purpose)
  also prints its traceback. ``-v`` / ``MAGCAL_LOG_LEVEL=DEBUG`` (or ``MAGCAL_DEBUG=1``) shows
  every traceback.
- **Progress** (:func:`quiet_prefect`): magcal's own progress lines from the flows (each step,
  every back-stepping pass with its step [nT], the gates' outcome) go to stderr as ``magcal: …``
  with or without a terminal; Prefect's own INFO lines only with ``-v``.

Exit codes of every command:

====  ===========================================================================
0     done (a calibration: published)
1     a calibration ran and was rejected by its gates or a refused step
2     usage error or a refused precondition (no store, unknown vehicle, missing trials,
      bad file …) — nothing was changed
130   interrupted (Ctrl-C)
====  ===========================================================================

May import: storage and pipelines.runs (lazily, never Prefect), the standard library.
"""

from __future__ import annotations

import difflib
import gc
import logging
import os
import sys
import traceback
from contextlib import contextmanager
from pathlib import Path

EXIT_OK, EXIT_REJECTED, EXIT_USAGE = 0, 1, 2
EXIT_INTERRUPTED = 130
#: The environment variable that turns on verbose output (``DEBUG``, or ``INFO`` for Prefect's lines).
LOG_LEVEL_ENV = "MAGCAL_LOG_LEVEL"
CATALOG_FILE = "catalog.duckdb"


# --------------------------------------------------------------------------------------------
# Errors the CLI raises itself


class CliError(Exception):
    """A refusal of the command line; ``code`` is stable (for scripts and tests), the message one
    line that says what to do."""

    code = "cli_error"


class NoStoreError(CliError, LookupError):
    """The home holds no store and the command only reads."""

    code = "no_store"


class UnknownVehicleError(CliError, LookupError):
    """The store holds no vehicle of that id."""

    code = "unknown_vehicle"


class PreconditionError(CliError, ValueError):
    """A flow command's input is not there or not usable (checked before Prefect starts)."""

    code = "precondition"


# --------------------------------------------------------------------------------------------
# The store


#: Folders only a store has: a home holding one of them is a store even when its catalog is
#: missing (``Store.open`` then refuses with ``catalog_missing`` and the repair advice).
STORE_FOLDERS = ("trials", "published", "versions", "auth")


def store_exists(home: Path) -> bool:
    """True when ``home`` holds a store: its catalog file, or data folders a store writes."""
    home = Path(home)
    return (home / CATALOG_FILE).is_file() or any((home / name).is_dir() for name in STORE_FOLDERS)


def open_existing_store(home: Path):
    """The store at ``home`` for a command that reads; :class:`NoStoreError` when there is none
    (nothing is created)."""
    home = Path(home)
    if not store_exists(home):
        raise NoStoreError(f"no store at {home} (set MAGCAL_HOME or --home)")
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.store import Store
    return Store.open(home)


def open_store_for_writing(home: Path, note=None):
    """The store at ``home``, created when missing (a writing command); ``note(text)`` is told
    when a new store is created, so a mistyped home does not go unnoticed."""
    home = Path(home)
    created = not store_exists(home)
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.store import Store
    store = Store.open(home)
    if created and note is not None:
        note(f"created a new store at {home}")
    return store


# --------------------------------------------------------------------------------------------
# Vehicles


def suggest_vehicle(vehicle_id: str, known: list[str]) -> str | None:
    """The known vehicle id ``vehicle_id`` was probably meant to be: the same id in another case,
    else the closest by difflib (ratio ≥ 0.6, compared case-folded); None when nothing is close."""
    folded = {k.casefold(): k for k in known}
    if vehicle_id.casefold() in folded:
        return folded[vehicle_id.casefold()]
    close = difflib.get_close_matches(vehicle_id.casefold(), list(folded), n=1, cutoff=0.6)
    return folded[close[0]] if close else None


def unknown_vehicle_error(vehicle_id: str, known: list[str], home) -> UnknownVehicleError:
    """The one answer to an unknown vehicle id."""
    guess = suggest_vehicle(vehicle_id, known)
    hint = f"did you mean {guess}?" if guess else ("known: " + ", ".join(known[:8]) + (" …" if len(known) > 8 else "")
                                                   if known else "the store holds no vehicle yet")
    return UnknownVehicleError(f"no vehicle {vehicle_id} in the store at {home} ({hint})")


def known_vehicle(store, vehicle_id: str) -> str:
    """``vehicle_id`` if the store knows it (it has trials or versions), else
    :class:`UnknownVehicleError`; an id that is not a valid id is refused first."""
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.paths import check_vehicle_id
    check_vehicle_id(vehicle_id)
    known = [v["vehicle_id"] for v in store.list_vehicles()]
    if vehicle_id not in known:
        raise unknown_vehicle_error(vehicle_id, known, store.home)
    return vehicle_id


def vehicle_to_write(store, vehicle_id: str, *, new_vehicle: bool = False) -> str | None:
    """Check ``vehicle_id`` for a command that may add a vehicle (ingest); return None for a
    known id, else the note to tell once the write succeeded ("new vehicle …"). A new id that
    differs from a known one only in case is refused: nobody means to run AUV-01 and auv-01
    side by side; one within one edit of a known one (AUV-022 beside AUV-02) is refused unless
    ``new_vehicle`` (``--new-vehicle``: :func:`storage.vehicles.check_new_vehicle_id`)."""
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.paths import check_vehicle_id
    from storage.vehicles import check_new_vehicle_id
    check_vehicle_id(vehicle_id)
    known = [v["vehicle_id"] for v in store.list_vehicles()]
    if vehicle_id in known:
        return None
    same = [k for k in known if k.casefold() == vehicle_id.casefold()]
    if same:
        raise UnknownVehicleError(f"no vehicle {vehicle_id} in the store at {store.home} (did you mean {same[0]}?); "
                                  "vehicle ids differ in case only by mistake: use the known id")
    check_new_vehicle_id(vehicle_id, known, new_vehicle=new_vehicle, how="--new-vehicle")
    if not known:
        return f"new vehicle {vehicle_id}"
    return (f"new vehicle {vehicle_id} (the store knew {len(known)}: {', '.join(known[:8])}"
            f"{' …' if len(known) > 8 else ''})")


# --------------------------------------------------------------------------------------------
# Preconditions of the flow commands (no Prefect)


def named_trials_exist(store, calibration: str | None = None, out_and_back: str | None = None,
                       validation: str | None = None) -> None:
    """A trial named on the command line that is not in the store is told with its option
    (``--calibration-trial: no trial …``), before what is missing."""
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.errors import NotFoundError
    for option, trial_id in (("--calibration-trial", calibration), ("--out-and-back-trial", out_and_back),
                             ("--validation-trial", validation)):
        if trial_id is not None:
            try:
                store.trials.get(trial_id)
            except NotFoundError as e:
                raise NotFoundError(f"{option}: {e}") from None


def check_trial_units(store, trials: dict[str, str]) -> str:
    """A precondition of ``ingest --process``: the trials' magnetometer units agree.

    trials : ``{kind: trial_id}``. Looks the trials up in the store and calls the one check,
    :func:`storage.units.check_trial_units` (the same the flows and the API run): a spin in
    ``counts`` with an out-and-back in ``mG`` raises its :class:`storage.errors.UnitsMismatchError`
    (one line, naming both units and trials). Returns the units the fit works in.
    """
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.units import check_trial_units as units_of_the_fit
    return units_of_the_fit({kind: store.trials.get(trial_id) for kind, trial_id in trials.items()})


# --------------------------------------------------------------------------------------------
# Verbosity, progress and Prefect's logging


def verbose_from_env() -> bool:
    """True when ``MAGCAL_LOG_LEVEL`` asks for DEBUG or INFO, or ``MAGCAL_DEBUG`` is set."""
    level = os.environ.get(LOG_LEVEL_ENV, "").strip().upper()
    return level in ("DEBUG", "INFO") or bool(os.environ.get("MAGCAL_DEBUG"))


def _project_roots() -> tuple[str, ...]:
    here = Path(__file__).resolve().parents[1]
    return tuple(str(here / package) + os.sep for package in ("pipelines", "calibration", "storage", "reports"))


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
    """Call after importing the flows (Prefect has then set up its logging): without ``verbose``
    Prefect's console shows only its own warnings, and magcal's progress lines from the flows go
    to stderr; with ``verbose`` Prefect's console shows everything, as Prefect formats it."""
    if _INSTALLED:
        return
    from prefect import flow  # noqa: F401  (Prefect sets up its logging when its main module loads)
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


@contextmanager
def imports_without_gc():
    """Around a flow command's heavy imports (storage, the numerics, Prefect, the flows): the
    cyclic garbage collector off, then what the imports made frozen (``gc.freeze``) and the
    collector on again. Importing them leaves ~160 000 container objects the collector tracks
    and only a few thousand garbage cycles (~430 collections, ~7 000 objects freed); with the
    collector on it scans the survivors again and again while importing, during the flow and
    once more at exit (together ~0.5-0.8 s CPU of a
    ``magcal calibrate``, measured with ``bench/bench_up.py``). Frozen objects stay alive, as
    imported modules do anyway."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.freeze()
            gc.enable()


def prepare_prefect(verbose: bool, note=None) -> None:
    """Before a flow command imports Prefect: this machine's Prefect defaults, and say what the
    temporary server costs when no PREFECT_API_URL is set."""
    # importing _env sets Prefect's environment defaults: only where Prefect starts
    from pipelines import _env
    _env.prefect_defaults()
    if verbose:
        os.environ.setdefault("PREFECT_LOGGING_LEVEL", "DEBUG" if os.environ.get(LOG_LEVEL_ENV, "").upper() == "DEBUG"
                              else "INFO")
    if not os.environ.get("PREFECT_API_URL") and note is not None:
        note("starting Prefect's temporary local server (10-16 s; set PREFECT_API_URL to a running "
             "`prefect server start` to make this ~2 s)")


# --------------------------------------------------------------------------------------------
# One line per refusal


def expected_errors() -> tuple:
    """Exception types every layer raises on purpose with a message for the user."""
    # the numerics (numpy, scipy.optimize, ~1 s): not for --help, config or vehicle-sync
    from calibration.errors import CalibrationError
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.errors import StoreError
    return (CliError, CalibrationError, StoreError, FileNotFoundError, FileExistsError, ValueError, LookupError,
            OSError)


def is_expected(error: BaseException) -> bool:
    """True for a refusal raised on purpose; False for a bug (a KeyError or IndexError is a
    LookupError, but no layer raises one to tell the user something)."""
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.errors import StoreError
    if isinstance(error, (KeyError, IndexError)) and not isinstance(error, (CliError, StoreError)):
        return False
    return isinstance(error, expected_errors())


def one_line(error: BaseException) -> str:
    """The error's message on one line (its type name when it has none)."""
    return " ".join(str(error).split()) or type(error).__name__


def error_exit(error: Exception, verbose: bool) -> int:
    """Tell ``error`` on stderr and return the exit code: one line for an expected refusal; the
    traceback first for a real bug, or always with ``verbose``."""
    expected = is_expected(error)
    if verbose or not expected:
        traceback.print_exception(error, file=sys.stderr)
    # the storage package (its redact module alone is cheap) stays out of --help: only a refusal loads it
    from storage.redact import redact_urls
    message = redact_urls(one_line(error))  # a URL's password never reaches a terminal (issue 25 item 6)
    if not expected:
        message = f"{type(error).__name__}: {message} (a bug: please report it with the traceback above)"
    sys.stderr.write(f"magcal: error: {message}\n")
    sys.stderr.flush()
    return EXIT_USAGE


# --------------------------------------------------------------------------------------------
# Numbers people read


def age_text(age_days: float | None) -> str:
    """An age as people read it: ``5.3 h`` under two days, else ``2.1 d`` (one decimal); '' for None."""
    if age_days is None:
        return ""
    hours = age_days * 24.0
    return f"{hours:.1f} h" if hours < 48.0 else f"{age_days:.1f} d"


__all__ = ["EXIT_OK", "EXIT_REJECTED", "EXIT_USAGE", "EXIT_INTERRUPTED", "CliError", "NoStoreError",
           "UnknownVehicleError", "PreconditionError", "store_exists", "open_existing_store", "open_store_for_writing",
           "suggest_vehicle", "known_vehicle", "vehicle_to_write", "unknown_vehicle_error",
           "named_trials_exist",
           "check_trial_units", "verbose_from_env", "quiet_prefect", "prepare_prefect", "error_exit", "one_line",
           "age_text", "imports_without_gc"]
