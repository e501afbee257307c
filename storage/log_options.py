"""What an engineer tells about a log that the log does not say itself (issue 24, items 5 and 6).

- ``--site LAT,LON``: where a log without GPS was recorded. Stored with the trial (the catalog's
  ``site_lat_deg``/``site_lon_deg``) so the reference field uses it; refused when the log has
  positions of its own more than :data:`MAX_SITE_DISTANCE_KM` from it.
- ``--start ISO-8601``: the UTC time of the first sample of a log whose clock counts from boot.
- ``--since T`` / ``--until T``: one window of the log as its own trial, ``T`` an ISO-8601 UTC
  time or ``+SECONDS`` after the log's first sample. A window is a trial of its own: its id comes
  from the file's hash and the window, so ingesting the same window twice gives the same trial.

:func:`trial_site` is the one place that decides a trial's site (the log's mean position, else
the given site); the units check at ingest takes its answer.

May import: calibration (constants), numpy, the standard library.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
from dataclasses import dataclass

import numpy as np

from calibration.reference import EARTH_RADIUS_M
from storage.errors import IngestError, StoreError

#: Largest distance between the log's own mean position and ``--site`` [km]: a site tens of km
#: off changes the IGRF by < 100 nT, beyond that it is another place (a typo, a sign).
MAX_SITE_DISTANCE_KM = 50.0
#: A time before this is a clock counting from boot, not UTC (1980-01-01, the GPS era) [s].
BOOT_CLOCK_BEFORE_S = 315_532_800.0


@dataclass(frozen=True)
class Site:
    """A place on earth [deg]; ``source`` is ``"log"`` (the log's mean position) or ``"given"``."""

    lat_deg: float
    lon_deg: float
    source: str = "given"

    def __str__(self) -> str:
        return f"{self.lat_deg:.5f},{self.lon_deg:.5f}"


@dataclass(frozen=True)
class TimeBound:
    """One edge of a window: an absolute UTC time [µs since the epoch], or seconds after the
    log's first sample [s]. Exactly one is set."""

    utc_us: int | None = None
    after_first_s: float | None = None

    def resolve_us(self, first_us: int) -> int:
        """The bound in µs since the epoch, given the log's first sample [µs]."""
        if self.utc_us is not None:
            return self.utc_us
        return int(first_us + round(self.after_first_s * 1e6))

    def __str__(self) -> str:
        if self.utc_us is not None:
            return iso_us(self.utc_us)
        return f"+{self.after_first_s:g}"


@dataclass(frozen=True)
class LogOptions:
    """What the caller tells about a log (all optional): site, start of a boot clock, window."""

    site: Site | None = None
    start_us: int | None = None
    since: TimeBound | None = None
    until: TimeBound | None = None

    @property
    def windowed(self) -> bool:
        return self.since is not None or self.until is not None

    def window_us(self, first_us: int) -> tuple[int | None, int | None]:
        """The window's edges in µs since the epoch (None: open), given the log's first sample."""
        lo = None if self.since is None else self.since.resolve_us(first_us)
        hi = None if self.until is None else self.until.resolve_us(first_us)
        return lo, hi

    def describe_window(self) -> str:
        return f"{self.since or 'the start'} – {self.until or 'the end'}"


NO_OPTIONS = LogOptions()


def iso_us(micros: int) -> str:
    return str(np.datetime64(int(micros), "us")) + "Z"


def parse_site(text: str) -> Site:
    """``"LAT,LON"`` in decimal degrees → :class:`Site`; StoreError naming the rule otherwise."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError:
        raise StoreError(f"--site must be LAT,LON in decimal degrees (e.g. 36.57,-121.9), got {text!r}") from None
    if not (np.isfinite(lat) and np.isfinite(lon)) or abs(lat) > 90 or abs(lon) > 180:
        raise StoreError(f"--site latitude must be within ±90° and longitude within ±180°, got {text!r}")
    return Site(lat, lon, "given")


def parse_utc_us(text: str, name: str) -> int:
    """An ISO-8601 time (a zone, or none meaning UTC) → µs since the epoch."""
    try:
        when = _dt.datetime.fromisoformat(str(text).strip().replace("Z", "+00:00"))
    except ValueError:
        raise StoreError(f"{name} must be an ISO-8601 UTC time such as 2026-03-01T10:00:00Z, got {text!r}") from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.timezone.utc)
    return int(round(when.timestamp() * 1e6))


def parse_bound(text: str, name: str) -> TimeBound:
    """``--since``/``--until``: an ISO-8601 UTC time or ``+SECONDS`` after the first sample."""
    text = str(text).strip()
    if text.startswith("+"):
        try:
            seconds = float(text[1:])
        except ValueError:
            raise StoreError(f"{name} must be an ISO-8601 UTC time or +SECONDS after the log's first sample, "
                             f"got {text!r}") from None
        if not np.isfinite(seconds) or seconds < 0:
            raise StoreError(f"{name} +SECONDS must be a finite number >= 0, got {text!r}")
        return TimeBound(after_first_s=seconds)
    try:
        return TimeBound(utc_us=parse_utc_us(text, name))
    except StoreError:
        raise StoreError(f"{name} must be an ISO-8601 UTC time or +SECONDS after the log's first sample "
                         f"(2026-03-01T10:00:00Z, +600), got {text!r}") from None


def log_options(site: str | None = None, start: str | None = None, since: str | None = None,
                until: str | None = None) -> LogOptions:
    """The :class:`LogOptions` of the command-line texts (each None when not given)."""
    options = LogOptions(site=None if site is None else parse_site(site),
                         start_us=None if start is None else parse_utc_us(start, "--start"),
                         since=None if since is None else parse_bound(since, "--since"),
                         until=None if until is None else parse_bound(until, "--until"))
    if options.since is not None and options.until is not None and \
            options.since.utc_us is not None and options.until.utc_us is not None and \
            options.until.utc_us <= options.since.utc_us:
        raise StoreError(f"--until {options.until} must be after --since {options.since}")
    return options


def distance_km(a: Site, b: Site) -> float:
    """Great-circle distance (haversine) between two sites [km]."""
    lat1, lon1, lat2, lon2 = (np.radians(v) for v in (a.lat_deg, a.lon_deg, b.lat_deg, b.lon_deg))
    h = np.sin(0.5 * (lat2 - lat1)) ** 2 + np.cos(lat1) * np.cos(lat2) * np.sin(0.5 * (lon2 - lon1)) ** 2
    return float(2.0 * EARTH_RADIUS_M * np.arcsin(np.sqrt(min(1.0, h))) / 1000.0)


def trial_site(log_lat_deg: float | None, log_lon_deg: float | None, given: Site | None, label: str) -> Site | None:
    """The site of a trial: the log's own mean position when it has one (refused when ``given``
    is more than :data:`MAX_SITE_DISTANCE_KM` from it), else the given site, else None.

    The one place this rule lives: ingest stores its answer in the catalog, and the units check
    against the IGRF intensity takes it too.
    """
    if log_lat_deg is None or log_lon_deg is None:
        return given
    own = Site(float(log_lat_deg), float(log_lon_deg), "log")
    if given is not None:
        km = distance_km(own, given)
        if km > MAX_SITE_DISTANCE_KM:
            raise IngestError(f"the log's own positions (mean {own}) are {km:.1f} km from --site {given}, more than "
                              f"{MAX_SITE_DISTANCE_KM:g} km", file=label,
                              hint="check --site (latitude first, signs), or leave it out: the log has positions")
    return own


def windowed_hash(content_sha256: str, options: LogOptions, window_us: tuple[int | None, int | None]) -> str:
    """The content hash of a trial cut from a log: the file's hash when the whole log is the trial
    on its own clock, else a hash of the file's hash, the start given and the window's resolved edges
    (so the same window ingested twice is the same trial, and two windows are two trials)."""
    if options.start_us is None and not options.windowed:
        return content_sha256
    lo, hi = window_us
    key = f"{content_sha256}#start={options.start_us}#since={lo}#until={hi}"
    return hashlib.sha256(key.encode()).hexdigest()


def given_facts(metadata: dict | None, options: LogOptions | None) -> dict | None:
    """The trial's metadata with what the caller told (``metadata["given"]``: site, start, window)."""
    if options is None or options == NO_OPTIONS:
        return metadata
    given = {}
    if options.site is not None:
        given["site"] = {"lat_deg": options.site.lat_deg, "lon_deg": options.site.lon_deg}
    if options.start_us is not None:
        given["start"] = iso_us(options.start_us)
    if options.since is not None:
        given["since"] = str(options.since)
    if options.until is not None:
        given["until"] = str(options.until)
    return dict(metadata or {}, given=given)


__all__ = ["given_facts", "Site", "TimeBound", "LogOptions", "NO_OPTIONS", "parse_site", "parse_bound", "parse_utc_us",
           "log_options", "trial_site", "distance_km", "windowed_hash", "MAX_SITE_DISTANCE_KM",
           "BOOT_CLOCK_BEFORE_S", "iso_us"]
