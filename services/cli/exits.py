"""How every ``magcal`` command ends: its exit code, and a refusal told in one line.

- **Refusals** (:func:`error_exit`): an expected refusal is one line on stderr,
  ``magcal: error: …``, no traceback; a real bug (an exception type no layer raises on purpose)
  also prints its traceback. ``-v`` / ``MAGCAL_LOG_LEVEL=DEBUG`` (or ``MAGCAL_DEBUG=1``) shows
  every traceback.
- **The CLI's own refusals** are :class:`CliError` exceptions with a stable ``code``.

Exit codes of every command:

====  ===========================================================================
0     done (a calibration: published)
1     a calibration ran and was rejected by its gates or a refused step
2     usage error or a refused precondition (no store, unknown vehicle, missing trials,
      bad file …) — nothing was changed
130   interrupted (Ctrl-C)
====  ===========================================================================

Light on purpose (every command, ``config`` too, ends here): the error types of the numerics and
the store, never the store itself.
May import: calibration.errors, storage.errors, storage.redact, the standard library.
"""

from __future__ import annotations

import os
import sys
import traceback

from calibration.errors import CalibrationError
from storage.errors import StoreError
from storage.redact import redact_urls

EXIT_OK, EXIT_REJECTED, EXIT_USAGE = 0, 1, 2
EXIT_INTERRUPTED = 130
#: The environment variable that turns on verbose output (``DEBUG``, or ``INFO`` for Prefect's lines).
LOG_LEVEL_ENV = "MAGCAL_LOG_LEVEL"


# --------------------------------------------------------------------------------------------
# Errors the CLI raises itself


class CliError(Exception):
    """A refusal of the command line; ``code`` is stable (for scripts and tests), the message one
    line that says what to do."""

    code = "cli_error"


class NoStoreError(CliError, LookupError):
    """The home holds no store and the command only reads."""

    code = "no_store"


class PreconditionError(CliError, ValueError):
    """A flow command's input is not there or not usable (checked before Prefect starts)."""

    code = "precondition"


# --------------------------------------------------------------------------------------------
# Verbosity


def verbose_from_env() -> bool:
    """True when ``MAGCAL_LOG_LEVEL`` asks for DEBUG or INFO, or ``MAGCAL_DEBUG`` is set."""
    level = os.environ.get(LOG_LEVEL_ENV, "").strip().upper()
    return level in ("DEBUG", "INFO") or bool(os.environ.get("MAGCAL_DEBUG"))


# --------------------------------------------------------------------------------------------
# One line per refusal


def expected_errors() -> tuple:
    """Exception types every layer raises on purpose with a message for the user."""
    return (CliError, CalibrationError, StoreError, FileNotFoundError, FileExistsError, ValueError, LookupError,
            OSError)


#: The project's packages: an exception type of one of them with a stable ``code`` is a refusal.
PROJECT_PACKAGES = ("calibration", "config", "storage", "fleet", "pipelines", "services", "reports", "vehicle")


def is_coded_refusal(error: BaseException) -> bool:
    """True for an exception of one of the project's own types that carries a stable ``code``
    (a text: ``unknown_vehicle``, ``log_empty``…) — raised on purpose, whatever its base class."""
    return (type(error).__module__.split(".")[0] in PROJECT_PACKAGES
            and isinstance(getattr(error, "code", None), str))


def is_expected(error: BaseException) -> bool:
    """True for a refusal raised on purpose; False for a bug (a KeyError or IndexError is a
    LookupError, but no layer raises one to tell the user something)."""
    if is_coded_refusal(error):
        return True
    if isinstance(error, (KeyError, IndexError)):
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
    message = redact_urls(one_line(error))  # a URL's password never reaches a terminal (issue 25 item 6)
    if not expected:
        message = f"{type(error).__name__}: {message} (a bug: please report it with the traceback above)"
    sys.stderr.write(f"magcal: error: {message}\n")
    sys.stderr.flush()
    return EXIT_USAGE


__all__ = ["EXIT_OK", "EXIT_REJECTED", "EXIT_USAGE", "EXIT_INTERRUPTED", "LOG_LEVEL_ENV", "CliError", "NoStoreError",
           "PreconditionError", "verbose_from_env", "expected_errors", "is_coded_refusal", "is_expected",
           "one_line", "error_exit"]
