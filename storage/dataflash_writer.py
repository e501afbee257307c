"""Write a trial as an ArduPilot DataFlash log (.BIN), for sample data (``magcal simulate``).

The file is what :mod:`storage.mavlink` reads back: self-describing FMT messages, then MSG
(firmware), PARM (the onboard compass offsets COMPASS_OFS_X/Y/Z), and per sample MAG (int16
milligauss, *after* the onboard offsets, as ArduPilot logs it: ``logged = raw + ofs``), ATT
(centi-degrees), GPS (status 3 with a fix, else 1; GPS week and milliseconds, so the reader
finds UTC) and CTUN (altitude = −depth), all on a boot clock that starts ``boot_s`` before
the trial. No FMTU/UNIT/MULT messages: the reader takes the format letters' own scales.

Only a trial in milligauss can be written (DataFlash MAG is mG); the int16 rounding of the log
(0.5 mG = 50 nT at worst) is the only change to the magnetometer values.

May import: numpy, the standard library.
"""

from __future__ import annotations

import os
import struct

import numpy as np

GPS_EPOCH_S = 315_964_800  # 1980-01-06T00:00:00Z in Unix seconds
GPS_MINUS_UTC_S = 18       # leap seconds since 2017-01-01

_STRUCT = {"b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d", "n": "4s",
           "N": "16s", "Z": "64s", "c": "h", "C": "H", "e": "i", "E": "I", "L": "i", "M": "b", "q": "q", "Q": "Q"}
_SCALE = {"c": 100, "C": 100, "e": 100, "E": 100, "L": 1e7}
_INTEGER = "bBhHiIqQMcCeEL"

