"""ArduPilot / ArduSub logs as trial logs: DataFlash (.BIN) and MAVLink telemetry (.tlog) (issue 9).

Reads a log with pymavlink (``DFReader_binary`` indexes a DataFlash file and parses its FMT /
FMTU / MULT / UNIT messages, whose records are then unpacked with numpy in one go per type;
pymavlink's ``MAVLink.decode`` decodes and CRC-checks the telemetry packets the trial needs) and maps it to the docs/trial-log.md columns on the magnetometer's time base. The result is
a :class:`pyarrow.Table` plus a JSON-able metadata dict that says exactly what the columns mean,
what the log lacks and what the vehicle's own compass calibration was; ``storage.formats`` hands
both to :meth:`storage.repositories.trials.TrialRepository.ingest_table`. ``docs/ardupilot-logs.md`` is the user-facing version.

What ``mag_x/y/z`` hold [mG]
----------------------------
ArduPilot logs the compass *after* its own corrections. For compass i, in the body frame (x
forward, y right, z down — the contract's frame; the board/compass orientation is applied first),
``AP_Compass_Backend::correct_field`` (ArduPilot 4.x) computes::

    logged = M · (s · (raw + ofs)) + mot                                     (A)
    M = [[dia_x, odi_x, odi_y], [odi_x, dia_y, odi_z], [odi_y, odi_z, dia_z]]

with ``ofs`` = COMPASS_OFS* (also logged per row in MAG.OfsX/Y/Z), ``s`` = COMPASS_SCALE* (applied
only within [1/1.5, 1.5]), ``M`` from COMPASS_DIA* / COMPASS_ODI* (identity when the diagonals are
zero) and ``mot`` the motor compensation (MAG.MOX/MOY/MOZ). The offsets are *added*: they are the
negative of the hard-iron bias. The importer inverts (A)::

    raw = (M⁻¹ · (logged − mot)) / s − ofs                                   (B)

so the stored ``mag_*`` is the compass output in the body frame before any onboard correction,
which is what docs/method.md §3 calls the raw reading Ĥ, and the sphere fit's bias should come out near
``−ofs`` when the onboard calibration was good (kept as ``onboard_bias_equivalent_mG``). Where
(B) cannot be evaluated (telemetry without offsets), the logged field is stored and
``metadata["mag_meaning"]`` says so.

Time alignment
--------------
- The time base is the magnetometer's own timestamps (DataFlash MAG.TimeUS; telemetry
  RAW_IMU.time_usec / SCALED_IMU*.time_boot_ms), both on the vehicle's boot clock. Samples whose
  time is not greater than every earlier one (duplicates, a reboot) are dropped and counted.
- Boot clock → UTC: DataFlash — from GPS messages with a 3-D fix and a week number
  (UTC = 1980-01-06 + GWk·604800 s + GMS/1000 − leap seconds), the median over all such messages;
  else the caller's ``start_time`` (UTC of the first MAG sample); else the file's modification
  time taken as the end of the log (a warning says so). Telemetry — SYSTEM_TIME.time_unix_usec
  when the vehicle knows the time; else the ground station's 8-byte receive timestamps, taking the
  lower envelope (1st percentile of receive time − boot time) since link latency is never negative.
- Attitude, GPS and depth are interpolated linearly onto the magnetometer times (angles after
  unwrapping). There is no extrapolation beyond a stream's first or last message and no
  interpolation across a gap longer than :data:`MAX_GAP_S` for that stream: those rows are NaN.
- GPS: a row has ``gps_valid`` only when both bracketing GPS messages have fix type ≥ 3 (3-D)
  and are at most ``MAX_GAP_S["gps"]`` apart; position, course and speed are NaN elsewhere.
- Current (issue 16): the battery current of the first battery monitor becomes ``current_a``
  [A] — DataFlash ``BAT.Curr`` (``CURR.Curr`` on older firmware), telemetry
  ``BATTERY_STATUS.current_battery`` (``SYS_STATUS.current_battery`` when the log has no
  BATTERY_STATUS; both cA, −1 unknown) — interpolated onto the magnetometer times like the other
  streams, the edge values held for up to ``MAX_GAP_S["current"]``. A current that still leaves
  magnetometer rows without a value (a gap) is left out with a warning: ingest refuses a current
  channel with holes (storage/currents.py). Telemetry messages carry no boot time, so their
  ground-station receive time (moved to the boot clock) is used, as for GPS_RAW_INT.

How a log ends (issue 24)
-------------------------
A vehicle powered off stops its logger mid-message, most often at a 4096-byte block boundary.
A DataFlash log whose last message is cut short (or that ends within a message's 3 header bytes)
loses that message with the warning ``log_tail_dropped`` (``info["tail_dropped_bytes"]``); so
does a telemetry log ending inside its last record. Only a log cut inside its header (nothing
but FMT/FMTU/UNIT/MULT before the cut, or no whole record) is refused as truncated. Bytes inside
the file that no message accounts for stay a corruption. The units and sensor-health checks
of the whole log are :mod:`storage.log_checks`' (ingest runs them on every format).

May import: calibration (types and constants), pymavlink, pyarrow, numpy, the standard library.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from storage.errors import IngestError
from storage.schema import TIME_TYPE, TRIAL_SCHEMA

#: Largest gap a stream is interpolated across [s]; beyond it the rows are NaN.
MAX_GAP_S = {"attitude": 1.0, "gps": 2.0, "depth": 2.0, "current": 2.0}

#: Minimum GPS fix type counted as a fix (3 = 3-D, in both DataFlash GPS.Status and GPS_RAW_INT).
GPS_FIX_3D = 3

#: A yaw span below this is reported as too narrow for a spin test [deg].
MIN_YAW_SPAN_DEG = 270.0

#: ArduPilot's accepted COMPASS_SCALE range (AP_Compass: COMPASS_MAX_SCALE_FACTOR 1.5).
SCALE_FACTOR_RANGE = (1.0 / 1.5, 1.5)

GPS_EPOCH_S = 315_964_800  # 1980-01-06T00:00:00Z in Unix seconds

#: (first Unix second it applies, GPS − UTC [s]); GPS time has no leap seconds.
_LEAP_SECONDS = ((1_483_228_800, 18), (1_435_708_800, 17), (1_341_100_800, 16), (1_230_768_000, 15),
                 (1_136_073_600, 14), (915_148_800, 13), (0, 13))

DATAFLASH_MAGIC = b"\xa3\x95"
#: Bytes of a DataFlash message's header (A3 95 and the type).
DATAFLASH_HEADER_BYTES = 3
#: DataFlash messages that define the others (a log made of nothing else holds no data).
DEFINITION_MESSAGES = ("FMT", "FMTU", "UNIT", "MULT")
TLOG_MAGICS = (0xFD, 0xFE)

#: Telemetry messages holding a compass, by compass instance (ArduPilot's GCS_MAVLink sends
#: compass 0 in RAW_IMU, 1 in SCALED_IMU2, 2 in SCALED_IMU3; SCALED_IMU is a fallback for 0).
TLOG_MAG_MESSAGES = {0: ("RAW_IMU", "SCALED_IMU"), 1: ("SCALED_IMU2",), 2: ("SCALED_IMU3",)}


def _param_names(instance: int) -> dict:
    """ArduPilot parameter names of compass ``instance`` (0-based): COMPASS_OFS_X, COMPASS_OFS2_X…"""
    n = "" if instance == 0 else str(instance + 1)
    return {"ofs": [f"COMPASS_OFS{n}_{a}" for a in "XYZ"], "dia": [f"COMPASS_DIA{n}_{a}" for a in "XYZ"],
            "odi": [f"COMPASS_ODI{n}_{a}" for a in "XYZ"], "mot": [f"COMPASS_MOT{n}_{a}" for a in "XYZ"],
            "scale": f"COMPASS_SCALE{n}"}


# --------------------------------------------------------------------------------------------
# Results


@dataclass
class Streams:
    """What a reader extracted, on the vehicle's boot clock [s]; NaN where a value is unknown."""

    mag_t: np.ndarray
    mag_logged: np.ndarray            # (n, 3) as logged [mG]
    mag_ofs: np.ndarray | None        # (n, 3) onboard offsets per row [mG], None if unknown
    mag_mot: np.ndarray | None        # (n, 3) motor compensation per row [mG], None if unknown
    att_t: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    gps_t: np.ndarray
    gps_fix: np.ndarray
    gps_lat: np.ndarray
    gps_lon: np.ndarray
    gps_speed: np.ndarray
    gps_course: np.ndarray
    depth_t: np.ndarray
    depth: np.ndarray
    params: dict
    utc_offset_s: float | None        # UTC = boot + offset, when the log itself tells
    time_source: str
    info: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    current_t: np.ndarray = field(default_factory=lambda: np.empty(0))  # battery current, boot clock [s]
    current: np.ndarray = field(default_factory=lambda: np.empty(0))    # [A]


