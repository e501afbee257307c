"""Real components the tests need from the machine: skipped on a workstation, a failure in CI.

Some tests drive a real program that is not a Python package — Chromium, PostgreSQL's server
binaries, a C compiler, the schemathesis command. scripts/test.sh installs them when run as root;
on a developer's machine without them those tests skip with a message saying what to install.
In CI (``CI=true``, as .ci/run sets it) a missing component is a failure, never a skip: a CI run
that silently skipped the browser, the database or the compiler would be green without having
tested them.

    from tests.real_components import require_component
    cc = require_component("a C compiler", shutil.which("cc"), "apt-get install gcc")
"""

from __future__ import annotations

import os

import pytest

#: Values of ``CI`` that mean "this is a CI run" (GitHub Actions, GitLab and .ci/run set "true").
_CI_TRUE = {"1", "true", "yes", "on"}


def running_in_ci() -> bool:
    """True when the environment variable ``CI`` says this is a CI run (``true``, ``1``, ``yes``, ``on``)."""
    return os.environ.get("CI", "").strip().lower() in _CI_TRUE


def missing_component_message(what: str, how_to_install: str) -> str:
    """The one-line message for a missing component: what is missing and how to get it."""
    return f"{what} is not installed: {how_to_install}"


def require_component(what: str, found, how_to_install: str):
    """Return ``found`` when the component is there; otherwise skip — or fail under ``CI=true``.

    Parameters
    ----------
    what : what the test needs, for the message ("Chromium", "PostgreSQL's initdb").
    found : the component (a path, a command list …); ``None``, ``""`` or ``False`` mean missing.
    how_to_install : what to do about it ("apt-get install chromium (scripts/test.sh does so as root)").
    """
    if found:
        return found
    message = missing_component_message(what, how_to_install)
    if running_in_ci():
        pytest.fail(f"CI=true: {message}; in CI a missing real component fails the run instead of skipping",
                    pytrace=False)
    pytest.skip(message)
