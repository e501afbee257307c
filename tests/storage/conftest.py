"""Fixtures for the storage tests: an empty store in tmp_path (helpers: storage_helpers.py)."""

from __future__ import annotations

import os

import pytest

from storage_helpers import REPO, Store, assert_nothing_stored, trial_columns, write_csv, write_lines  # noqa: F401


@pytest.fixture
def store(tmp_path) -> Store:
    return Store.open(tmp_path / "home")


@pytest.fixture
def subprocess_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("MAGCAL_TEST_HOOK", None)
    return env