def _warn(warnings: list, code: str, message: str) -> None:
    warnings.append({"code": code, "message": message})


# --------------------------------------------------------------------------------------------
# DataFlash


_STRUCT_TO_NUMPY = {"b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4", "q": "<i8",
                    "Q": "<u8", "f": "<f4", "d": "<f8", "e": "<f2"}


def _numpy_dtype(fmt) -> np.dtype:
    """The numpy record type of a DataFlash format (pymavlink's ``DFFormat.msg_struct``)."""
    fields, i, s = [], 0, fmt.msg_struct.lstrip("<")
    for name in fmt.columns:
        count = ""
        while s[i].isdigit():
            count += s[i]
            i += 1
        code = s[i]
        i += 1
        fields.append((name, f"S{count}" if code == "s" else _STRUCT_TO_NUMPY[code]))
    return np.dtype(fields)


class _DataFlash:
    """Vectorised access to one DataFlash log indexed by pymavlink's ``DFReader_binary``."""

    def __init__(self, path: Path, label: str):
        # pymavlink's DataFlash reader and mavutil (~0.4 s), for a .BIN alone: a CSV or Parquet ingest never loads them
        from pymavlink import DFReader

        self.label = label
        # pymavlink prints "bad header" and similar to stdout/stderr; we report corruption ourselves.
        with open(os.devnull, "w") as null, contextlib.redirect_stderr(null), contextlib.redirect_stdout(null):
            try:
                self.reader = DFReader.DFReader_binary(str(path), zero_time_base=True)
            except Exception as e:  # pymavlink raises bare Exception, struct.error, ValueError…
                raise IngestError(f"is not a readable DataFlash log ({type(e).__name__}: {e})", file=label,
                                  hint="copy the .BIN file from the vehicle again") from e
        self.data = np.frombuffer(self.reader.data_map, dtype=np.uint8)
        self.formats = {f.name: f for f in self.reader.formats.values()}
        self._check_integrity()

    def _check_integrity(self) -> None:
        """Refuse a log with bytes no message accounts for (corruption) or cut inside its header;
        drop a last message the logger cut short (how a log ends when the vehicle is powered off).

        Sets ``tail_dropped_bytes`` (0 when the log ends with a whole message).
        """
        reader, n_bytes = self.reader, len(self.data)
        self.tail_dropped_bytes = 0
        starts, ends = [], []
        for mtype, offsets in enumerate(reader.offsets):
            if not offsets:
                continue
            fmt = reader.formats.get(mtype)
            if fmt is None:
                raise IngestError(f"has messages of an undefined type {mtype} at byte {offsets[0]}", file=self.label,
                                  hint="the log is corrupt; copy it from the vehicle again")
            o = np.asarray(offsets, dtype=np.int64)
            starts.append(o)
            ends.append(o + fmt.len)
        if not starts:  # it starts with the DataFlash header bytes (sniffed) but holds no whole message
            raise IngestError(f"is truncated inside its header: it ends at byte {n_bytes}, before its first whole "
                              "message", file=self.label, code="log_truncated",
                              hint="the log was not copied completely; copy the .BIN file from the vehicle again")
        starts = np.concatenate(starts)
        ends = np.concatenate(ends)
        order = np.argsort(starts, kind="stable")
        starts, ends = starts[order], ends[order]
        cut_at = None
        if ends[-1] > n_bytes:  # pymavlink indexes a last message whose body the file does not hold
            cut_at = int(starts[-1])
            mtype = int(self.data[cut_at + 2])
            reader.offsets[mtype].pop()  # offsets are in file order: the cut message is the last
            reader.counts[mtype] -= 1
            starts, ends = starts[:-1], ends[:-1]
        elif 0 < n_bytes - ends[-1] <= DATAFLASH_HEADER_BYTES and DATAFLASH_MAGIC.startswith(
                bytes(self.data[int(ends[-1]):int(ends[-1]) + 2])):
            cut_at = int(ends[-1])  # cut within a message's 3 header bytes: pymavlink does not index it
        if cut_at is not None:
            names = [reader.id_to_name.get(int(self.data[s + 2]), "?") for s in starts]
            if not set(names) - set(DEFINITION_MESSAGES):
                raise IngestError(
                    f"is truncated inside its header: it ends at byte {n_bytes}, within the message "
                    f"definitions ({'/'.join(DEFINITION_MESSAGES)}), before any logged data", file=self.label,
                    code="log_truncated",
                    hint="the log was not copied completely; copy the .BIN file from the vehicle again")
            self.tail_dropped_bytes = n_bytes - cut_at
            n_bytes = cut_at
        gaps = np.flatnonzero(starts[1:] != ends[:-1])
        covered_to = int(ends[-1])
        pieces = [(int(ends[i]), int(starts[i + 1])) for i in gaps]
        if starts[0] != 0:
            pieces.insert(0, (0, int(starts[0])))
        if covered_to < n_bytes:
            pieces.append((covered_to, n_bytes))
        for a, b in pieces:
            chunk = self.data[a:b]
            if b < a or not (np.all(chunk == 0) or np.all(chunk == 0xFF)):  # erased-flash padding is harmless
                where = "at its end" if a == covered_to else f"at byte {a}"
                raise IngestError(f"is corrupt: {abs(b - a)} bytes {where} are not DataFlash messages",
                                  file=self.label, hint="copy the .BIN file from the vehicle again")

    def names(self) -> set[str]:
        return {name for name, f in self.formats.items() if self.reader.counts[f.type] > 0}

    def records(self, name: str) -> np.ndarray | None:
        """All messages of type ``name`` as a numpy record array (multipliers not applied), or None."""
        fmt = self.formats.get(name)
        if fmt is None or not self.reader.offsets[fmt.type]:
            return None
        dtype = _numpy_dtype(fmt)
        if dtype.itemsize != fmt.len - 3:
            raise IngestError(f"defines message {name} with length {fmt.len} but format {fmt.format!r} "
                              f"needs {dtype.itemsize + 3}", file=self.label, hint="the log is corrupt")
        offsets = np.asarray(self.reader.offsets[fmt.type], dtype=np.int64)
        index = offsets[:, None] + 3 + np.arange(dtype.itemsize)
        return np.ascontiguousarray(self.data[index]).view(dtype).reshape(-1)

    def column(self, records: np.ndarray, name: str, field_name: str) -> np.ndarray:
        """A numeric field with the FMT format multiplier applied (e.g. 'L' → ×1e-7 degrees)."""
        fmt = self.formats[name]
        values = records[field_name].astype(np.float64)
        mult = fmt.msg_mults[fmt.colhash[field_name]]
        if mult is not None:
            values = values / (1.0 / mult) if 0.0 < mult < 1.0 else values * mult
        return values

    def params(self) -> tuple[dict, set]:
        """PARM values as first logged, and the names whose value changed during the log."""
        rec = self.records("PARM")
        if rec is None:
            return {}, set()
        names = [n.split(b"\0")[0].decode("ascii", "replace") for n in rec["Name"]]
        values = rec["Value"].astype(float)
        first, changed = {}, set()
        for name, value in zip(names, values):
            if name not in first:
                first[name] = float(value)
            elif first[name] != value:
                changed.add(name)
        return first, changed


