"""The IGRF field of a point set is computed once per process (calibration/reference.py): the
cached answer is ppigrf's own, a caller cannot change it, and other points or dates are other
entries."""

from __future__ import annotations

import datetime as dt

import numpy as np
import ppigrf

from calibration.reference import _igrf_ned_nT_at, igrf_ned_nT

LAT = np.array([59.90, 59.91, 59.93])
LON = np.array([10.70, 10.72, 10.75])
WHEN = dt.datetime(2021, 6, 1, 12)  # naive UTC, as ppigrf takes it


def test_the_cached_field_is_ppigrfs_and_stays_unchanged_by_callers():
    _igrf_ned_nT_at.cache_clear()
    east, north, up = ppigrf.igrf(LON, LAT, np.zeros(3), WHEN)
    first = igrf_ned_nT(LAT, LON, WHEN)
    np.testing.assert_array_equal(first[0], np.ravel(north))
    np.testing.assert_array_equal(first[1], np.ravel(east))
    np.testing.assert_array_equal(first[2], -np.ravel(up))
    first[0][:] = 0.0  # a caller scribbling on its answer
    second = igrf_ned_nT(list(LAT), list(LON), WHEN)
    np.testing.assert_array_equal(second[0], np.ravel(north))
    info = _igrf_ned_nT_at.cache_info()
    assert (info.hits, info.misses) == (1, 1)


def test_other_points_dates_and_heights_are_computed_anew():
    _igrf_ned_nT_at.cache_clear()
    base = igrf_ned_nT(LAT, LON, WHEN)
    moved = igrf_ned_nT(LAT + 1.0, LON, WHEN)
    later = igrf_ned_nT(LAT, LON, WHEN - dt.timedelta(days=3650))
    deeper = igrf_ned_nT(LAT, LON, WHEN, height_m=-5000.0)
    assert _igrf_ned_nT_at.cache_info().misses == 4
    for other in (moved, later, deeper):
        assert np.max(np.abs(other[2] - base[2])) > 1.0  # nT: each is a different field
