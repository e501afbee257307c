"""Checks of a whole trial log's magnetometer at ingest (issue 24 items 2-3): its units against the
earth's field, and the sensor's health.

Both run once per ingest on the magnetometer columns of the whole log (every format: CSV,
Parquet, DataFlash, telemetry), after the row-by-row checks of :mod:`storage.ingest`:

- :func:`field_units_check` — the median |H| of a log in a physical unit (nT, uT, mG, G) against
  the IGRF total intensity at the log's site and date; outside :data:`FIELD_RATIO_RANGE` the log
  is refused in one line that names the units the numbers look like. ``counts`` are not checked
  (their scale is what the calibration finds) but their median |raw| is kept, so that
  :func:`check_counts_scale` can refuse a vehicle's trials in counts of one sensor whose scales
  differ by more than :data:`COUNTS_SCALE_RATIO_MAX` (a mixed-up sensor or unit).
- :func:`sensor_health` — a dead compass (every reading zero), an axis that never changes or is
  missing throughout: refused, naming the axis; runs where one axis stays stuck while the others
  turn, and readings piled up at an axis's extreme while the others turn (saturation): those
  samples are dropped, saying how many and on which axis. Missing readings (NaN, allowed by the contract)
  are counted per axis; every fit leaves them out.

Every refusal is an :class:`storage.errors.IngestError` with a stable ``code``; every dropped or
missing sample is a warning ``{"code", "message"}`` in the trial's metadata.

May import: calibration (the reference field), storage (errors, units), numpy, the standard library.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass

import numpy as np

from calibration.errors import CalibrationError
from calibration.reference import reference_field
from storage.errors import IngestError
from storage.log_options import Site  # noqa: F401  (the one Site: where a log was taken)
from storage.units import NT_PER_UNIT, Units

MAG_COLUMNS = ("mag_x", "mag_y", "mag_z")

#: Plausible range of a log's median |H| relative to the IGRF total intensity at its site [-];
#: wide because soft iron and an uncorrected hull are unknown before the calibration.
FIELD_RATIO_RANGE = (0.5, 2.0)
#: Largest ratio between the median |raw| of two trials in counts of one sensor of a vehicle [-].
COUNTS_SCALE_RATIO_MAX = 2.0
#: Fewer samples than this are too few to call an axis constant or stuck [-].
HEALTH_MIN_SAMPLES = 10
#: A run of at least this many identical readings on one axis can be a stuck axis [-] ...
STUCK_MIN_SAMPLES = 20
#: ... when another axis moves by more than this fraction of the median |raw| during it [-]. A
#: quantised axis near its extreme stays put while the others move by 2·sqrt(2·q·|H|) at most
#: (q the quantum: 63 mG for 1 mG steps in a 500 mG field), far below half of |H|.
STUCK_MOTION_FRACTION = 0.5
#: Readings at an axis's exact extreme value count as saturated when there are at least this
#: many [-] ...
SATURATION_MIN_SAMPLES = 5
#: ... at least this many times as many as at the next value below the extreme [-] (a true
#: peak of a quantised axis has ~2.4 times as many: the arcsine law of a turning axis; a clipped
#: axis piles up every reading beyond the clip) ...
SATURATION_PILEUP = 10.0
#: ... and the other axes move by more than :data:`STUCK_MOTION_FRACTION` of |H| meanwhile (a
#: vehicle at rest repeats its readings without saturating).
#: Refuse a log of which the health checks would drop more than this fraction [-].
MAX_DROPPED_FRACTION = 0.5


#: Warnings of an ingest that ``magcal ingest`` prints (one line each): data left out, a check not made.
NOTED_WARNINGS = ("log_tail_dropped", "sensor_axis_stuck", "sensor_saturated", "mag_missing_samples",
                  "field_check_skipped")


def noted_warnings(metadata: dict) -> list[str]:
    """The messages of a trial's :data:`NOTED_WARNINGS`, in the order they were found."""
    return [w["message"] for w in (metadata or {}).get("warnings") or [] if w.get("code") in NOTED_WARNINGS]


@dataclass(frozen=True)
class SensorHealth:
    """What :func:`sensor_health` found: ``drop`` (n,) rows to leave out, and one warning per finding."""

    drop: np.ndarray
    warnings: tuple

    @property
    def n_dropped(self) -> int:
        return int(self.drop.sum())


def _warning(code: str, message: str) -> dict:
    return {"code": code, "message": message}


def _axis(k: int) -> str:
    return MAG_COLUMNS[k]


def _value_text(v: float) -> str:
    return f"{v:g}"


# --------------------------------------------------------------------------------------------
# Sensor health