def _time_us(dfl: _DataFlash, rec: np.ndarray, name: str) -> np.ndarray:
    if "TimeUS" in rec.dtype.names:
        return rec["TimeUS"].astype(np.float64) / 1e6
    if "TimeMS" in rec.dtype.names:
        return rec["TimeMS"].astype(np.float64) / 1e3
    raise IngestError(f"message {name} has no TimeUS or TimeMS field (an ArduPilot firmware older than "
                      "this importer supports)", file=dfl.label)


def _utc_leap(unix_s: float) -> int:
    for start, leap in _LEAP_SECONDS:
        if unix_s >= start:
            return leap
    return 0


def _mag_dataflash(dfl: _DataFlash, compass: int | None, info: dict) -> tuple:
    """The chosen compass's MAG rows: (time, logged, ofs, mot, instance, available)."""
    names = dfl.names()
    per_instance = {}
    if "MAG" in names:
        rec = dfl.records("MAG")
        if "I" in rec.dtype.names:
            inst = rec["I"].astype(int)
            for i in np.unique(inst):
                per_instance[int(i)] = ("MAG", rec[inst == i])
        else:
            per_instance[0] = ("MAG", rec)
    for i, name in ((1, "MAG2"), (2, "MAG3")):  # older firmware: one message name per compass
        if name in names and i not in per_instance:
            per_instance[i] = (name, dfl.records(name))
    available = sorted(per_instance)
    if not available:
        raise IngestError("has no magnetometer messages (MAG): it cannot be a trial log", file=dfl.label,
                          hint="enable compass logging (LOG_BITMASK, 'COMPASS') on the vehicle")
    chosen = available[0] if compass is None else int(compass)
    if chosen not in per_instance:
        raise IngestError(f"has no compass instance {chosen}; the log has instance(s) "
                          f"{', '.join(map(str, available))}", file=dfl.label, hint="choose one with --compass N")
    msg, rec = per_instance[chosen]
    t = _time_us(dfl, rec, msg)
    logged = np.column_stack([dfl.column(rec, msg, f"Mag{a}") for a in "XYZ"])
    ofs = (np.column_stack([dfl.column(rec, msg, f"Ofs{a}") for a in "XYZ"])
           if "OfsX" in rec.dtype.names else None)
    mot = (np.column_stack([dfl.column(rec, msg, f"MO{a}") for a in "XYZ"])
           if "MOX" in rec.dtype.names else None)
    info["mag_message"] = msg
    if "Health" in rec.dtype.names:
        info["unhealthy_mag_rows"] = int((rec["Health"] == 0).sum())
    return t, logged, ofs, mot, chosen, available


