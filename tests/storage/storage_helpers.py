"""Helpers shared by the storage tests: small generated trial logs and checks.

A module of its own (not conftest.py) so that importing it by name is unambiguous when the
whole suite runs: several test folders have a conftest.py.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from storage.store import Store  # noqa: E402


def trial_columns(n: int = 200, *, seed: int = 0, t0: float = 1_622_541_600.0) -> dict:
    """docs/trial-log.md columns of a small synthetic trial (time as float epoch seconds)."""
    rng = np.random.default_rng(seed)
    course = np.where(np.arange(n) % 3 == 0, np.nan, rng.uniform(0, 360, n))
    return {
        "time": t0 + np.arange(n) * 0.1,
        # |H| ≈ 490 (mG: the earth's field at the site is ~475 mG, issue 24's units check)
        "mag_x": rng.normal(-373, 20, n),
        "mag_y": rng.normal(277, 20, n),
        "mag_z": rng.normal(-181, 20, n),
        "roll_deg": rng.uniform(-55, 55, n),
        "pitch_deg": rng.uniform(-10, 10, n),
        "lat_deg": 36.57 + rng.normal(0, 1e-3, n),
        "lon_deg": 49.74 + rng.normal(0, 1e-3, n),
        "gps_course_deg": course,
    }


def write_csv(path: Path, columns: dict) -> Path:
    pcsv.write_csv(pa.table(columns), path)
    return path


def write_lines(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def assert_nothing_stored(store: Store) -> None:
    """No trial in the catalog, no trial folder, no staging leftovers."""
    assert store.trials.list()[1] == 0
    assert list((store.home / "trials").rglob("*.parquet")) == []
    assert list((store.home / "tmp").iterdir()) == []


def document(bias=(-1865.0, 1385.0, -5171.0), scale=(0.19947, 0.09181, 0.26142), **extra) -> dict:
    return {"model": "axis-aligned", "bias": list(bias), "scale": list(scale),
            "swing_rad": {"A": 0.14, "B": 0.0, "C": 0.0, "D": 0.0, "E": 0.0}, **extra}
