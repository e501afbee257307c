"""Finding the outbound and return legs of an out-and-back run (docs/method.md §6).

The run is a straight leg and its reciprocal, submerged with periodic surfacing (the paper's
AUV) or at the surface throughout (a surface vessel, or an AUV that runs its legs at the
surface: GPS all along). The legs are found from the data alone: the two dominant steady
headings about 180° apart, each cut into its steady parts with the transients after a turn, a
dive or a surfacing trimmed off.

A leg's steady parts share one depth regime, submerged or at the surface: trim, waves and
the pitch that puts the horizontal field into the z axis differ between the two, so mixing
them in different proportions on the two legs would show as a step that is not the sensor's.
The regime whose shorter leg is the longer is taken (submerged for a vehicle that dives for
its legs, the surface for one that never dives).

May import: numpy, calibration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.errors import LegDetectionError, check_positive
from calibration.frames import wrap_pi

#: Depth below which the vehicle counts as submerged when depth is logged [m].
SUBMERGED_DEPTH_M = 1.0

#: The depth regimes a leg can be run in, in the order they are tried.
DEPTH_REGIMES = ("submerged", "surface")


@dataclass(frozen=True, eq=False)
class Legs:
    """The steady parts of the two legs, as boolean masks over the trial's samples.

    outbound_heading_deg / return_heading_deg : the legs' mean headings [deg], in the
    frame of the heading used to find them (magnetic or AHRS).
    segments : tuple of (leg, t_start_s, t_end_s) for every steady run kept.
    depth_regime : where the legs were run, ``"submerged"`` or ``"surface"`` (:data:`DEPTH_REGIMES`).
    """

    outbound: np.ndarray
    return_: np.ndarray
    outbound_heading_deg: float
    return_heading_deg: float
    segments: tuple
    depth_regime: str = "submerged"

    def expand_to(self, time_s) -> "Legs":
        """The same legs as masks over another time base (for example the full-rate samples)."""
        t = np.asarray(time_s, dtype=float)
        masks = {"outbound": np.zeros(t.size, dtype=bool), "return": np.zeros(t.size, dtype=bool)}
        for leg, t0, t1 in self.segments:
            lo, hi = np.searchsorted(t, [t0, t1], side="left")
            hi = np.searchsorted(t, t1, side="right")
            masks[leg][lo:hi] = True
        return Legs(masks["outbound"], masks["return"], self.outbound_heading_deg, self.return_heading_deg,
                    self.segments, self.depth_regime)

    def to_dict(self) -> dict:
        return {
            "outbound_heading_deg": self.outbound_heading_deg,
            "return_heading_deg": self.return_heading_deg,
            "outbound_samples": int(self.outbound.sum()),
            "return_samples": int(self.return_.sum()),
            "segments": [list(s) for s in self.segments],
        }


def submerged_mask(trial, *, min_depth_m: float = SUBMERGED_DEPTH_M) -> np.ndarray:
    """Samples taken under water: no GNSS fix, and depth > ``min_depth_m`` where depth is logged.

    A fix means the antenna is out of the water whatever the depth column says (a surface
    vessel's "depth" may be the noise of its GPS altitude). Without depth the missing fix
    decides; a trial with neither depth nor a fix anywhere is taken as submerged throughout.
    """
    no_fix = ~np.asarray(trial.gps_valid, dtype=bool)
    depth = trial.depth_m
    if np.isfinite(depth).any():
        return no_fix & (np.nan_to_num(depth, nan=-np.inf) > min_depth_m)
    if trial.gps_valid.any():
        return no_fix
    return np.ones(trial.n_samples, dtype=bool)


def _moving_mean(values: np.ndarray, half_width: int) -> np.ndarray:
    """Centred moving mean over 2·half_width+1 samples (shorter at the ends), by cumulative sums."""
    c = np.concatenate([[0.0], np.cumsum(values)])
    n = values.shape[0]
    i = np.arange(n)
    lo = np.clip(i - half_width, 0, n)
    hi = np.clip(i + half_width + 1, 0, n)
    return (c[hi] - c[lo]) / (hi - lo)


def smoothed_heading_rad(time_s, heading_rad, *, window_s: float = 10.0) -> np.ndarray:
    """Circular moving average of a heading over ``window_s`` [rad]."""
    dt = float(np.median(np.diff(time_s))) if len(time_s) > 1 else 1.0
    half = max(1, int(round(0.5 * window_s / max(dt, 1e-9))))
    return np.arctan2(_moving_mean(np.sin(heading_rad), half), _moving_mean(np.cos(heading_rad), half))


def turn_rate_deg_s(time_s, heading_rad, *, window_s: float = 10.0) -> np.ndarray:
    """Rate of change of the smoothed heading [deg s⁻¹]."""
    smooth = np.unwrap(smoothed_heading_rad(time_s, heading_rad, window_s=window_s))
    return np.degrees(np.gradient(smooth, time_s))


def contiguous_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges [start, stop) of the runs of True in a boolean mask."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def depth_regime_masks(trial, *, min_depth_m: float = SUBMERGED_DEPTH_M) -> dict:
    """Each of :data:`DEPTH_REGIMES` → its samples: :func:`submerged_mask` and the rest."""
    submerged = submerged_mask(trial, min_depth_m=min_depth_m)
    return {"submerged": submerged, "surface": ~submerged}


def _regime_text(regime: str) -> str:
    return "submerged running" if regime == "submerged" else "running at the surface"


def _legs_in_regime(trial, t, smooth, candidates, regime: str, *, leg_tolerance_deg, trim_s, min_run_s,
                    min_leg_s, reciprocal_tolerance_deg) -> Legs:
    """The legs on the steady samples ``candidates`` of one depth regime (see :func:`find_legs`)."""
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    what = _regime_text(regime)
    bins = np.arange(0.0, 361.0, 5.0)
    deg = np.mod(np.degrees(smooth[candidates]), 360.0)
    counts, _ = np.histogram(deg, bins=bins)
    # Circular smoothing over ±10° so that a leg near a bin edge is one peak.
    kernel = np.ones(5)
    padded = np.concatenate([counts[-2:], counts, counts[:2]])
    counts_s = np.convolve(padded, kernel, mode="valid")
    centres = 0.5 * (bins[:-1] + bins[1:])
    first = int(np.argmax(counts_s))
    opposite = np.abs(wrap_pi(np.radians(centres - centres[first] - 180.0))) <= np.radians(reciprocal_tolerance_deg)
    if not opposite.any() or counts_s[opposite].max() == 0:
        raise LegDetectionError(
            f"trial {trial.trial_id or '(unnamed)'} has steady {what} near {centres[first]:.0f}° "
            "but none on the reciprocal heading: an out-and-back run needs a return leg")
    second = int(np.flatnonzero(opposite)[np.argmax(counts_s[opposite])])

    masks, headings = [], []
    for peak in (first, second):
        near = np.abs(wrap_pi(smooth - np.radians(centres[peak]))) <= np.radians(leg_tolerance_deg)
        mean_dir = np.arctan2(np.sin(smooth[candidates & near]).mean(), np.cos(smooth[candidates & near]).mean())
        near = np.abs(wrap_pi(smooth - mean_dir)) <= np.radians(leg_tolerance_deg)
        mask = np.zeros(t.size, dtype=bool)
        segments = []
        for start, stop in contiguous_runs(candidates & near):
            t0, t1 = t[start] + trim_s, t[stop - 1] - trim_s
            if t1 - t0 < min_run_s:
                continue
            lo, hi = np.searchsorted(t, [t0, t1], side="left")
            mask[lo:hi] = True
            segments.append((float(t[lo]), float(t[hi - 1])))
        masks.append((mask, segments))
        headings.append(float(np.mod(np.degrees(mean_dir), 360.0)))

    for (mask, _), h in zip(masks, headings):
        if mask.sum() * dt < min_leg_s:
            raise LegDetectionError(
                f"the leg at heading {h:.0f}° has only {mask.sum() * dt:.0f} s of steady {what} "
                f"after trimming {trim_s:g} s transients; at least {min_leg_s:g} s are needed")
    order = np.argsort([np.median(t[m]) for m, _ in masks])
    (out_mask, out_seg), (ret_mask, ret_seg) = masks[order[0]], masks[order[1]]
    segs = tuple([("outbound", a, b) for a, b in out_seg] + [("return", a, b) for a, b in ret_seg])
    return Legs(out_mask, ret_mask, headings[order[0]], headings[order[1]], segs, regime)


def find_legs(trial, heading_rad, *, leg_tolerance_deg: float = 15.0, max_turn_rate_deg_s: float = 0.5,
              trim_s: float = 20.0, min_run_s: float = 30.0, min_leg_s: float = 60.0,
              reciprocal_tolerance_deg: float = 30.0, min_depth_m: float = SUBMERGED_DEPTH_M) -> Legs:
    """Find the outbound and return legs of an out-and-back run, and their steady parts.

    The legs are looked for in each depth regime (:func:`depth_regime_masks`: submerged, at
    the surface) on its own; a change of regime (a dive, a surfacing) ends a steady run like a
    turn, and is trimmed like one. Of the regimes that hold both legs, the one whose shorter
    leg is the longer is returned (a tie goes to the submerged legs).

    Parameters
    ----------
    trial : TrialData — the out-and-back run
    heading_rad : (n,) — a heading per sample [rad]: the AHRS yaw or the magnetic heading
        with the current coefficients (only its steadiness and its two directions matter)
    leg_tolerance_deg : samples within this of a leg's heading belong to it [deg]
    max_turn_rate_deg_s : steady running turns slower than this [deg s⁻¹]
    trim_s : cut from both ends of each steady run (dive, surfacing and turn transients) [s]
    min_run_s, min_leg_s : shortest steady run kept, shortest leg accepted [s]
    reciprocal_tolerance_deg : the legs' headings must differ by 180° ± this [deg]
    min_depth_m : deeper than this a sample is submerged, where depth is logged [m]

    Raises
    ------
    LegDetectionError — in neither regime two reciprocal steady headings with enough data.
    """
    check_positive("leg_tolerance_deg", leg_tolerance_deg)
    t = trial.time_s
    heading = np.asarray(heading_rad, dtype=float)
    rate = turn_rate_deg_s(t, heading)
    smooth = smoothed_heading_rad(t, heading)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    steady = (np.abs(rate) < max_turn_rate_deg_s) & np.isfinite(smooth)
    candidates = {regime: mask & steady for regime, mask in depth_regime_masks(trial, min_depth_m=min_depth_m).items()}
    found, refusals = [], []
    for regime in DEPTH_REGIMES:
        if candidates[regime].sum() * dt < 2 * min_leg_s:
            continue
        try:
            found.append(_legs_in_regime(trial, t, smooth, candidates[regime], regime,
                                         leg_tolerance_deg=leg_tolerance_deg, trim_s=trim_s, min_run_s=min_run_s,
                                         min_leg_s=min_leg_s, reciprocal_tolerance_deg=reciprocal_tolerance_deg))
        except LegDetectionError as e:
            refusals.append((candidates[regime].sum(), e))
    if found:
        # max() keeps the first of equals: the submerged legs on a tie.
        return max(found, key=lambda legs: min(legs.outbound.sum(), legs.return_.sum()))
    if refusals:
        raise max(refusals, key=lambda r: r[0])[1]
    seconds = {regime: candidates[regime].sum() * dt for regime in DEPTH_REGIMES}
    raise LegDetectionError(
        f"trial {trial.trial_id or '(unnamed)'} has only {seconds['submerged']:.0f} s of steady submerged running "
        f"and {seconds['surface']:.0f} s at the surface; an out-and-back run needs two straight legs of at least "
        f"{min_leg_s:g} s each in one of them")


#: Legs are found on samples at most this often [Hz]: steadiness is judged over tens of
#: seconds, so a 100 Hz log gains nothing from being smoothed at full rate.
LEG_SEARCH_RATE_HZ = 1.0


def find_legs_decimated(trial, heading_of, *, rate_hz: float = LEG_SEARCH_RATE_HZ, **settings) -> Legs:
    """:func:`find_legs` on a decimated copy of the trial, returned as full-rate masks.

    heading_of : callable taking a TrialData and returning its heading per sample [rad]
        (called on the decimated trial only, so a costly heading is computed on few samples).
    """
    dt = float(np.median(np.diff(trial.time_s))) if trial.n_samples > 1 else 1.0
    stride = max(1, int(round(1.0 / (rate_hz * max(dt, 1e-9)))))
    small = trial.select(slice(None, None, stride)) if stride > 1 else trial
    legs = find_legs(small, heading_of(small), **settings)
    return legs.expand_to(trial.time_s) if stride > 1 else legs