def read_dataflash(path: Path, label: str, *, compass: int | None = None) -> Streams:
    """Extract the streams of a DataFlash log (see the module docstring for the mapping)."""
    dfl = _DataFlash(path, label)
    names = dfl.names()
    warnings: list = []
    info: dict = {"message_types": sorted(names), "tail_dropped_bytes": dfl.tail_dropped_bytes}
    if dfl.tail_dropped_bytes:
        _warn(warnings, "log_tail_dropped", f"the log ends inside its last message (the logger stopped mid-write): "
              f"its {dfl.tail_dropped_bytes} byte(s) were dropped")
    t_mag, logged, ofs, mot, chosen, available = _mag_dataflash(dfl, compass, info)
    info["compass_instance"], info["available_instances"] = chosen, available
    params, changed = dfl.params()

    if "ATT" not in names:
        raise IngestError("has no attitude messages (ATT): roll and pitch are required by the trial-log "
                          "contract", file=label, hint="enable attitude logging (LOG_BITMASK, 'ATTITUDE')")
    att = dfl.records("ATT")
    att_t = _time_us(dfl, att, "ATT")
    roll, pitch, yaw = (dfl.column(att, "ATT", f) for f in ("Roll", "Pitch", "Yaw"))

    nan0 = np.empty(0)
    gps_t = gps_fix = gps_lat = gps_lon = gps_speed = gps_course = nan0
    utc_offset, time_source = None, "none"
    if "GPS" in names:
        gps = dfl.records("GPS")
        if "I" in gps.dtype.names:  # the first GPS receiver
            gps = gps[gps["I"] == gps["I"].min()]
        gps_t = _time_us(dfl, gps, "GPS")
        gps_fix = gps["Status"].astype(float)
        gps_lat, gps_lon = dfl.column(gps, "GPS", "Lat"), dfl.column(gps, "GPS", "Lng")
        gps_speed, gps_course = dfl.column(gps, "GPS", "Spd"), dfl.column(gps, "GPS", "GCrs")
        if "GWk" in gps.dtype.names and "GMS" in gps.dtype.names:
            ok = (gps_fix >= GPS_FIX_3D) & (gps["GWk"] > 0)
            if ok.any():
                gps_s = GPS_EPOCH_S + gps["GWk"][ok].astype(float) * 604_800.0 + gps["GMS"][ok].astype(float) / 1e3
                gps_s -= _utc_leap(float(gps_s[0]))
                utc_offset = float(np.median(gps_s - gps_t[ok]))
                time_source = "gps_week_ms"

    depth_t, depth = nan0, nan0
    for msg, fld, sign in (("DPTH", "Depth", 1.0), ("CTUN", "Alt", -1.0), ("BAR2", "Alt", -1.0)):
        if msg in names:
            rec = dfl.records(msg)
            if fld in rec.dtype.names:
                depth_t, depth = _time_us(dfl, rec, msg), sign * dfl.column(rec, msg, fld)
                info["depth_source"] = f"{msg}.{fld}" + (" (depth = -altitude)" if sign < 0 else "")
                break
    else:
        if "BARO" in names:  # ArduSub's external depth sensor is the second barometer (I = 1) when fitted
            rec = dfl.records("BARO")
            inst = rec["I"].astype(int) if "I" in rec.dtype.names else np.zeros(len(rec), int)
            pick = 1 if (inst == 1).any() else int(inst.min())
            rec = rec[inst == pick]
            depth_t, depth = _time_us(dfl, rec, "BARO"), -dfl.column(rec, "BARO", "Alt")
            info["depth_source"] = f"BARO[{pick}].Alt (depth = -altitude)"

    if "MSG" in names:
        texts = [m.split(b"\0")[0].decode("ascii", "replace") for m in dfl.records("MSG")["Message"][:20]]
        firmware = next((t for t in texts if t.startswith(("ArduSub", "ArduCopter", "ArduRover", "ArduPlane",
                                                            "APM:"))), None)
        if firmware:
            info["firmware"] = firmware
    current_t, current = _current_dataflash(dfl, names, info)
    relevant = [n for n in changed if n.startswith("COMPASS_")]
    if relevant:
        _warn(warnings, "onboard_params_changed",
              f"compass parameters changed during the log ({', '.join(sorted(relevant))}); the values first "
              "logged are used to undo the onboard correction")
    return Streams(mag_t=t_mag, mag_logged=logged, mag_ofs=ofs, mag_mot=mot, att_t=att_t, roll=roll, pitch=pitch,
                   yaw=yaw, gps_t=gps_t, gps_fix=gps_fix, gps_lat=gps_lat, gps_lon=gps_lon, gps_speed=gps_speed,
                   gps_course=gps_course, depth_t=depth_t, depth=depth, params=params, utc_offset_s=utc_offset,
                   time_source=time_source, info=info, warnings=warnings, current_t=current_t, current=current)


def _current_dataflash(dfl: _DataFlash, names: set, info: dict) -> tuple[np.ndarray, np.ndarray]:
    """The first battery monitor's current: BAT.Curr, else CURR.Curr [A] on the boot clock [s]."""
    for msg in ("BAT", "CURR"):
        if msg not in names:
            continue
        rec = dfl.records(msg)
        if rec is None or len(rec) == 0 or "Curr" not in rec.dtype.names:
            continue
        if "I" in rec.dtype.names:  # several battery monitors: the first
            rec = rec[rec["I"] == rec["I"].min()]
        info["current_source"] = f"{msg}.Curr (first battery monitor) -> current_a [A]"
        return _time_us(dfl, rec, msg), dfl.column(rec, msg, "Curr").astype(float)
    return np.empty(0), np.empty(0)


def _current_on(t_src, values, t, max_gap_s: float) -> np.ndarray:
    """The current interpolated onto ``t``; the first and last values held up to ``max_gap_s``."""
    out = interpolate(t_src, values, t, max_gap_s)
    ok = np.isfinite(values) & np.isfinite(t_src)
    if ok.any():
        ts, vs = np.asarray(t_src)[ok], np.asarray(values)[ok]
        head = np.isnan(out) & (t < ts[0]) & (t >= ts[0] - max_gap_s)
        tail = np.isnan(out) & (t > ts[-1]) & (t <= ts[-1] + max_gap_s)
        out[head], out[tail] = vs[0], vs[-1]
    return out


# --------------------------------------------------------------------------------------------
# MAVLink telemetry log


_TLOG_TYPES = {"RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "ATTITUDE", "GPS_RAW_INT",
               "BATTERY_STATUS", "SYS_STATUS",
               "GLOBAL_POSITION_INT", "SYSTEM_TIME", "SENSOR_OFFSETS", "PARAM_VALUE", "HEARTBEAT", "STATUSTEXT"}


