"""The trial log as plain arrays: the docs/trial-log.md contract, seen from the numerics.

Storage reads Parquet and CSV and hands the numerics a :class:`TrialData`; the simulator makes
one. Column names here are the contract's names, the one glossary used everywhere.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from calibration.errors import CalibrationError
from calibration.names import CALIBRATION_KINDS, TRIAL_KINDS, TrialKind  # noqa: F401  (declared there)

#: Columns every trial log must have (docs/trial-log.md).
REQUIRED_COLUMNS = ("time", "mag_x", "mag_y", "mag_z", "roll_deg", "pitch_deg", "lat_deg", "lon_deg")

#: Optional columns (docs/trial-log.md), filled with NaN (or False for ``gps_valid``) when absent.
OPTIONAL_COLUMNS = ("depth_m", "gps_valid", "gps_course_deg", "gps_speed_mps", "yaw_deg")

#: Every column of the contract, in order.
TRIAL_COLUMNS = REQUIRED_COLUMNS + OPTIONAL_COLUMNS

#: Current channels (issue 16): ``current_a`` (the thruster or battery current) and any number
#: of ``current_<name>_a`` (per thruster or per bus), [A]. Lower-case letters, digits and
#: underscores in ``<name>``.
CURRENT_COLUMN_PATTERN = re.compile(r"^current(_[a-z0-9][a-z0-9_]*)?_a$")


def is_current_column(name: str) -> bool:
    """True for a current channel's column name (``current_a``, ``current_<name>_a``)."""
    return isinstance(name, str) and CURRENT_COLUMN_PATTERN.match(name) is not None


def current_columns(names) -> tuple[str, ...]:
    """The current channels among ``names``, sorted (``current_a`` first)."""
    return tuple(sorted((n for n in names if is_current_column(n)), key=lambda n: (n != "current_a", n)))