#: (type, name, format, columns) of every message written.
MESSAGES = (
    (0x80, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns"),
    (64, "PARM", "QNff", "TimeUS,Name,Value,Default"),
    (65, "MAG", "QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S"),
    (66, "ATT", "QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF"),
    (67, "GPS", "QBBIHBcLLeffffB", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U"),
    (68, "CTUN", "Qffffffeccf", "TimeUS,ThI,ABst,ThO,ThH,DAlt,Alt,BAlt,DSAlt,SAlt,TAlt"),
    (69, "MSG", "QZ", "TimeUS,Message"),
)


class DataFlashError(ValueError):
    """A trial that cannot be written as a DataFlash log (code ``dataflash_unwritable``)."""

    code = "dataflash_unwritable"


def _structs() -> dict:
    return {name: (mtype, fmt, struct.Struct("<" + "".join(_STRUCT[c] for c in fmt)))
            for mtype, name, fmt, _ in MESSAGES}


def _record(structs: dict, name: str, *values) -> bytes:
    mtype, fmt, st = structs[name]
    packed = []
    for c, v in zip(fmt, values):
        if c in _SCALE:
            v = int(round(v * _SCALE[c]))
        elif c in _INTEGER:
            v = int(round(v))
        elif c in "nNZ":
            v = v.encode("ascii") if isinstance(v, str) else v
        packed.append(v)
    return bytes([0xA3, 0x95, mtype]) + st.pack(*packed)


def dataflash_bytes(trial, *, onboard_offsets_mG=(0.0, 0.0, 0.0), boot_s: float = 30.0,
                    firmware: str = "ArduSub V4.1.2 (magcal simulate)", gps_every: int = 1,
                    params: dict | None = None, extra_compasses: dict | None = None, gps: bool = True) -> bytes:
    """The DataFlash log of ``trial`` (a :class:`calibration.trial.TrialData` in mG).

    Parameters
    ----------
    trial : TrialData with ``units == "mG"``; its rows become MAG/ATT records, every
        ``gps_every``-th row also a GPS and a CTUN record
    onboard_offsets_mG : COMPASS_OFS_X/Y/Z the vehicle had [mG]; logged MAG = raw + offsets
    boot_s : time the vehicle had been up when the trial's first sample was taken [s]
    firmware : the firmware banner logged in MSG
    gps_every : GPS and depth records every this many samples [-]; 1 (the default) keeps the
        fix edges of the trial exactly (the reader needs a fix on both sides of a sample)
    params : more PARM records, name → value (for example ``{"COMPASS_DEV_ID": 97539}``)
    extra_compasses : instance (1 or 2) → (3,) offset added to the trial's field for that
        compass's MAG records (a second magnetometer with its own hard iron) [mG]
    gps : write GPS records (False: a log without GPS — a tethered ROV's — whose clock only
        counts from boot; its position and course are left out whatever the trial holds)
    """
    if trial.units != "mG":
        raise DataFlashError(f"a DataFlash log holds the compass in mG; the trial is in {trial.units!r}")
    if trial.n_samples < 2:
        raise DataFlashError(f"a trial needs at least 2 samples, got {trial.n_samples}")
    ofs = np.asarray(onboard_offsets_mG, dtype=float).reshape(3)
    logged = np.round(trial.mag + ofs)
    if np.abs(logged).max() > 32767:
        raise DataFlashError(f"the logged field reaches {np.abs(logged).max():.0f} mG, beyond the int16 of MAG")
    structs = _structs()
    out = bytearray()
    for mtype, name, fmt, columns in MESSAGES:
        size = structs[name][2].size + 3
        out += bytes([0xA3, 0x95, 0x80]) + struct.pack("<BB4s16s64s", mtype, size, name.encode(), fmt.encode(),
                                                        columns.encode())
    t0 = float(trial.time_s[0])
    us = np.round((trial.time_s - t0 + boot_s) * 1e6)
    out += _record(structs, "MSG", 0, firmware)
    for k, axis in enumerate("XYZ"):
        out += _record(structs, "PARM", 0, f"COMPASS_OFS_{axis}", float(ofs[k]), 0.0)
    for name, value in (params or {}).items():
        out += _record(structs, "PARM", 0, str(name), float(value), 0.0)
    course = np.nan_to_num(trial.gps_course_deg % 360.0)
    speed = np.nan_to_num(trial.gps_speed_mps)
    lat, lon = np.nan_to_num(trial.lat_deg), np.nan_to_num(trial.lon_deg)
    depth = np.nan_to_num(trial.depth_m)
    yaw = np.nan_to_num(trial.yaw_deg % 360.0)
    # Records in time order; MAG first at a shared instant, then ATT, GPS, CTUN.
    for i in range(trial.n_samples):
        t = us[i]
        out += _record(structs, "MAG", t, 0, *logged[i], *ofs, 0, 0, 0, 1, 0)
        for instance, extra in (extra_compasses or {}).items():
            out += _record(structs, "MAG", t, int(instance), *np.round(logged[i] + np.asarray(extra, dtype=float)),
                           0, 0, 0, 0, 0, 0, 1, 0)
        out += _record(structs, "ATT", t, 0, trial.roll_deg[i], 0, trial.pitch_deg[i], 0, yaw[i], 0, 0, 0)
        if i % gps_every == 0 or i == trial.n_samples - 1:
            if gps:
                fix = bool(trial.gps_valid[i])
                gps_s = float(trial.time_s[i]) + GPS_MINUS_UTC_S - GPS_EPOCH_S
                week, sec = divmod(gps_s, 604_800.0)
                out += _record(structs, "GPS", t, 0, 3 if fix else 1, round(sec * 1000), week, 12 if fix else 0,
                               0.8 if fix else 99.0, lat[i] if fix else 0.0, lon[i] if fix else 0.0, 0.0,
                               speed[i] if fix else 0.0, course[i] if fix else 0.0, 0.0, 0.0, 0)
            out += _record(structs, "CTUN", t, 0, 0, 0, 0, 0, -depth[i], 0, 0, 0, 0)
    return bytes(out)


def write_dataflash(path, trial, **options) -> int:
    """Write :func:`dataflash_bytes` of ``trial`` to ``path`` atomically; return the bytes written."""
    data = dataflash_bytes(trial, **options)
    path = os.fspath(path)
    tmp = f"{path}.part"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
    return len(data)


__all__ = ["write_dataflash", "dataflash_bytes", "DataFlashError"]