def _tlog_messages(path: Path, label: str, wanted: set[str]) -> tuple[dict[str, list], int]:
    """Messages of the ``wanted`` types, each with ``_timestamp`` = the ground station's receive
    time [s], and the bytes of a last record the file ends inside (dropped; 0 when none).

    The framing ([8-byte big-endian µs][MAVLink 1 or 2 packet]…) is walked here so that only the
    wanted messages are decoded, by pymavlink's own ``MAVLink.decode`` (which checks the CRC); a
    byte that is not a MAVLink start byte where a packet must begin or a failed CRC refuses the
    log with the byte offset. A file that ends inside its last record (the ground station stopped
    mid-write) loses that record; one that ends inside its first is refused as truncated.
    """
    # pymavlink's generated MAVLink 2 dialect (~0.2 s), for a telemetry .tlog alone: a .BIN needs only DFReader
    from pymavlink.dialects.v20 import ardupilotmega as dialect

    mav = dialect.MAVLink(None)
    ids = {getattr(dialect, f"MAVLINK_MSG_ID_{name}") for name in wanted}
    data = path.read_bytes()
    n, pos = len(data), 0
    rows: dict[str, list] = {name: [] for name in wanted}
    hint = "save the .tlog from the ground station again"
    while pos < n:
        if pos + 11 > n:  # not even the length fields of a packet: a cut record
            break
        magic = data[pos + 8]
        length = data[pos + 9]
        if magic == 0xFD:
            size = 12 + length + (13 if data[pos + 10] & 1 else 0)
            msgid = data[pos + 15] | (data[pos + 16] << 8) | (data[pos + 17] << 16) if pos + 18 <= n else -1
        elif magic == 0xFE:
            size = 8 + length
            msgid = data[pos + 13] if pos + 14 <= n else -1
        else:
            raise IngestError(f"is corrupt: byte {pos + 8} should start a MAVLink packet (0xFD or 0xFE) but is "
                              f"0x{magic:02X}", file=label, hint=hint)
        end = pos + 8 + size
        if end > n:
            break
        if msgid in ids:
            try:
                m = mav.decode(bytearray(data[pos + 8:end]))
            except Exception as e:  # pymavlink's MAVError: bad CRC, bad length
                raise IngestError(f"is corrupt: the MAVLink packet at byte {pos + 8} does not decode ({e})",
                                  file=label, hint=hint) from e
            m._timestamp = int.from_bytes(data[pos:pos + 8], "big") / 1e6
            rows[m.get_type()].append(m)
        pos = end
    if pos < n and pos == 0:
        raise IngestError(f"is truncated: it ends inside its first record, after {n} bytes", file=label,
                          code="log_truncated", hint=hint)
    return rows, n - pos


def read_tlog(path: Path, label: str, *, compass: int | None = None) -> Streams:
    """Extract the streams of a MAVLink telemetry log ([8-byte big-endian µs UTC][packet]…)."""
    rows, tail_dropped = _tlog_messages(path, label, _TLOG_TYPES)
    warnings: list = []
    info: dict = {"message_types": sorted(t for t, r in rows.items() if r), "tail_dropped_bytes": tail_dropped}
    if tail_dropped:
        _warn(warnings, "log_tail_dropped", f"the log ends inside its last record (the ground station stopped "
              f"mid-write): its {tail_dropped} byte(s) were dropped")

    available = sorted(i for i, types in TLOG_MAG_MESSAGES.items() if any(rows[t] for t in types))
    if not available:
        raise IngestError("has no magnetometer messages (RAW_IMU, SCALED_IMU2, SCALED_IMU3): it cannot be a "
                          "trial log", file=label, hint="stream RAW_SENSORS from the vehicle (SRn_RAW_SENS)")
    chosen = available[0] if compass is None else int(compass)
    if chosen not in available:
        raise IngestError(f"has no compass instance {chosen}; the log has instance(s) "
                          f"{', '.join(map(str, available))}", file=label, hint="choose one with --compass N")
    msg_name = next(t for t in TLOG_MAG_MESSAGES[chosen] if rows[t])
    mags = rows[msg_name]
    sysid = mags[0].get_srcSystem()
    if len({m.get_srcSystem() for m in mags}) > 1:
        _warn(warnings, "several_vehicles", f"{msg_name} comes from several system ids; only system {sysid} is read")

    def of(kind):
        return [m for m in rows[kind] if m.get_srcSystem() == sysid]

    mags = of(msg_name)
    if msg_name == "RAW_IMU":
        t_mag = np.array([m.time_usec for m in mags], dtype=np.float64) / 1e6
    else:
        t_mag = np.array([m.time_boot_ms for m in mags], dtype=np.float64) / 1e3
    logged = np.array([(m.xmag, m.ymag, m.zmag) for m in mags], dtype=np.float64)
    recv = np.array([m._timestamp for m in mags], dtype=np.float64)
    # Link latency is >= 0, so the lower envelope of receive - boot time is the clock offset; the 1st
    # percentile rather than the minimum, so a few damaged timestamps cannot move it.
    boot_to_recv = float(np.percentile(recv - t_mag, 1.0))
    info.update(compass_instance=chosen, available_instances=available, mag_message=msg_name, system_id=sysid)

    att = of("ATTITUDE")
    if not att:
        raise IngestError("has no ATTITUDE messages: roll and pitch are required by the trial-log contract",
                          file=label, hint="stream EXTRA1 from the vehicle (SRn_EXTRA1)")
    att_t = np.array([m.time_boot_ms for m in att], dtype=np.float64) / 1e3
    roll, pitch, yaw = (np.degrees(np.array([getattr(m, f) for m in att], dtype=np.float64))
                        for f in ("roll", "pitch", "yaw"))

    gps = of("GPS_RAW_INT")
    nan0 = np.empty(0)
    if gps:
        # GPS_RAW_INT.time_usec is the fix time on some firmware and 0 without a fix on others, so the
        # ground station's receive time, moved to the boot clock, is used.
        gps_t = np.array([m._timestamp for m in gps], dtype=np.float64) - boot_to_recv
        gps_fix = np.array([m.fix_type for m in gps], dtype=np.float64)
        gps_lat = np.array([m.lat for m in gps], dtype=np.float64) / 1e7
        gps_lon = np.array([m.lon for m in gps], dtype=np.float64) / 1e7
        vel = np.array([m.vel for m in gps], dtype=np.float64)
        cog = np.array([m.cog for m in gps], dtype=np.float64)
        gps_speed = np.where(vel == 65535, np.nan, vel / 100.0)  # cm/s, 65535 = unknown
        gps_course = np.where(cog == 65535, np.nan, cog / 100.0)  # cdeg, 65535 = unknown
    else:
        gps_t = gps_fix = gps_lat = gps_lon = gps_speed = gps_course = nan0

    gpi = of("GLOBAL_POSITION_INT")
    depth_t, depth = nan0, nan0
    if gpi:
        depth_t = np.array([m.time_boot_ms for m in gpi], dtype=np.float64) / 1e3
        depth = -np.array([m.relative_alt for m in gpi], dtype=np.float64) / 1000.0
        info["depth_source"] = "GLOBAL_POSITION_INT.relative_alt (depth = -relative altitude)"

    params: dict = {}
    for m in of("PARAM_VALUE"):
        pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode("ascii", "replace")
        params.setdefault(pid.rstrip("\0"), float(m.param_value))
    offsets_msgs = of("SENSOR_OFFSETS")
    names = _param_names(chosen)
    ofs = None
    if all(n in params for n in names["ofs"]):
        ofs = np.array([params[n] for n in names["ofs"]])
        info["offsets_source"] = "PARAM_VALUE " + "/".join(names["ofs"])
    elif chosen == 0 and offsets_msgs:
        first = offsets_msgs[0]
        ofs = np.array([first.mag_ofs_x, first.mag_ofs_y, first.mag_ofs_z], dtype=float)
        info["offsets_source"] = "SENSOR_OFFSETS.mag_ofs_x/y/z"
        if len({(m.mag_ofs_x, m.mag_ofs_y, m.mag_ofs_z) for m in offsets_msgs}) > 1:
            _warn(warnings, "onboard_params_changed", "SENSOR_OFFSETS changed during the log; the first is used")
    ofs_rows = None if ofs is None else np.broadcast_to(ofs, logged.shape)

    utc_offset, time_source = None, "ground_station_receive_time"
    st = [m for m in of("SYSTEM_TIME") if m.time_unix_usec > 0]
    if st:
        utc_offset = float(np.median([m.time_unix_usec / 1e6 - m.time_boot_ms / 1e3 for m in st]))
        time_source = "SYSTEM_TIME"
    else:
        utc_offset = boot_to_recv
    hb = of("HEARTBEAT")
    if hb:
        info["mav_type"] = int(hb[0].type)
    texts = [m.text for m in of("STATUSTEXT")[:20]]
    firmware = next((t for t in texts if t.startswith(("ArduSub", "ArduCopter", "ArduRover", "ArduPlane"))), None)
    if firmware:
        info["firmware"] = firmware
    current_t, current = np.empty(0), np.empty(0)
    bat = [m for m in of("BATTERY_STATUS") if getattr(m, "id", 0) == min(getattr(b, "id", 0)
                                                                            for b in of("BATTERY_STATUS"))]
    source = "BATTERY_STATUS.current_battery"
    if not bat:
        bat, source = of("SYS_STATUS"), "SYS_STATUS.current_battery"
    if bat:
        # No boot time in these messages: the receive time on the boot clock, as for GPS_RAW_INT.
        current_t = np.array([m._timestamp for m in bat], dtype=np.float64) - boot_to_recv
        ca = np.array([m.current_battery for m in bat], dtype=np.float64)
        current = np.where(ca < 0, np.nan, ca / 100.0)  # cA, -1 = unknown
        info["current_source"] = f"{source} (cA, -1 unknown) -> current_a [A]"
    # Telemetry carries no per-row motor compensation: it stays in the field if the vehicle applied it.
    return Streams(mag_t=t_mag, mag_logged=logged, mag_ofs=ofs_rows, mag_mot=None, att_t=att_t, roll=roll,
                   pitch=pitch, yaw=yaw, gps_t=gps_t, gps_fix=gps_fix, gps_lat=gps_lat, gps_lon=gps_lon,
                   gps_speed=gps_speed, gps_course=gps_course, depth_t=depth_t, depth=depth, params=params,
                   utc_offset_s=utc_offset, time_source=time_source, info=info, warnings=warnings,
                   current_t=current_t, current=current)


