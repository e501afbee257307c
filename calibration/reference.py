"""Reference geomagnetic field from IGRF-14 (docs/method.md §2 eq. 1, §4; via the ``ppigrf`` package).

``ppigrf.igrf(lon, lat, h_km, date)`` returns East, North and *Up* components [nT], shaped
(dates, points). The declination is ``atan2(east, north)`` (ppigrf's own helper is wrong when
north < 0). ppigrf holds the field constant after 2030 with only a printed note, so dates
outside 1900-2030 are refused here. It costs seconds per 10⁵ points, so a long track is
evaluated on a decimated set of points and interpolated (the field changes ~80 nT over 25 km).
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from calibration.errors import CalibrationError, ReferenceDateError

IGRF_MODEL = "IGRF-14"
FIRST_YEAR = 1900
LAST_YEAR = 2030  # IGRF-14 coefficients end at 2030; ppigrf then holds the field constant.

#: Spacing of the points at which a track is evaluated before interpolation [m]. The field
#: gradient is a few nT per km, so 500 m keeps the interpolation error far below 1 nT.
TRACK_SPACING_M = 500.0
EARTH_RADIUS_M = 6_371_000.0
#: Point sets whose IGRF field is kept in memory (a 2000-point track is 48 kB).
IGRF_CACHE_SIZE = 64


@dataclass(frozen=True)
class ReferenceField:
    """The IGRF field at one place and date (docs/coefficient-document.md ``reference_field``).

    Components are North-East-Down [nT]; angles [deg].
    """

    lat_deg: float
    lon_deg: float
    date: str  # ISO date, UTC
    north_nT: float
    east_nT: float
    down_nT: float
    model: str = IGRF_MODEL

    @property
    def horizontal_nT(self) -> float:
        return float(np.hypot(self.north_nT, self.east_nT))  # Hh = H0 cos δ

    @property
    def total_nT(self) -> float:
        return float(np.sqrt(self.north_nT**2 + self.east_nT**2 + self.down_nT**2))  # H0

    @property
    def declination_deg(self) -> float:
        return float(np.degrees(np.arctan2(self.east_nT, self.north_nT)))  # γ

    @property
    def inclination_deg(self) -> float:
        return float(np.degrees(np.arctan2(self.down_nT, self.horizontal_nT)))  # δ (dip)

    @property
    def ned_nT(self) -> np.ndarray:
        return np.array([self.north_nT, self.east_nT, self.down_nT])

    def to_dict(self) -> dict:
        """The docs/coefficient-document.md ``reference_field`` object."""
        return {
            "model": self.model,
            "lat_deg": round(self.lat_deg, 6),
            "lon_deg": round(self.lon_deg, 6),
            "date": self.date,
            "north_nT": round(self.north_nT, 1),
            "east_nT": round(self.east_nT, 1),
            "down_nT": round(self.down_nT, 1),
            "horizontal_nT": round(self.horizontal_nT, 1),
            "total_nT": round(self.total_nT, 1),
            "declination_deg": round(self.declination_deg, 3),
            "inclination_deg": round(self.inclination_deg, 3),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "ReferenceField":
        return cls(lat_deg=float(d["lat_deg"]), lon_deg=float(d["lon_deg"]), date=str(d["date"]),
                   north_nT=float(d["north_nT"]), east_nT=float(d["east_nT"]),
                   down_nT=float(d["down_nT"]), model=str(d.get("model", IGRF_MODEL)))


@dataclass(frozen=True, eq=False)
class TrackReference:
    """The reference field along a track, one row per sample [nT].

    The derived arrays (horizontal, total, declination) are computed once, on first use: the
    back-stepping, the full fit and every validation read them for each of millions of samples.
    Their arrays are read-only, since the same ones are handed to every caller.
    """

    north_nT: np.ndarray
    east_nT: np.ndarray
    down_nT: np.ndarray

    @cached_property
    def horizontal_nT(self) -> np.ndarray:
        return _read_only(np.hypot(self.north_nT, self.east_nT))

    @cached_property
    def total_nT(self) -> np.ndarray:
        return _read_only(np.sqrt(self.north_nT**2 + self.east_nT**2 + self.down_nT**2))

    @cached_property
    def declination_rad(self) -> np.ndarray:
        return _read_only(np.arctan2(self.east_nT, self.north_nT))


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _as_datetime(date) -> _dt.datetime:
    """Accept a date, datetime, ISO string or Unix seconds; check the IGRF-14 span."""
    if isinstance(date, _dt.datetime):
        when = date if date.tzinfo is None else date.astimezone(_dt.timezone.utc).replace(tzinfo=None)
    elif isinstance(date, _dt.date):
        when = _dt.datetime(date.year, date.month, date.day)
    elif isinstance(date, str):
        try:
            when = _dt.datetime.fromisoformat(date.replace("Z", "+00:00"))
        except ValueError as e:
            raise ReferenceDateError(f"date {date!r} is not an ISO date (YYYY-MM-DD)") from e
        if when.tzinfo is not None:
            when = when.astimezone(_dt.timezone.utc).replace(tzinfo=None)
    elif isinstance(date, (int, float, np.floating, np.integer)):
        if not np.isfinite(date):
            raise ReferenceDateError(f"date {date!r} is not a finite time")
        try:
            when = _dt.datetime.fromtimestamp(float(date), _dt.timezone.utc).replace(tzinfo=None)
        except (OverflowError, OSError, ValueError) as e:
            raise ReferenceDateError(f"time {date!r} s since the epoch is not a valid date") from e
    else:
        raise ReferenceDateError(f"date of type {type(date).__name__} is not understood")
    if not (FIRST_YEAR <= when.year < LAST_YEAR or (when.year == LAST_YEAR and when.timetuple().tm_yday == 1)):
        raise ReferenceDateError(
            f"date {when.date().isoformat()} is outside the {IGRF_MODEL} model's span "
            f"{FIRST_YEAR}-01-01 to {LAST_YEAR}-01-01; the reference field cannot be computed for it"
        )
    return when


def _check_position(lat_deg: np.ndarray, lon_deg: np.ndarray) -> None:
    if not np.all(np.isfinite(lat_deg)) or not np.all(np.isfinite(lon_deg)):
        raise CalibrationError("reference field needs a finite latitude and longitude at every point")
    if np.any(np.abs(lat_deg) > 90):
        raise CalibrationError(f"latitude must be within ±90°, got {lat_deg[np.abs(lat_deg) > 90][0]}")
    if np.any(np.abs(lon_deg) > 360):
        raise CalibrationError(f"longitude must be within ±360°, got {lon_deg[np.abs(lon_deg) > 360][0]}")


def igrf_ned_nT(lat_deg, lon_deg, date, height_m=0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IGRF-14 North, East, Down components at points sharing one date [nT].

    Parameters
    ----------
    lat_deg, lon_deg : array_like of shape (n,) — geodetic position [deg]
    date : date, datetime, ISO string or Unix seconds (UTC) — within 1900-2030
    height_m : float or array of shape (n,) — height above the ellipsoid [m]; negative is
        below sea level (depth).
    """
    when = _as_datetime(date)
    lat = np.ascontiguousarray(np.atleast_1d(np.asarray(lat_deg, dtype=float)))
    lon = np.ascontiguousarray(np.atleast_1d(np.asarray(lon_deg, dtype=float)))
    _check_position(lat, lon)
    h_km = np.ascontiguousarray(np.broadcast_to(np.asarray(height_m, dtype=float) / 1000.0, lat.shape))
    fields = _igrf_ned_nT_at(lat.tobytes(), lon.tobytes(), h_km.tobytes(), when)
    return tuple(component.copy() for component in fields)  # the cached arrays stay unchanged