@dataclass(frozen=True, eq=False)
class TrialData:
    """One trial log as arrays of equal length ``n``.

    Attributes
    ----------
    time_s : (n,) float — sample time, seconds since the Unix epoch (UTC) [s]
    mag : (n, 3) float — raw magnetometer output, body axes x fwd, y stbd, z down [sensor units]
    roll_deg, pitch_deg : (n,) float — AHRS attitude [deg]
    lat_deg, lon_deg : (n,) float — position, NaN where unknown [deg]
    depth_m : (n,) float — depth, NaN where not logged [m]
    gps_valid : (n,) bool — a GNSS fix is valid on this row
    gps_course_deg : (n,) float — GNSS course over ground from true north, NaN where none [deg]
    gps_speed_mps : (n,) float — GNSS speed over ground, NaN where none [m s⁻¹]
    yaw_deg : (n,) float — AHRS heading, informational, NaN where none [deg]
    units : str — the sensor units of ``mag`` (for example ``"counts"`` or ``"mG"``)
    kind : str — one of :data:`TRIAL_KINDS`
    trial_id : str — the store's identifier, or a free label
    currents : dict — current channel name (``current_a``, ``current_<name>_a``) → (n,) float,
        NaN where not logged [A] (issue 16); empty when the log has none
    site_deg : (lat, lon) or None — where the trial was recorded, standing in for the position
        where ``lat_deg``/``lon_deg`` are all missing (a log without GPS ingested with ``--site``,
        issue 24) [deg]
    """

    time_s: np.ndarray
    mag: np.ndarray
    roll_deg: np.ndarray
    pitch_deg: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    depth_m: np.ndarray
    gps_valid: np.ndarray
    gps_course_deg: np.ndarray
    gps_speed_mps: np.ndarray
    yaw_deg: np.ndarray
    units: str = "sensor units"
    kind: str = "calibration"
    trial_id: str = ""
    extra: dict = field(default_factory=dict)
    currents: dict = field(default_factory=dict)
    site_deg: tuple[float, float] | None = None

    @property
    def n_samples(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0]) if self.n_samples else 0.0

    @classmethod
    def from_columns(cls, columns: dict, *, units: str = "sensor units", kind: str = "calibration",
                     trial_id: str = "") -> "TrialData":
        """Build from a mapping of docs/trial-log.md column name to 1-D array.

        Missing optional columns become NaN (``gps_valid`` becomes: a GNSS course is present). ``time`` may be float seconds or ``datetime64``.
        """
        missing = [c for c in REQUIRED_COLUMNS if c not in columns]
        if missing:
            raise CalibrationError(f"trial is missing required column(s) {', '.join(missing)}")
        time = np.asarray(columns["time"])
        if np.issubdtype(time.dtype, np.datetime64):
            time_s = time.astype("datetime64[ns]").astype(np.int64) / 1e9
        else:
            time_s = time.astype(np.float64)
        n = time_s.shape[0]

        def floats(name: str) -> np.ndarray:
            if name not in columns or columns[name] is None:
                return np.full(n, np.nan)
            return np.asarray(columns[name], dtype=np.float64)

        mag = np.column_stack([floats("mag_x"), floats("mag_y"), floats("mag_z")])
        course = floats("gps_course_deg")
        if "gps_valid" in columns and columns["gps_valid"] is not None:
            valid = np.asarray(columns["gps_valid"])
            # Missing booleans (None / NaN from a CSV) count as "no fix".
            if valid.dtype == object:
                valid = np.array([bool(v) if v is not None and v == v else False for v in valid])
            elif np.issubdtype(valid.dtype, np.floating):
                valid = np.nan_to_num(valid, nan=0.0) != 0
            gps_valid = valid.astype(bool)
        else:
            gps_valid = np.isfinite(course)
        return cls(
            time_s=time_s,
            mag=mag,
            roll_deg=floats("roll_deg"),
            pitch_deg=floats("pitch_deg"),
            lat_deg=floats("lat_deg"),
            lon_deg=floats("lon_deg"),
            depth_m=floats("depth_m"),
            gps_valid=gps_valid,
            gps_course_deg=course,
            gps_speed_mps=floats("gps_speed_mps"),
            yaw_deg=floats("yaw_deg"),
            units=units,
            kind=kind,
            trial_id=trial_id,
            currents={name: floats(name) for name in current_columns(columns)},
        )

    def to_columns(self) -> dict:
        """The docs/trial-log.md columns as a dict of 1-D arrays (``time`` as float seconds), then the
        current channels the trial has (issue 16)."""
        return {
            "time": self.time_s,
            "mag_x": self.mag[:, 0],
            "mag_y": self.mag[:, 1],
            "mag_z": self.mag[:, 2],
            "roll_deg": self.roll_deg,
            "pitch_deg": self.pitch_deg,
            "lat_deg": self.lat_deg,
            "lon_deg": self.lon_deg,
            "depth_m": self.depth_m,
            "gps_valid": self.gps_valid,
            "gps_course_deg": self.gps_course_deg,
            "gps_speed_mps": self.gps_speed_mps,
            "yaw_deg": self.yaw_deg,
            **self.currents,
        }

    def select(self, mask_or_index) -> "TrialData":
        """A trial holding only the samples picked by a boolean mask, an index array or a slice."""
        pick = mask_or_index if isinstance(mask_or_index, slice) else np.asarray(mask_or_index)
        return TrialData(
            time_s=self.time_s[pick], mag=self.mag[pick], roll_deg=self.roll_deg[pick],
            pitch_deg=self.pitch_deg[pick], lat_deg=self.lat_deg[pick], lon_deg=self.lon_deg[pick],
            depth_m=self.depth_m[pick], gps_valid=self.gps_valid[pick],
            gps_course_deg=self.gps_course_deg[pick], gps_speed_mps=self.gps_speed_mps[pick],
            yaw_deg=self.yaw_deg[pick], units=self.units, kind=self.kind, trial_id=self.trial_id,
            extra=dict(self.extra), currents={k: v[pick] for k, v in self.currents.items()},
            site_deg=self.site_deg,
        )

    def select_gps_track(self, mask_or_index) -> "TrialData":
        """:meth:`select` of the GPS track only — time, fix, course and speed, what the swing fit
        reads (calibration/swing.py); every other column stands as a read-only NaN view of the
        right shape, which costs no memory. For a fit on millions of samples that must not copy
        the magnetometer, attitude and position columns it never reads."""
        pick = mask_or_index if isinstance(mask_or_index, slice) else np.asarray(mask_or_index)
        time_s = self.time_s[pick]
        n = time_s.shape[0]
        nan = np.broadcast_to(np.float64(np.nan), (n,))
        return TrialData(
            time_s=time_s, mag=np.broadcast_to(np.float64(np.nan), (n, 3)), roll_deg=nan, pitch_deg=nan,
            lat_deg=nan, lon_deg=nan, depth_m=nan, gps_valid=self.gps_valid[pick],
            gps_course_deg=self.gps_course_deg[pick], gps_speed_mps=self.gps_speed_mps[pick], yaw_deg=nan,
            units=self.units, kind=self.kind, trial_id=self.trial_id, extra=dict(self.extra), site_deg=self.site_deg,
        )

    def mean_position_deg(self) -> tuple[float, float]:
        """Mean latitude and longitude over the samples that have a position, else the trial's
        site (``site_deg``) [deg]."""
        ok = np.isfinite(self.lat_deg) & np.isfinite(self.lon_deg)
        if not ok.any() and self.site_deg is not None:
            return float(self.site_deg[0]), float(self.site_deg[1])
        if not ok.any():
            raise CalibrationError(
                f"trial {self.trial_id or '(unnamed)'} has no position (lat_deg/lon_deg all missing): "
                "the reference field cannot be evaluated; ingest it with --site LAT,LON"
            )
        return float(np.mean(self.lat_deg[ok])), float(np.mean(self.lon_deg[ok]))