# --------------------------------------------------------------------------------------------
# From streams to the trial table


def _bracket(t_src: np.ndarray, t: np.ndarray, max_gap_s: float) -> np.ndarray:
    """True where ``t`` lies within the span of ``t_src`` and between two samples ≤ max_gap_s apart."""
    if t_src.size == 0:
        return np.zeros(t.shape, dtype=bool)
    j = np.searchsorted(t_src, t, side="right")
    inside = (t >= t_src[0]) & (t <= t_src[-1])
    lo = np.clip(j - 1, 0, t_src.size - 1)
    hi = np.clip(j, 0, t_src.size - 1)
    gap = np.where(t_src[lo] == t, 0.0, t_src[hi] - t_src[lo])
    return inside & (gap <= max_gap_s)


def interpolate(t_src, values, t, max_gap_s: float, *, angle: bool = False) -> np.ndarray:
    """Linear interpolation of a stream onto ``t``; NaN outside its span and across long gaps.

    t_src : (m,) increasing [s]; values : (m,); t : (n,) [s]; max_gap_s [s]; angle: interpolate
    after unwrapping (period 360 [deg]) so that 359° → 1° passes through 0°, not 180°.
    """
    t_src = np.asarray(t_src, dtype=float)
    values = np.asarray(values, dtype=float)
    if t_src.size == 0:
        return np.full(t.shape, np.nan)
    keep = np.isfinite(values) & np.isfinite(t_src)
    t_src, values = t_src[keep], values[keep]
    if t_src.size:
        keep = np.concatenate([[True], np.diff(t_src) > 0])  # interp needs increasing sample times
        t_src, values = t_src[keep], values[keep]
    if t_src.size == 0:
        return np.full(t.shape, np.nan)
    if angle:
        values = np.unwrap(values, period=360.0)
    out = np.interp(t, t_src, values)
    out[~_bracket(t_src, t, max_gap_s)] = np.nan
    return out


def _wrap180(a):
    return (a + 180.0) % 360.0 - 180.0


def yaw_span_deg(yaw_deg) -> float:
    """Width of the heading arc the samples cover: 360° minus the largest empty gap [deg]."""
    y = np.sort(np.mod(np.asarray(yaw_deg, dtype=float)[np.isfinite(yaw_deg)], 360.0))
    if y.size < 2:
        return 0.0
    gaps = np.diff(np.concatenate([y, [y[0] + 360.0]]))
    return float(360.0 - gaps.max())