@lru_cache(maxsize=IGRF_CACHE_SIZE)
def _igrf_ned_nT_at(lat_bytes: bytes, lon_bytes: bytes, h_km_bytes: bytes, when: _dt.datetime):
    """:func:`igrf_ned_nT` on points given as float64 bytes: ppigrf reads and interpolates its
    coefficient file on every call (~50 ms), and one calibration asks for the same trial's field
    from several steps (back-stepping, swing, validation, the full model, champion/challenger)."""
    import ppigrf  # ~0.8 s (it reads its coefficient file at import): only a fit needs the IGRF, no read-only command

    lat, lon, h_km = (np.frombuffer(b, dtype=float) for b in (lat_bytes, lon_bytes, h_km_bytes))
    east, north, up = ppigrf.igrf(lon, lat, h_km, when)  # note the order: lon, lat; E, N, Up
    east = np.asarray(east, dtype=float).reshape(-1)
    north = np.asarray(north, dtype=float).reshape(-1)
    down = -np.asarray(up, dtype=float).reshape(-1)
    return north, east, down


def reference_field(lat_deg: float, lon_deg: float, date, height_m: float = 0.0) -> ReferenceField:
    """The IGRF-14 field at one place and date.

    Parameters
    ----------
    lat_deg, lon_deg : float [deg]
    date : date, datetime, ISO string or Unix seconds (UTC)
    height_m : float [m]
    """
    when = _as_datetime(date)
    north, east, down = igrf_ned_nT([lat_deg], [lon_deg], when, height_m)
    return ReferenceField(lat_deg=float(lat_deg), lon_deg=float(lon_deg), date=when.date().isoformat(),
                          north_nT=float(north[0]), east_nT=float(east[0]), down_nT=float(down[0]))


