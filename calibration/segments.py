"""Where in a whole log the trials are: spin test, out-and-back run, survey legs (issue 24, item 6).

Real logs hold the spin test, the run and the survey in one file. :func:`find_segments` proposes
the windows from the log's heading (the AHRS ``yaw_deg``, else the GPS course), its attitude
and its track, so each can be ingested as its own trial (``magcal segments FILE``,
``magcal ingest FILE --segments``).

Method
------
The samples are averaged into bins of :data:`BIN_S` (the heading as a mean unit vector). On the
bins:

- yaw rate: the unwrapped heading's centred difference over :data:`RATE_WINDOW_S` [deg s⁻¹];
- attitude activity: the span (max − min) of roll and of pitch over a centred
  :data:`ACTIVITY_WINDOW_S` window [deg].

A *straight leg* is a run of bins whose |yaw rate| stays below :data:`STRAIGHT_RATE_DEG_S` and
whose attitude span stays below :data:`HANDLED_SPAN_DEG` (nobody is rolling the vehicle), lasting
at least :data:`MIN_LEG_S`; runs on the same heading (within :data:`SAME_HEADING_DEG`) separated
by less than :data:`MERGE_GAP_S` are one leg.

A *spin test* (kind ``calibration``) is a run of bins that are not straight and where the
attitude span reaches :data:`HANDLED_SPAN_DEG` or the yaw rate :data:`TURNING_RATE_DEG_S`
(merged across gaps shorter than :data:`SPIN_MERGE_GAP_S`), lasting at least
:data:`MIN_SPIN_S`, whose heading visits at least :data:`MIN_YAW_COVERAGE_DEG` of the circle
(in 10° sectors) and whose vehicle is handled (roll or pitch span ≥ :data:`MIN_SPIN_ATTITUDE_SPAN_DEG`)
or stays within :data:`MAX_SPIN_DISPLACEMENT_M` of where it started (a level spin at the pier).

An *out-and-back run* is two consecutive straight legs on reciprocal headings (180° within
:data:`RECIPROCAL_TOLERANCE_DEG`), each at least :data:`MIN_OAB_LEG_S`, their durations within a
factor :data:`MAX_OAB_LEG_RATIO`, the turn between them shorter than :data:`MAX_TURN_S`; of
several such pairs the one with the longest shorter leg. Its window reaches back over the surface
swing that leads into it (docs/method.md §7): the short straight runs (each at most
:data:`MAX_SWING_RUN_S`) just before the outbound leg, turns shorter than :data:`MAX_TURN_S`
between them, when they hold at least :data:`MIN_SURVEY_HEADINGS` headings.

*Survey legs* (kind ``validation``) are a group of at least :data:`MIN_SURVEY_LEGS` consecutive
straight legs outside the windows above, each turn between them shorter than :data:`MAX_TURN_S`,
on at least :data:`MIN_SURVEY_HEADINGS` headings :data:`SAME_HEADING_DEG` apart. A lone leg
(a transit) is listed among the legs but proposed as no trial.

Window edges are sample times of the log. Thresholds are module constants, documented here,
checked by tests/calibration/test_segments.py against the simulated whole mission
(:mod:`calibration.mission`), whose edges are found within 30 s.

May import: numpy, calibration.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from calibration.reference import EARTH_RADIUS_M

#: Bin width the samples are averaged over [s].
BIN_S = 1.0
#: Span of the centred difference giving the yaw rate [s].
RATE_WINDOW_S = 10.0
#: Span of the centred window of the attitude activity [s].
ACTIVITY_WINDOW_S = 30.0
#: Below this |yaw rate| the heading is steady [deg s⁻¹] (a 3° s⁻¹ turn is far above; AHRS noise
#: of 0.5° per sample averages to < 0.05° s⁻¹ over RATE_WINDOW_S).
STRAIGHT_RATE_DEG_S = 0.5
#: Roll or pitch spanning this within ACTIVITY_WINDOW_S means the vehicle is being handled [deg]
#: (sea-state roll under way spans a few degrees).
HANDLED_SPAN_DEG = 15.0
#: Above this |yaw rate| the vehicle is turning [deg s⁻¹].
TURNING_RATE_DEG_S = 1.0
#: Shortest straight leg [s] (a 60 s swing run loses up to RATE_WINDOW_S/2 at each end to the rate window).
MIN_LEG_S = 45.0
#: Straight runs closer than this on the same heading are one leg [s].
MERGE_GAP_S = 20.0
#: Two headings closer than this are the same heading [deg].
SAME_HEADING_DEG = 20.0
#: Shortest spin test [s].
MIN_SPIN_S = 120.0
#: Active runs closer than this are one spin test [s].
SPIN_MERGE_GAP_S = 30.0
#: The heading must visit this much of the circle in a spin test [deg].
MIN_YAW_COVERAGE_DEG = 300.0
#: Roll or pitch span over the whole spin test that makes it a handled (tumbled) spin [deg].
MIN_SPIN_ATTITUDE_SPAN_DEG = 20.0
#: A level spin stays within this of where it started [m].
MAX_SPIN_DISPLACEMENT_M = 100.0
#: Reciprocal headings are 180° apart within this [deg].
RECIPROCAL_TOLERANCE_DEG = 15.0
#: Shortest out-and-back leg [s].
MIN_OAB_LEG_S = 300.0
#: Largest ratio between the two out-and-back legs' durations [-].
MAX_OAB_LEG_RATIO = 2.0
#: Longest straight run of a surface swing before the outbound leg [s] (the simulator's are 60-120 s;
#: a transit or a survey leg is longer).
MAX_SWING_RUN_S = 180.0
#: Longest turn between two legs of one run or survey [s].
MAX_TURN_S = 300.0
#: Fewest legs and headings of a survey.
MIN_SURVEY_LEGS = 3
MIN_SURVEY_HEADINGS = 3
#: Sector width of the yaw coverage [deg].
COVERAGE_SECTOR_DEG = 10.0


@dataclass(frozen=True)
class Leg:
    """A straight steady run: its edges [s since the epoch] and mean heading [deg, in [0, 360)]."""

    start_s: float
    end_s: float
    heading_deg: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


@dataclass(frozen=True)
class Segment:
    """A proposed trial window.

    kind : ``calibration`` (spin test), ``out_and_back`` or ``validation`` (survey legs)
    start_s, end_s : its first and last sample [s since the epoch]
    yaw_coverage_deg : the part of the circle the heading visits [deg]
    roll_span_deg, pitch_span_deg : attitude span (max − min) [deg]
    headings_deg : the legs' headings, in order (empty for a spin test) [deg]
    why : the evidence, in words
    """

    kind: str
    start_s: float
    end_s: float
    yaw_coverage_deg: float
    roll_span_deg: float
    pitch_span_deg: float
    headings_deg: tuple[float, ...]
    why: str

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


@dataclass(frozen=True)
class Segmentation:
    """What :func:`find_segments` found: the proposed windows in time order, and every straight leg."""

    segments: tuple[Segment, ...]
    legs: tuple[Leg, ...]
    heading_source: str  # "yaw_deg", "gps_course_deg" or "none"


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) bin index of each run of True."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def _centred_span(x: np.ndarray, half: int) -> np.ndarray:
    """max − min of ``x`` over bins [i − half, i + half], NaN ignored (NaN where all are)."""
    n = x.shape[0]
    padded = np.concatenate([np.full(half, np.nan), x, np.full(half, np.nan)])
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)[:n]
    finite = np.isfinite(windows).any(axis=1)
    out = np.full(n, np.nan)
    out[finite] = np.nanmax(windows[finite], axis=1) - np.nanmin(windows[finite], axis=1)
    return out


def _angle_diff_deg(a, b):
    """a − b wrapped to [−180, 180) [deg]."""
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


def yaw_coverage_deg(heading_deg) -> float:
    """The part of the circle a heading visits, in :data:`COVERAGE_SECTOR_DEG` sectors [deg]."""
    h = np.asarray(heading_deg, dtype=float)
    h = h[np.isfinite(h)]
    if h.size == 0:
        return 0.0
    sectors = np.unique(np.floor(np.mod(h, 360.0) / COVERAGE_SECTOR_DEG).astype(int))
    return float(sectors.size * COVERAGE_SECTOR_DEG)


class _Bins:
    """The log averaged into bins of :data:`BIN_S`: heading, roll, pitch, position, sample edges."""

    def __init__(self, time_s, heading_deg, roll_deg, pitch_deg, lat_deg, lon_deg):
        t = np.asarray(time_s, dtype=float)
        self.time_s = t
        index = np.floor((t - t[0]) / BIN_S).astype(np.int64)
        n = int(index[-1]) + 1
        self.n = n

        def mean(values):
            v = np.asarray(values, dtype=float)
            ok = np.isfinite(v)
            count = np.bincount(index[ok], minlength=n)
            total = np.bincount(index[ok], weights=v[ok], minlength=n)
            with np.errstate(invalid="ignore", divide="ignore"):
                return np.where(count > 0, total / np.maximum(count, 1), np.nan)

        h = np.radians(np.asarray(heading_deg, dtype=float))
        c, s = mean(np.cos(h)), mean(np.sin(h))
        self.heading_deg = np.mod(np.degrees(np.arctan2(s, c)), 360.0)
        self.roll_deg, self.pitch_deg = mean(roll_deg), mean(pitch_deg)
        self.lat_deg, self.lon_deg = mean(lat_deg), mean(lon_deg)
        # First and last sample of each bin (bins without samples borrow their neighbours').
        self.first = np.searchsorted(index, np.arange(n), side="left").clip(0, t.size - 1)
        self.last = (np.searchsorted(index, np.arange(n), side="right") - 1).clip(0, t.size - 1)

    def start_s(self, b: int) -> float:
        return float(self.time_s[self.first[b]])

    def end_s(self, b: int) -> float:
        return float(self.time_s[self.last[b]])

    def yaw_rate_deg_s(self) -> np.ndarray:
        h = self.heading_deg
        ok = np.isfinite(h)
        rate = np.full(self.n, np.nan)
        if ok.sum() < 2:
            return rate
        bins = np.flatnonzero(ok)
        unwrapped = np.interp(np.arange(self.n), bins, np.degrees(np.unwrap(np.radians(h[ok]))))
        unwrapped[~ok] = np.nan
        half = max(1, int(round(0.5 * RATE_WINDOW_S / BIN_S)))
        rate[half:-half] = (unwrapped[2 * half:] - unwrapped[:-2 * half]) / (2 * half * BIN_S)
        return rate

    def displacement_m(self, a: int, b: int) -> float | None:
        """Largest distance from the position at bin ``a`` within bins a..b [m]; None without positions."""
        lat, lon = self.lat_deg[a:b + 1], self.lon_deg[a:b + 1]
        ok = np.isfinite(lat) & np.isfinite(lon)
        if not ok.any():
            return None
        lat, lon = lat[ok], lon[ok]
        north = np.radians(lat - lat[0]) * EARTH_RADIUS_M
        east = np.radians(lon - lon[0]) * EARTH_RADIUS_M * np.cos(np.radians(lat[0]))
        return float(np.max(np.hypot(north, east)))


def _circular_mean_deg(h: np.ndarray) -> float:
    h = np.radians(h[np.isfinite(h)])
    return float(np.mod(np.degrees(np.arctan2(np.sin(h).mean(), np.cos(h).mean())), 360.0))


def _straight_legs(bins: _Bins, straight: np.ndarray) -> list[tuple[int, int, float]]:
    """(first bin, last bin, heading) of each straight leg, short same-heading gaps merged."""
    merged: list[list] = []
    gap_bins = MERGE_GAP_S / BIN_S
    for a, b in _runs(straight):
        heading = _circular_mean_deg(bins.heading_deg[a:b + 1])
        if merged and a - merged[-1][1] - 1 < gap_bins and \
                abs(_angle_diff_deg(heading, merged[-1][2])) < SAME_HEADING_DEG:
            merged[-1][1] = b
            merged[-1][2] = _circular_mean_deg(bins.heading_deg[merged[-1][0]:b + 1])
        else:
            merged.append([a, b, heading])
    return [(a, b, h) for a, b, h in merged if (b - a + 1) * BIN_S >= MIN_LEG_S]


def _spin_tests(bins: _Bins, active: np.ndarray, roll_span, pitch_span) -> list[tuple[int, int, Segment]]:
    blocks: list[list[int]] = []
    for a, b in _runs(active):
        if blocks and (a - blocks[-1][1] - 1) * BIN_S < SPIN_MERGE_GAP_S:
            blocks[-1][1] = b
        else:
            blocks.append([a, b])
    found = []
    for a, b in blocks:
        if (b - a + 1) * BIN_S < MIN_SPIN_S:
            continue
        coverage = yaw_coverage_deg(bins.heading_deg[a:b + 1])
        roll, pitch = bins.roll_deg[a:b + 1], bins.pitch_deg[a:b + 1]
        r_span = float(np.nanmax(roll) - np.nanmin(roll)) if np.isfinite(roll).any() else 0.0
        p_span = float(np.nanmax(pitch) - np.nanmin(pitch)) if np.isfinite(pitch).any() else 0.0
        moved = bins.displacement_m(a, b)
        handled = max(r_span, p_span) >= MIN_SPIN_ATTITUDE_SPAN_DEG
        at_rest = moved is not None and moved <= MAX_SPIN_DISPLACEMENT_M
        if coverage < MIN_YAW_COVERAGE_DEG or not (handled or at_rest):
            continue
        why = (f"heading covers {coverage:.0f}°, roll spans {r_span:.0f}°, pitch {p_span:.0f}°"
               + ("" if moved is None else f", moved {moved:.0f} m"))
        found.append((a, b, Segment("calibration", bins.start_s(a), bins.end_s(b), coverage, r_span, p_span, (), why)))
    return found


def _spans(bins: _Bins, a: int, b: int) -> tuple[float, float, float]:
    roll, pitch = bins.roll_deg[a:b + 1], bins.pitch_deg[a:b + 1]
    r = float(np.nanmax(roll) - np.nanmin(roll)) if np.isfinite(roll).any() else 0.0
    p = float(np.nanmax(pitch) - np.nanmin(pitch)) if np.isfinite(pitch).any() else 0.0
    return yaw_coverage_deg(bins.heading_deg[a:b + 1]), r, p


def _swing_before(bins: _Bins, legs, first: int, taken: np.ndarray) -> int | None:
    """The first bin of the surface swing leading into leg ``first`` (module docstring), or None."""
    start, headings = None, []
    k = first
    while k > 0:
        a, b, h = legs[k - 1]
        if (b - a + 1) * BIN_S > MAX_SWING_RUN_S or (legs[k][0] - b - 1) * BIN_S > MAX_TURN_S or taken[a:b + 1].any():
            break
        start = a
        if all(abs(_angle_diff_deg(h, d)) >= SAME_HEADING_DEG for d in headings):
            headings.append(h)
        k -= 1
    return start if len(headings) >= MIN_SURVEY_HEADINGS else None


def _out_and_back(bins: _Bins, legs, taken: np.ndarray) -> tuple[int, int, Segment] | None:
    best = None
    for i, ((a1, b1, h1), (a2, b2, h2)) in enumerate(zip(legs, legs[1:])):
        d1, d2 = (b1 - a1 + 1) * BIN_S, (b2 - a2 + 1) * BIN_S
        if taken[a1:b2 + 1].any() or min(d1, d2) < MIN_OAB_LEG_S or max(d1, d2) > MAX_OAB_LEG_RATIO * min(d1, d2):
            continue
        if (a2 - b1 - 1) * BIN_S > MAX_TURN_S or abs(abs(_angle_diff_deg(h2, h1)) - 180.0) > RECIPROCAL_TOLERANCE_DEG:
            continue
        if best is None or min(d1, d2) > best[0]:
            swing = _swing_before(bins, legs, i, taken)
            start = a1 if swing is None else swing
            coverage, r, p = _spans(bins, start, b2)
            why = (f"legs of {d1:.0f} s on {h1:.0f}° and {d2:.0f} s on {h2:.0f}° "
                   f"({abs(_angle_diff_deg(h2, h1)):.0f}° apart), turn {(a2 - b1 - 1) * BIN_S:.0f} s"
                   + ("" if swing is None else f", after a swing of {(a1 - swing) * BIN_S:.0f} s"))
            best = (min(d1, d2), (start, b2, Segment("out_and_back", bins.start_s(start), bins.end_s(b2), coverage,
                                                     r, p, (round(h1, 1), round(h2, 1)), why)))
    return None if best is None else best[1]


def _surveys(bins: _Bins, legs, taken: np.ndarray) -> list[tuple[int, int, Segment]]:
    groups: list[list] = []
    for leg in legs:
        a, b, _ = leg
        if taken[a:b + 1].any():
            groups.append([])  # a claimed window breaks a group
            continue
        if groups and groups[-1] and (a - groups[-1][-1][1] - 1) * BIN_S <= MAX_TURN_S and \
                not taken[groups[-1][-1][1]:a].any():
            groups[-1].append(leg)
        else:
            groups.append([leg])
    found = []
    for group in groups:
        if len(group) < MIN_SURVEY_LEGS:
            continue
        distinct: list[float] = []
        for _, _, h in group:
            if all(abs(_angle_diff_deg(h, d)) >= SAME_HEADING_DEG for d in distinct):
                distinct.append(h)
        if len(distinct) < MIN_SURVEY_HEADINGS:
            continue
        a, b = group[0][0], group[-1][1]
        coverage, r, p = _spans(bins, a, b)
        why = f"{len(group)} straight legs on {len(distinct)} headings"
        found.append((a, b, Segment("validation", bins.start_s(a), bins.end_s(b), coverage, r, p,
                                    tuple(round(h, 1) for _, _, h in group), why)))
    return found


def find_segments(trial) -> Segmentation:
    """The trial windows of a whole log (module docstring): spin tests, the out-and-back run,
    survey legs.

    Parameters
    ----------
    trial : calibration.trial.TrialData — the whole log; its ``yaw_deg`` (else
        ``gps_course_deg``) [deg], ``roll_deg``, ``pitch_deg`` [deg], ``lat_deg``/``lon_deg`` [deg]
        and ``time_s`` [s] are used

    Returns
    -------
    Segmentation — proposed windows in time order, every straight leg, the heading used.
    """
    if trial.n_samples < 2:
        return Segmentation((), (), "none")
    yaw_ok = np.isfinite(trial.yaw_deg).mean()
    course_ok = np.isfinite(trial.gps_course_deg).mean()
    if yaw_ok == 0 and course_ok == 0:
        return Segmentation((), (), "none")
    source = "yaw_deg" if yaw_ok >= course_ok else "gps_course_deg"
    heading = trial.yaw_deg if source == "yaw_deg" else trial.gps_course_deg
    bins = _Bins(trial.time_s, heading, trial.roll_deg, trial.pitch_deg, trial.lat_deg, trial.lon_deg)
    rate = np.abs(bins.yaw_rate_deg_s())
    half = max(1, int(round(0.5 * ACTIVITY_WINDOW_S / BIN_S)))
    roll_span = _centred_span(bins.roll_deg, half)
    pitch_span = _centred_span(bins.pitch_deg, half)
    attitude_span = np.fmax(roll_span, pitch_span)
    handled = attitude_span >= HANDLED_SPAN_DEG  # NaN compares False
    straight = (rate < STRAIGHT_RATE_DEG_S) & ~handled
    active = ~straight & (handled | (rate >= TURNING_RATE_DEG_S))
    legs = _straight_legs(bins, straight)
    found = []
    taken = np.zeros(bins.n, dtype=bool)
    for a, b, segment in _spin_tests(bins, active, roll_span, pitch_span):
        # The activity window reaches half a window into a neighbouring leg: the leg wins.
        for la, lb, _ in legs:
            if la <= b < lb and la > a:
                b = la - 1
        segment = replace(segment, end_s=bins.end_s(b))
        taken[a:b + 1] = True
        found.append(segment)
    oab = _out_and_back(bins, legs, taken)
    if oab is not None:
        a, b, segment = oab
        taken[a:b + 1] = True
        found.append(segment)
    found += [segment for _, _, segment in _surveys(bins, legs, taken)]
    found.sort(key=lambda s: s.start_s)
    return Segmentation(tuple(found), tuple(Leg(bins.start_s(a), bins.end_s(b), round(h, 1)) for a, b, h in legs),
                        source)


__all__ = ["find_segments", "Segmentation", "Segment", "Leg", "yaw_coverage_deg"]