def recover_raw(streams: Streams, params: dict, instance: int, warnings: list) -> tuple[np.ndarray, dict]:
    """Undo ArduPilot's onboard compass correction (module docstring, eq. B) [mG]."""
    names = _param_names(instance)
    logged = streams.mag_logged
    steps = []
    x = logged.copy()
    if streams.mag_mot is not None:
        x = x - streams.mag_mot
        steps.append("motor compensation (MAG.MOX/MOY/MOZ) subtracted")
    dia = [params.get(n) for n in names["dia"]]
    odi = [params.get(n) for n in names["odi"]]
    matrix = None
    if all(v is not None for v in dia) and any(v != 0 for v in dia):
        o = [v if v is not None else 0.0 for v in odi]
        matrix = np.array([[dia[0], o[0], o[1]], [o[0], dia[1], o[2]], [o[1], o[2], dia[2]]])
        if not np.allclose(matrix, np.eye(3)):
            x = np.linalg.solve(matrix, x.T).T
            steps.append(f"soft-iron matrix ({'/'.join(names['dia'])}, {'/'.join(names['odi'])}) inverted")
    scale = params.get(names["scale"])
    if scale is not None and SCALE_FACTOR_RANGE[0] <= scale <= SCALE_FACTOR_RANGE[1] and scale != 1.0:
        x = x / scale
        steps.append(f"scale {names['scale']} = {scale:g} divided out")
    if streams.mag_ofs is not None:
        x = x - streams.mag_ofs
        steps.append("onboard offsets subtracted (raw = corrected - offsets; ArduPilot adds them)")
        meaning = ("compass output in mG, body axes (x forward, y right, z down, after the board/compass "
                   "orientation), before ArduPilot's onboard offsets, scale, soft-iron matrix and motor "
                   "compensation: raw = (M^-1 (logged - mot)) / scale - offsets")
    else:
        meaning = ("the field as logged by ArduPilot in mG, body axes, AFTER its onboard corrections: the "
                   "onboard offsets were not in the log, so the sensor output could not be recovered and a fitted "
                   "bias is a residual on top of the onboard calibration")
        _warn(warnings, "onboard_offsets_unknown", "the log holds no compass offsets (COMPASS_OFS* parameters or "
              "SENSOR_OFFSETS); mag_* is the onboard-corrected field")
    if streams.mag_mot is None:
        mot_ct = params.get("COMPASS_MOTCT")
        if mot_ct is None or mot_ct != 0:
            meaning += ("; motor compensation, if the vehicle applied any (COMPASS_MOTCT"
                        f"{'' if mot_ct is None else ' = %g' % mot_ct}), is still included: telemetry does not carry it")
    detail = {"steps": steps, "matrix": None if matrix is None else matrix.tolist(), "scale": scale}
    return x, {"mag_meaning": meaning, "mag_reconstruction": detail}


def build_table(streams: Streams, label: str, *, start_time_s: float | None = None,
                file_mtime_s: float | None = None) -> tuple[pa.Table, dict]:
    """The docs/trial-log.md table on the magnetometer's time base, and the trial metadata."""
    warnings = list(streams.warnings)
    t = streams.mag_t
    keep = np.isfinite(t)
    if t.size:
        running = np.maximum.accumulate(np.where(np.isfinite(t), t, -np.inf))
        keep &= np.concatenate([[True], t[1:] > running[:-1]])
    dropped = int((~keep).sum())
    if dropped:
        _warn(warnings, "mag_time_not_increasing", f"{dropped} magnetometer sample(s) with a duplicate or "
              "non-increasing timestamp were dropped")
    t = t[keep]
    if t.size == 0:
        raise IngestError("has no magnetometer samples with a usable timestamp", file=label)
    instance = streams.info["compass_instance"]
    streams.mag_logged = streams.mag_logged[keep]
    streams.mag_ofs = None if streams.mag_ofs is None else streams.mag_ofs[keep]
    streams.mag_mot = None if streams.mag_mot is None else streams.mag_mot[keep]
    mag, recon = recover_raw(streams, streams.params, instance, warnings)

    gap = MAX_GAP_S
    roll = _wrap180(interpolate(streams.att_t, streams.roll, t, gap["attitude"], angle=True))
    pitch = interpolate(streams.att_t, streams.pitch, t, gap["attitude"])
    yaw = np.mod(interpolate(streams.att_t, streams.yaw, t, gap["attitude"], angle=True), 360.0)
    no_att = int(np.isnan(roll).sum())
    if no_att == t.size:
        raise IngestError("has no attitude (ATT/ATTITUDE) overlapping the magnetometer samples", file=label)
    if no_att:
        _warn(warnings, "attitude_gaps", f"{no_att} magnetometer sample(s) have no attitude within "
              f"{gap['attitude']:g} s; roll/pitch are empty there")

    n = t.size
    fix = streams.gps_fix >= GPS_FIX_3D
    gt = streams.gps_t[fix]
    valid = _bracket(gt, t, gap["gps"]) if gt.size else np.zeros(n, dtype=bool)
    lat = interpolate(gt, streams.gps_lat[fix], t, gap["gps"])
    lon = interpolate(gt, streams.gps_lon[fix], t, gap["gps"])
    speed = interpolate(gt, streams.gps_speed[fix], t, gap["gps"])
    course = np.mod(interpolate(gt, streams.gps_course[fix], t, gap["gps"], angle=True), 360.0)
    for arr in (lat, lon, speed, course):
        arr[~valid] = np.nan
    depth = interpolate(streams.depth_t, streams.depth, t, gap["depth"])
    current = None
    if streams.current_t.size:
        current = _current_on(streams.current_t, streams.current, t, gap["current"])
        holes = int(np.isnan(current).sum())
        if holes:
            _warn(warnings, "current_gaps", f"the battery current ({streams.info.get('current_source', '?')}) has "
                  f"no value within {gap['current']:g} s on {holes} magnetometer sample(s): current_a is left out "
                  "(the thruster-current compensation needs it on every row)")
            current = None

    missing = []
    if streams.gps_t.size == 0:
        missing.append("gps")
        _warn(warnings, "no_gps", "the log has no GPS messages: position, course and speed are empty "
              "(expected under water; a calibration needing a position or GPS course will refuse)")
    elif not valid.any():
        missing.append("gps_fix")
        _warn(warnings, "no_gps_fix", "the GPS never had a 3-D fix during the magnetometer samples: position, "
              "course and speed are empty (typical under water)")
    if streams.depth_t.size == 0:
        missing.append("depth")
    # Boot clock -> UTC.
    offset, source = streams.utc_offset_s, streams.time_source
    if offset is None and start_time_s is not None:
        offset, source = float(start_time_s) - float(t[0]), "caller_start_time"
    if offset is None:
        end = file_mtime_s if file_mtime_s is not None else _dt.datetime.now(_dt.timezone.utc).timestamp()
        offset, source = float(end) - float(t[-1]), "file_mtime_as_log_end"
        missing.append("absolute_time")
        _warn(warnings, "no_absolute_time", "the log has no GPS time: the file's modification time was taken "
              "as the end of the log, so the times are approximate (the date is what the reference field needs)")
    time_us = np.round((t + offset) * 1e6).astype(np.int64)
    if np.any(np.diff(time_us) <= 0):  # two samples closer than 1 µs after rounding
        ok = np.concatenate([[True], np.diff(time_us) > 0])
        time_us, mag, roll, pitch, yaw = time_us[ok], mag[ok], roll[ok], pitch[ok], yaw[ok]
        lat, lon, depth, valid, course, speed = lat[ok], lon[ok], depth[ok], valid[ok], course[ok], speed[ok]
        current = None if current is None else current[ok]
        dropped += int((~ok).sum())

    yaw_span = yaw_span_deg(yaw)
    if yaw_span < MIN_YAW_SPAN_DEG:
        _warn(warnings, "yaw_range_narrow", f"the heading covers only {yaw_span:.0f}° (a spin test needs the full "
              "circle); a sphere fit on this log will refuse for lack of excitation")
    finite = np.isfinite(roll) & np.isfinite(pitch)
    roll_range = float(np.ptp(roll[finite])) if finite.any() else 0.0
    pitch_range = float(np.ptp(pitch[finite])) if finite.any() else 0.0

    table = pa.table({
        "time": pa.array(time_us, type=pa.int64()).cast(TIME_TYPE),
        "mag_x": mag[:, 0], "mag_y": mag[:, 1], "mag_z": mag[:, 2],
        "roll_deg": roll, "pitch_deg": pitch, "lat_deg": lat, "lon_deg": lon, "depth_m": depth,
        "gps_valid": pa.array(valid, type=pa.bool_()),
        "gps_course_deg": course, "gps_speed_mps": speed, "yaw_deg": yaw,
    })
    table = pa.Table.from_arrays([pa.array(table.column(f.name).combine_chunks().to_numpy(zero_copy_only=False),
                                           type=f.type, from_pandas=True) if f.type == pa.float64()
                                  else table.column(f.name) for f in TRIAL_SCHEMA], schema=TRIAL_SCHEMA)
    if current is not None:
        table = table.append_column("current_a", pa.array(current, type=pa.float64()))
    ofs0 = None if streams.mag_ofs is None else [float(v) for v in streams.mag_ofs[0]]
    ofs_changed = bool(streams.mag_ofs is not None and np.ptp(streams.mag_ofs, axis=0).max() > 0)
    if ofs_changed:
        _warn(warnings, "onboard_offsets_changed", "the onboard compass offsets changed during the log (in-flight "
              "learning?); each row is corrected with its own logged offsets")
    compass_params = {k: v for k, v in sorted(streams.params.items()) if k.startswith("COMPASS_")}
    metadata = {
        "units_note": "mag_* in milligauss (1 mG = 100 nT)",
        "compass_instance": instance,
        "available_instances": streams.info["available_instances"],
        "onboard_offsets_mG": ofs0,
        "onboard_offsets_changed": ofs_changed,
        "onboard_bias_equivalent_mG": None if ofs0 is None else [-v for v in ofs0],
        "onboard_compass_params": compass_params,
        **recon,
        "time_source": source,
        "time_offset_s": offset,
        "time_alignment": ("time base = the magnetometer's timestamps; attitude, GPS and depth interpolated "
                           "linearly onto them (angles unwrapped), no extrapolation, NaN across gaps longer "
                           f"than {MAX_GAP_S} s; GPS only with a 3-D fix"),
        "dropped_mag_samples": dropped,
        "n_mag_samples": int(time_us.size),
        "yaw_span_deg": yaw_span,
        "roll_range_deg": roll_range,
        "pitch_range_deg": pitch_range,
        "median_logged_mG": float(np.median(np.linalg.norm(streams.mag_logged, axis=1))),
        "missing": missing,
        "warnings": warnings,
        **{k: v for k, v in streams.info.items() if k not in ("compass_instance", "available_instances")},
    }
    return table, metadata