def reference_for_trial(trial) -> ReferenceField:
    """The field at a trial's mean position (its site when it has none), on the date of its mid-point."""
    lat, lon = trial.mean_position_deg()
    mid_s = float(trial.time_s[0] + 0.5 * trial.duration_s)
    return reference_field(lat, lon, mid_s)


def distance_along_track_m(lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    """Cumulative distance along a track, equirectangular approximation [m]."""
    lat = np.radians(lat_deg)
    dlat = np.diff(lat)
    dlon = np.diff(np.radians(lon_deg)) * np.cos(0.5 * (lat[1:] + lat[:-1]))
    return np.concatenate([[0.0], np.cumsum(np.hypot(dlat, dlon) * EARTH_RADIUS_M)])


def filled_positions_deg(time_s, lat_deg, lon_deg, site_deg=None) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude at every sample, the gaps (NaN) filled by interpolation in time
    between the fixes either side, and held at the first/last fix beyond them [deg]. A vehicle
    has a GPS fix only at the surface: the dives of an out-and-back run are such gaps.

    A track without any position is the trial's site at every sample, when one is given (a log
    without GPS ingested with ``--site``, issue 24).

    Parameters
    ----------
    time_s : (n,) [s]; lat_deg, lon_deg : (n,) with NaN gaps [deg]
    site_deg : (lat, lon) or None — the trial's site (:attr:`calibration.trial.TrialData.site_deg`) [deg]
    """
    t = np.asarray(time_s, dtype=float)
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if not ok.any() and site_deg is not None:
        return np.full(t.shape, float(site_deg[0])), np.full(t.shape, float(site_deg[1]))
    if not ok.any():
        raise CalibrationError("the track has no position (lat_deg/lon_deg all missing): "
                               "the reference field cannot be evaluated")
    if ok.all():
        return lat, lon
    return np.interp(t, t[ok], lat[ok]), np.interp(t, t[ok], lon[ok])


def trial_track_reference(trial) -> TrackReference:
    """:func:`reference_along_track` of a trial's own track, its site standing for a track
    without any position (eq. 1) [nT]."""
    return reference_along_track(trial.time_s, trial.lat_deg, trial.lon_deg, site_deg=trial.site_deg)


def reference_along_track(time_s, lat_deg, lon_deg, *, spacing_m: float = TRACK_SPACING_M,
                          max_points: int = 2000, site_deg=None) -> TrackReference:
    """The IGRF field at every sample of a track, evaluated on a decimated track [nT].

    Positions are filled across gaps (NaN) by interpolation in time; the field is evaluated at
    points about ``spacing_m`` apart along the track (at most ``max_points``) on the date of the
    track's mid-point, and interpolated by distance travelled to every sample.

    Parameters
    ----------
    time_s : (n,) [s]; lat_deg, lon_deg : (n,) with NaN gaps [deg]
    site_deg : (lat, lon) or None — stands for a track without any position [deg]
    """
    t = np.asarray(time_s, dtype=float)
    lat, lon = filled_positions_deg(t, lat_deg, lon_deg, site_deg)
    dist = distance_along_track_m(lat, lon)
    n_points = int(min(max_points, max(2, np.ceil(dist[-1] / spacing_m) + 1)))
    at = np.linspace(0.0, dist[-1], n_points) if dist[-1] > 0 else np.array([0.0])
    # Distance is non-decreasing; np.interp needs it increasing, which ties do not harm here.
    lat_pts = np.interp(at, dist, lat)
    lon_pts = np.interp(at, dist, lon)
    north, east, down = igrf_ned_nT(lat_pts, lon_pts, float(t[0] + 0.5 * (t[-1] - t[0])))
    if at.size == 1:
        n = t.shape[0]
        return TrackReference(np.full(n, north[0]), np.full(n, east[0]), np.full(n, down[0]))
    return TrackReference(np.interp(dist, at, north), np.interp(dist, at, east), np.interp(dist, at, down))
