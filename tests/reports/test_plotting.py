"""Figure data: decimation keeps what an engineer looks for, and bounds what matplotlib gets."""

import numpy as np
import pytest

from reports import plotting as P


def test_minmax_keeps_extremes_endpoints_and_order():
    rng = np.random.default_rng(0)
    n = 1_000_003
    t = np.arange(n) * 0.01
    y = rng.normal(0, 1, n)
    y[123_457] = 50.0  # a spike
    y[876_543] = -40.0  # a dropout
    xd, yd = P.decimate_minmax(t, y, 5000)
    assert len(xd) == len(yd) <= 5000
    assert xd[0] == t[0] and xd[-1] == t[-1] and yd[0] == y[0] and yd[-1] == y[-1]
    assert yd.max() == 50.0 and yd.min() == -40.0
    assert np.all(np.diff(xd) > 0)
    # Every kept point is a real sample at its own time.
    idx = np.round(xd / 0.01).astype(int)
    np.testing.assert_array_equal(y[idx], yd)


def test_minmax_keeps_each_buckets_extremes():
    y = np.sin(np.linspace(0, 200 * np.pi, 200_000))
    t = np.arange(y.size, dtype=float)
    xd, yd = P.decimate_minmax(t, y, 1002)
    # 500 buckets of 400 samples: each bucket's max and min survive.
    buckets = y[:200_000].reshape(500, 400)
    kept = set(xd.astype(int))
    for k in (0, 137, 499):
        assert k * 400 + int(np.argmax(buckets[k])) in kept
        assert k * 400 + int(np.argmin(buckets[k])) in kept


def test_minmax_ignores_nan_within_a_bucket_and_short_series_pass_through():
    y = np.arange(100_000, dtype=float)
    y[10:20] = np.nan
    xd, yd = P.decimate_minmax(np.arange(y.size), y, 500)
    assert np.isfinite(yd).all() and yd.max() == 99_999
    t = np.arange(10.0)
    xd, yd = P.decimate_minmax(t, t * 2, 5000)
    np.testing.assert_array_equal(yd, t * 2)


@pytest.mark.parametrize("n", [0, 1, 2, 4999, 5000, 5001, 3_600_000])
def test_stride_bounded_with_both_ends(n):
    idx = P.stride_indices(n, 5000)
    # Every sample up to the bound; beyond it exactly the bound, evenly spaced (the spacing
    # (n − 1)/4999 rounded down or up), so nothing is thinned more than it has to be.
    assert len(idx) == min(n, 5000)
    if n:
        assert idx[0] == 0 and idx[-1] == n - 1
        assert np.all(np.diff(idx) > 0)
    if n > 5000:
        spacing = (n - 1) / 4999
        assert np.floor(spacing) <= np.diff(idx).min() and np.diff(idx).max() <= np.ceil(spacing)


def test_time_axis_units():
    assert P.time_axis(np.array([0.0, 600.0]))[1] == "s"
    assert P.time_axis(np.array([0.0, 7200.0]))[1] == "min"
    vals, unit, t0 = P.time_axis(np.array([100.0, 100 + 36000.0]))
    assert unit == "h" and t0 == 100.0 and vals[-1] == pytest.approx(10.0)


def test_figures_are_released():
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    png = P.message_figure("title", "message")
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    assert plt.get_fignums() == before