# --------------------------------------------------------------------------------------------
# Entry point


def sniff(path: Path) -> str | None:
    """'dataflash', 'tlog' or None, from the first bytes."""
    with open(path, "rb") as f:
        head = f.read(9)
    if head[:2] == DATAFLASH_MAGIC:
        return "dataflash"
    if len(head) == 9 and head[8] in TLOG_MAGICS:
        return "tlog"
    return None


def read_log(path, *, fmt: str | None = None, compass: int | None = None, label: str | None = None,
             start_time_s: float | None = None) -> tuple[pa.Table, dict]:
    """Read a DataFlash or telemetry log as a docs/trial-log.md table and its metadata.

    path : the log; fmt : 'dataflash' or 'tlog' (default: told by content); compass : instance
    (0-based; default the first the log has); label : the name used in messages; start_time_s :
    UTC of the first magnetometer sample when the log has no GPS time [s since the epoch].
    Raises :class:`IngestError` when the log cannot be a trial.
    """
    path = Path(path)
    label = label or str(path)
    if compass is not None and (isinstance(compass, bool) or not isinstance(compass, (int, np.integer))
                                or compass < 0):
        raise IngestError(f"compass must be an instance number >= 0, got {compass!r}", file=label)
    try:
        size = path.stat().st_size
    except FileNotFoundError as e:
        raise IngestError("the file does not exist", file=label) from e
    if size == 0:
        raise IngestError("is empty", file=label)
    kind = fmt or sniff(path)
    if kind == "dataflash":
        if sniff(path) != "dataflash":
            raise IngestError("is not an ArduPilot DataFlash log (it does not start with the header bytes A3 95)",
                              file=label, hint="a text .log must be converted to .BIN")
        streams = read_dataflash(path, label, compass=compass)
        source_format = "ardupilot-dataflash"
    elif kind == "tlog":
        if sniff(path) != "tlog":
            raise IngestError("is not a MAVLink telemetry log (no MAVLink packet after the first 8-byte timestamp)",
                              file=label)
        streams = read_tlog(path, label, compass=compass)
        source_format = "mavlink-tlog"
    else:
        raise IngestError("is neither an ArduPilot DataFlash log nor a MAVLink telemetry log", file=label)
    table, metadata = build_table(streams, label, start_time_s=start_time_s, file_mtime_s=path.stat().st_mtime)
    return table, {"source_format": source_format, **metadata}


__all__ = ["read_log", "read_dataflash", "read_tlog", "build_table", "interpolate", "yaw_span_deg", "sniff",
           "recover_raw", "MAX_GAP_S", "GPS_FIX_3D", "MIN_YAW_SPAN_DEG", "Streams"]