def _runs(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Starts and lengths of the runs of identical consecutive values of ``values`` (n,)."""
    if values.size == 0:
        return np.empty(0, int), np.empty(0, int)
    change = np.flatnonzero(values[1:] != values[:-1]) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [values.size]]))
    return starts, lengths


def sensor_health(mag, *, label: str) -> SensorHealth:
    """Refuse a dead or broken magnetometer; find the samples a stuck or saturated axis spoils.

    Parameters
    ----------
    mag : array of shape (n_samples, 3) — mag_x/y/z as logged, NaN where missing [sensor units]
    label : the file's name, for messages

    Returns a :class:`SensorHealth`; raises :class:`IngestError` with code ``sensor_dead``,
    ``sensor_axis_missing``, ``sensor_axis_constant`` or ``sensor_unhealthy``.
    """
    mag = np.asarray(mag, dtype=float).reshape(-1, 3)
    n = mag.shape[0]
    drop = np.zeros(n, dtype=bool)
    warnings = []
    finite = np.isfinite(mag)
    for k in range(3):
        if n and not finite[:, k].any():
            raise IngestError(f"{_axis(k)} has no value on any of the {n} samples (a disconnected axis?)",
                              file=label, column=_axis(k), code="sensor_axis_missing")
        missing = int((~finite[:, k]).sum())
        if missing:
            warnings.append(_warning("mag_missing_samples", f"{_axis(k)} is missing on {missing} of {n} samples; "
                                                            "every fit leaves those samples out"))
    rows = np.all(finite, axis=1)
    good = mag[rows]
    if good.shape[0] >= 1 and not np.any(good):
        raise IngestError(f"the compass reads 0 on every axis of all {good.shape[0]} samples: a dead compass",
                          file=label, code="sensor_dead", hint="check the sensor and its connection, or choose "
                          "another compass (--compass N)")
    if good.shape[0] < HEALTH_MIN_SAMPLES:
        return SensorHealth(drop, tuple(warnings))
    for k in range(3):
        if np.all(good[:, k] == good[0, k]):
            raise IngestError(f"{_axis(k)} reads {_value_text(good[0, k])} on every one of the {good.shape[0]} "
                              "samples: a stuck or disconnected axis", file=label, column=_axis(k),
                              code="sensor_axis_constant", hint="check the sensor; a working axis changes as "
                              "the vehicle turns")
    index = np.flatnonzero(rows)
    norm = np.linalg.norm(good, axis=1)
    median_norm = float(np.median(norm))
    for k in range(3):
        starts, lengths = _runs(good[:, k])
        long = lengths >= STUCK_MIN_SAMPLES
        stuck = 0
        if long.any():
            # ptp of the other axes over each long run: reduceat over [start, end) pairs (a row
            # appended so that an end at the last row is a valid index), every other result kept
            others = np.vstack([np.delete(good, k, axis=1), np.zeros((1, 2))])
            pairs = np.column_stack([starts[long], starts[long] + lengths[long]]).ravel()
            motion = (np.maximum.reduceat(others, pairs, axis=0)[::2]
                      - np.minimum.reduceat(others, pairs, axis=0)[::2]).max(axis=1)
            moving = motion > STUCK_MOTION_FRACTION * median_norm
            for start, length in zip(starts[long][moving], lengths[long][moving]):
                drop[index[start:start + length]] = True
                stuck += int(length)
        if stuck:
            warnings.append(_warning("sensor_axis_stuck", f"{_axis(k)} stayed at one value while the other axes "
                                                          f"turned: {stuck} sample(s) were dropped"))
        levels, counts = np.unique(good[:, k], return_counts=True)
        for top, next_count in ((-1, counts[-2] if counts.size > 1 else 0), (0, counts[1] if counts.size > 1 else 0)):
            extreme, count = levels[top], int(counts[top])
            if count < SATURATION_MIN_SAMPLES or count < SATURATION_PILEUP * next_count:
                continue
            at = good[:, k] == extreme
            others = np.delete(good[at], k, axis=1)
            if np.ptp(others, axis=0).max() > STUCK_MOTION_FRACTION * median_norm:
                drop[index[at]] = True
                warnings.append(_warning(
                    "sensor_saturated", f"{_axis(k)} is pinned at {_value_text(extreme)} on {count} sample(s) while "
                    f"the other axes turn (the sensor saturated): those samples were dropped"))
    if drop.sum() > MAX_DROPPED_FRACTION * n:
        raise IngestError(f"{int(drop.sum())} of {n} samples are stuck or saturated ("
                          + "; ".join(w["message"] for w in warnings if w["code"] != "mag_missing_samples") + ")",
                          file=label, code="sensor_unhealthy", hint="check the sensor")
    return SensorHealth(drop, tuple(warnings))


# --------------------------------------------------------------------------------------------
# Units against the earth's field


def likely_units(median_field: float, igrf_total_nT: float) -> str | None:
    """The physical unit in which ``median_field`` is closest to the IGRF total (within
    :data:`FIELD_RATIO_RANGE`), or None when none is."""
    low, high = FIELD_RATIO_RANGE
    best, best_miss = None, np.inf
    for name, factor in NT_PER_UNIT.items():
        ratio = median_field * factor / igrf_total_nT
        miss = abs(np.log(ratio)) if ratio > 0 else np.inf
        if low <= ratio <= high and miss < best_miss:
            best, best_miss = name, miss
    return best


def field_units_check(median_field: float, units: Units, site: Site | None, when_s: float, *,
                      label: str) -> tuple[dict, tuple]:
    """Refuse a log whose magnetometer cannot be in the units it is declared in.

    Parameters
    ----------
    median_field : the median |H| of the log's samples [units]
    units : the log's declared units (:func:`storage.units.parse_units`)
    site : where the log was taken (latitude/longitude [deg]), or None when nothing tells
    when_s : the log's mid-time [s since the Unix epoch, UTC]
    label : the file's name, for messages

    Returns ``(field_check, warnings)``: what the metadata keeps (``median_field``, ``units``,
    ``status`` and, when checked, ``igrf_total_nT`` and ``ratio``) and a warning when the check
    could not be made. Raises :class:`IngestError` (code ``field_units_implausible``).

    Notes
    -----
    ratio = median(|H|) · k_units / F_IGRF(lat, lon, date), with k_units the exact factor to nT
    (:data:`storage.units.NT_PER_UNIT`) and F the IGRF-14 total intensity (docs/method.md §2,
    eq. 1). A working sensor in the right units gives 0.5 < ratio < 2 anywhere on earth (F is
    22,000-67,000 nT); a unit off by a power of ten misses by 10 or more.
    """
    check = {"median_field": float(median_field), "units": str(units)}
    if not units.physical:
        check["status"] = "not checked: counts have no known scale"
        return check, ()
    if site is None:
        check["status"] = "not checked: no position in the log and no site given"
        return check, (_warning("field_check_skipped", "the log has no position and no site was given, so its "
                                f"units ({units}) were not checked against the earth's field"),)
    try:
        reference = reference_field(site.lat_deg, site.lon_deg, _dt.datetime.fromtimestamp(when_s, _dt.timezone.utc))
    except (CalibrationError, ValueError, OverflowError, OSError) as e:  # a date outside the IGRF's span
        check["status"] = f"not checked: {e}"
        return check, (_warning("field_check_skipped", f"the units ({units}) were not checked against the earth's "
                                f"field: {e}"),)
    median_nT = float(median_field) * units.nT_per_unit
    ratio = median_nT / reference.total_nT
    check.update(median_nT=median_nT, igrf_total_nT=reference.total_nT, ratio=ratio, site_source=site.source,
                 status="plausible")
    low, high = FIELD_RATIO_RANGE
    if not low <= ratio <= high:
        guess = likely_units(float(median_field), reference.total_nT)
        question = (f"are these {guess}?" if guess is not None and guess != str(units) else
                    "are these counts, or is the compass not working (the wrong instance, a magnet near it)?")
        raise IngestError(
            f"|H| {median_field:,.0f} {units} where IGRF gives {reference.total_nT:,.0f} nT here: {question} "
            f"(median |H| is {ratio:.3g} x the IGRF total at {site.lat_deg:.3f}, {site.lon_deg:.3f}; plausible: "
            f"x{low:g}-x{high:g})", file=label, code="field_units_implausible",
            hint=f"give the log's units with --units ({', '.join(NT_PER_UNIT)} or counts)")
    return check, ()


def check_counts_scale(median_raw: float, units: str, others, *, label: str) -> None:
    """Refuse a trial in counts whose median |raw| differs by more than
    :data:`COUNTS_SCALE_RATIO_MAX` from that of a trial of the same vehicle and sensor in the
    same counts (code ``counts_mixed``).

    others : iterable of (trial_id, median |raw| [counts]) of those trials.
    """
    for trial_id, other in others:
        if not (other and np.isfinite(other) and median_raw > 0):
            continue
        ratio = max(median_raw, other) / min(median_raw, other)
        if ratio > COUNTS_SCALE_RATIO_MAX:
            raise IngestError(
                f"its median |raw| {median_raw:,.4g} {units} is {ratio:.3g} x that of trial {trial_id} "
                f"({other:,.4g} {units}) of the same vehicle and sensor: trials in counts of one sensor must "
                f"share one scale (at most x{COUNTS_SCALE_RATIO_MAX:g} apart)", file=label, code="counts_mixed",
                hint="is one of them in a physical unit (--units nT/uT/mG/G) or from another sensor (--sensor, "
                     "counts:SENSOR)?")


__all__ = ["NOTED_WARNINGS", "noted_warnings", "Site", "SensorHealth", "sensor_health", "field_units_check", "likely_units", "check_counts_scale",
           "FIELD_RATIO_RANGE", "COUNTS_SCALE_RATIO_MAX", "MAG_COLUMNS"]
