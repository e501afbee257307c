"""Figure plumbing shared by the reports: decimation, rendering to PNG, time axes, style.

What is plotted is reduced before matplotlib sees it, so a 3.6 M-sample run costs what a
5000-point one does:

- time series of magnitudes and components (|H|, Hh, Hz, errors): **min/max envelope**
  decimation (:func:`decimate_minmax`) — per bucket the smallest and the largest sample, in
  time order, plus the first and last samples. A spike, a step between legs or a dropout
  survives; a stride would hide them.
- angles (headings) and point clouds: **stride** decimation (:func:`stride_indices`, evenly
  spaced indices including both ends). A bucket straddling north would give a min/max
  envelope a false 0-360° bar, and a cloud needs coverage, not extremes.

Every figure is closed after rendering (:func:`figure_png`), so a long-running server does
not accumulate them.
"""

from __future__ import annotations

import functools
import io
import math

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

#: At most this many points per plotted line (min/max: 2 per bucket, plus both ends).
MAX_LINE_POINTS = 5000
#: At most this many points per scatter cloud.
MAX_SCATTER_POINTS = 5000
#: Rendering resolution [dots per inch]; an 11-inch-wide figure is 1210 px.
DPI = 110

COLORS = {
    "raw": "#8c8c8c",
    "before": "#e08214",   # sphere fit only / before the swing fit
    "after": "#2166ac",    # final coefficients
    "reference": "#111111",
    "gps": "#1b9e3a",
    "outbound": "#d9ecff",
    "return": "#ffe3cc",
    "fail": "#c62828",
    "pass": "#2e7d32",
    "published": "#2e7d32",
    "rejected": "#c62828",
    "superseded": "#7f7f7f",
    "rolled_back": "#ef6c00",
}

_RC = {
    "font.size": 9.5,
    "axes.titlesize": 10.5,
    "axes.labelsize": 9.5,
    "legend.fontsize": 8.5,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "figure.dpi": DPI,
    "savefig.dpi": DPI,
    "path.simplify": True,
    # A fixed title position: automatic placement measures every axis' tick labels (slow).
    "axes.titley": 1.0,
    "axes.titlepad": 5.0,
    "agg.path.chunksize": 20000,
}


def stride_indices(n: int, max_points: int = MAX_SCATTER_POINTS) -> np.ndarray:
    """At most ``max_points`` evenly spaced indices into ``n`` samples, first and last included."""
    n = int(n)
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    if n <= max_points:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, max(2, int(max_points))).round().astype(np.int64))


def decimate_minmax(x, y, max_points: int = MAX_LINE_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Min/max envelope decimation of a time series to at most ``max_points`` points.

    The samples are cut into ``(max_points − 2) // 2`` buckets of equal count; each bucket
    keeps its smallest and largest ``y`` in their time order, and the first and last samples
    are always kept. NaN samples are ignored within a bucket; an all-NaN bucket gives NaN (a
    gap in the line, as in the data).

    x, y : (n,) arrays — abscissa (time) and values, any unit.
    Returns (x, y) of at most ``max_points`` samples, in the original order.
    """
    x = np.asarray(x)
    y = np.asarray(y, dtype=float)
    n = y.shape[0]
    if n <= max_points:
        return x, y
    buckets = max(1, (int(max_points) - 2) // 2)
    size = math.ceil(n / buckets)
    full = n // size  # whole buckets; the remainder (if any) is one more, shorter bucket
    head = y[:full * size].reshape(full, size)
    if np.isnan(head).any():  # NaN would win argmin/argmax: ignore it within a bucket
        lo_src = np.where(np.isnan(head), np.inf, head)
        hi_src = np.where(np.isnan(head), -np.inf, head)
    else:
        lo_src = hi_src = head
    base = np.arange(full) * size
    parts = [np.array([0, n - 1]), base + np.argmin(lo_src, axis=1), base + np.argmax(hi_src, axis=1)]
    if full * size < n:
        tail = y[full * size:]
        if np.isfinite(tail).any():
            parts.append(full * size + np.array([np.nanargmin(tail), np.nanargmax(tail)]))
    idx = np.unique(np.concatenate(parts))
    return x[idx], y[idx]


def time_axis(time_s, t0_s: float | None = None) -> tuple[np.ndarray, str, float]:
    """Time since ``t0_s`` (default the first sample) in a readable unit.

    Returns (values, unit label, t0 [s since the epoch]): seconds up to 20 min, minutes up
    to 3 h, hours beyond.
    """
    t = np.asarray(time_s, dtype=float)
    if t0_s is None:
        t0_s = float(t[0]) if t.size else 0.0
    span = float(t[-1] - t0_s) if t.size else 0.0
    if span > 3 * 3600:
        return (t - t0_s) / 3600.0, "h", t0_s
    if span > 1200:
        return (t - t0_s) / 60.0, "min", t0_s
    return t - t0_s, "s", t0_s


def time_scale(unit: str) -> float:
    """Seconds per unit of :func:`time_axis` ("s", "min" or "h")."""
    return {"s": 1.0, "min": 60.0, "h": 3600.0}[unit]


def new_figure(nrows: int = 1, ncols: int = 1, *, width_in: float = 11.0, height_in: float = 4.0,
               left: float = 0.8, right: float = 0.25, top: float = 0.42, bottom: float = 0.55,
               hgap: float = 0.7, wgap: float = 0.8, sharex=False, sharey=False, height_ratios=None,
               width_ratios=None):
    """A figure with the reports' style and fixed margins and gaps [in].

    A :class:`matplotlib.figure.Figure` on an Agg canvas, not a pyplot figure: nothing is
    registered globally, so nothing leaks in a long-running server. Fixed margins instead of
    constrained layout: the layout pass costs as much as the drawing itself.
    Call it, and draw, inside :func:`style` (the rc settings are read when artists are made).
    """

    fig = Figure(figsize=(width_in, height_in), dpi=DPI)
    FigureCanvasAgg(fig)
    axes_h = max(0.3, (height_in - top - bottom - (nrows - 1) * hgap) / nrows)
    axes_w = max(0.3, (width_in - left - right - (ncols - 1) * wgap) / ncols)
    gs = fig.add_gridspec(nrows, ncols, left=left / width_in, right=1 - right / width_in, bottom=bottom / height_in,
                          top=1 - top / height_in, hspace=hgap / axes_h, wspace=wgap / axes_w,
                          height_ratios=height_ratios, width_ratios=width_ratios)
    axes = gs.subplots(sharex=sharex, sharey=sharey, squeeze=False)
    return fig, axes


def style(fn):
    """Run a drawing function under the reports' rc settings (without touching the global ones)."""

    @functools.wraps(fn)
    def wrapped(*a, **kw):
        with plt.rc_context(_RC):
            return fn(*a, **kw)
    return wrapped


def figure_png(fig) -> bytes:
    """Render a figure to PNG bytes and release it (also a pyplot figure, even when rendering fails)."""
    try:
        _limit_ticks(fig)
        buf = io.BytesIO()
        with plt.rc_context(_RC):
            fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
        return buf.getvalue()
    finally:
        plt.close(fig)
        fig.clf()


def _limit_ticks(fig, nbins: int = 6) -> None:
    """At most ``nbins`` intervals on every plain numeric axis: ticks are the costliest artists
    to draw, and a printed figure reads better with fewer of them."""
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            loc = axis.get_major_locator()
            if type(loc) is not MaxNLocator and loc.__class__.__name__ == "AutoLocator":
                loc.set_params(nbins=nbins)


@style
def message_figure(title: str, message: str, *, width_in: float = 11.0, height_in: float = 1.6) -> bytes:
    """A small PNG that says why a figure could not be drawn (keeps the report's layout)."""
    fig, axes = new_figure(width_in=width_in, height_in=height_in)
    ax = axes[0, 0]
    ax.axis("off")
    ax.set_title(title)
    ax.text(0.5, 0.5, message, ha="center", va="center", wrap=True, fontsize=9, color="#555555",
            transform=ax.transAxes)
    return figure_png(fig)


def shade_segments(ax, segments, scale_s: float, t0_s: float) -> None:
    """Shade the legs' steady parts: ``segments`` of (leg, t_start_s, t_end_s)."""
    labelled = set()
    for seg in segments or ():
        try:
            leg, a, b = seg[0], float(seg[1]), float(seg[2])
        except (TypeError, ValueError, IndexError):
            continue
        color = COLORS["return"] if str(leg).startswith("ret") else COLORS["outbound"]
        label = None if leg in labelled else f"{leg} leg (steady part)"
        labelled.add(leg)
        ax.axvspan((a - t0_s) / scale_s, (b - t0_s) / scale_s, color=color, alpha=0.8, lw=0, zorder=0, label=label)


#: Right margin [in] that leaves room for :func:`legend_outside`.
LEGEND_MARGIN_IN = 2.9


def legend_outside(ax, **kw):
    """A legend to the right of the axes, off the data (use with ``right=LEGEND_MARGIN_IN``);
    none when nothing drawn has a label (e.g. a vehicle whose only version was refused), which
    matplotlib would otherwise answer with a "No artists with labels" warning."""
    if not ax.get_legend_handles_labels()[0]:
        return None
    kw.setdefault("fontsize", 8)
    kw.setdefault("markerscale", 5)
    return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False, **kw)


def fewer_ticks(ax, n: int = 5) -> None:
    """At most ``n`` major ticks per axis (point clouds with wide tick labels)."""
    ax.xaxis.set_major_locator(MaxNLocator(n))
    ax.yaxis.set_major_locator(MaxNLocator(n))
