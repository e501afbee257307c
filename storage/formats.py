"""One entry point for every trial-log format: CSV, Parquet, ArduPilot DataFlash, MAVLink telemetry.

The CLI (``magcal ingest FILE --compass N``) and the upload endpoint call :func:`ingest_path`;
CSV and Parquet go to :meth:`storage.repositories.trials.TrialRepository.ingest_file` unchanged, ArduPilot logs are read by
:mod:`storage.mavlink` and stored with :meth:`storage.repositories.trials.TrialRepository.ingest_table`, the trial id coming
from the SHA-256 of the original file so the same log ingested twice is one trial.

The format is told by the first bytes (DataFlash starts with ``A3 95``; a telemetry log has a
MAVLink start byte ``FD`` or ``FE`` after its first 8-byte timestamp), then by the extension
(``.bin``, ``.log`` → DataFlash; ``.tlog`` → telemetry), so an upload saved under a temporary
name is recognised too.

May import: storage, calibration (constants), pyarrow, numpy, the standard library.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pyarrow as pa

from calibration.trial import TRIAL_KINDS
from storage.errors import IngestError, StoreError
from storage.log_options import LogOptions, iso_us
from storage.mavlink import read_log, sniff
from storage.paths import check_vehicle_id
from storage.sensors import ardupilot_sensor_id, check_sensor_id
from storage.units import parse_units

#: Units of the magnetometer in every ArduPilot log [mG].
ARDUPILOT_UNITS = "mG"

DATAFLASH_SUFFIXES = (".bin", ".log")
TLOG_SUFFIXES = (".tlog",)


def detect_format(path, name: str | None = None) -> str:
    """'dataflash', 'tlog' or 'table' (CSV/Parquet, left to the store) for a file.

    path : the file; name : the name the user knows it by (an upload's filename), for the extension.
    """
    path = Path(path)
    try:
        kind = sniff(path)
    except FileNotFoundError as e:
        raise IngestError("the file does not exist", file=name or str(path)) from e
    except IsADirectoryError as e:
        raise IngestError("is a folder, not a file", file=name or str(path)) from e
    if kind is not None:
        return kind
    suffix = Path(name or path.name).suffix.lower()
    if suffix in DATAFLASH_SUFFIXES:
        return "dataflash"
    if suffix in TLOG_SUFFIXES:
        return "tlog"
    return "table"


def read_log_table(path, *, compass: int | None = None, source_name: str | None = None,
                   start_time=None) -> tuple[pa.Table, dict]:
    """A DataFlash or telemetry log as a docs/trial-log.md table (canonical schema) and its metadata.

    compass : instance, 0-based (default the first); start_time : UTC of the first magnetometer
    sample for a log without GPS time (datetime or Unix seconds). Raises :class:`IngestError`.
    """
    path = Path(path)
    label = source_name or str(path)
    kind = detect_format(path, source_name)
    if kind == "table":
        raise IngestError("is neither an ArduPilot DataFlash (.BIN) nor a MAVLink telemetry (.tlog) log",
                          file=label)
    return read_log(path, fmt=kind, compass=compass, label=label, start_time_s=_epoch_s(start_time))


def _epoch_s(value) -> float | None:
    if value is None:
        return None
    if hasattr(value, "timestamp"):
        return float(value.timestamp())
    return float(value)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _dataflash_options(options: LogOptions | None, start_time):
    """An ArduPilot log's ``--start`` goes to the reader (its boot clock → UTC when the log has no
    GPS time); the rest (site, window) to the store, on the UTC times the reader gives."""
    if options is None:
        return None, start_time
    if options.start_us is not None:
        start_time = options.start_us / 1e6
    return LogOptions(site=options.site, since=options.since, until=options.until), start_time


def _refuse_start_beside_gps_time(metadata: dict, options: LogOptions | None, label: str) -> None:
    if options is not None and options.start_us is not None and metadata.get("time_source") != "caller_start_time":
        raise IngestError(f"--start {iso_us(options.start_us)} is for a log without GPS time; this log's clock "
                          f"is set from {metadata.get('time_source')}", file=label, hint="leave out --start")


def ingest_path(store, path, *, vehicle_id: str, kind: str, units: str | None = None, compass: int | None = None,
                source_name: str | None = None, start_time=None, sensor: str | None = None,
                options: LogOptions | None = None):
    """Ingest a trial log of any supported format; returns the store's :class:`TrialRecord`.

    Parameters
    ----------
    store : storage.Store
    path : the file (a CLI argument or an upload's temporary file)
    vehicle_id : the vehicle the log belongs to
    kind : one of ``calibration.trial.TRIAL_KINDS``
    units : units of mag_x/y/z of a CSV/Parquet log (``counts`` — the default —, ``counts:<sensor>``,
        ``nT``, ``uT``/``µT``, ``mG``, ``G``; :mod:`storage.units`); for an ArduPilot log only
        ``None`` or ``"mG"`` (DataFlash and telemetry logs are in mG, and recorded so)
    compass : compass instance of an ArduPilot log, 0-based (``--compass N``; default the first)
    source_name : the name the user knows the file by (an upload's filename); also used for the
        extension when the content does not tell the format
    options : site, start of a boot clock and window given by the caller (:mod:`storage.log_options`;
        ``--site``, ``--start``, ``--since``/``--until``, issue 24)
    start_time : UTC of the first magnetometer sample, for a DataFlash log without GPS time
        (datetime or Unix seconds); otherwise the file's modification time is taken as the log's end
    sensor : the magnetometer's id (``--sensor ID``, issue 17), kept as ``metadata.sensor_id``;
        for an ArduPilot log by default the chosen compass's ``COMPASS_DEV_ID``
        (:func:`storage.sensors.ardupilot_sensor_id`)

    Raises :class:`IngestError` (nothing stored) or :class:`StoreError`.
    """
    path = Path(path)
    label = source_name or str(path)
    check_vehicle_id(vehicle_id)
    if kind not in TRIAL_KINDS:
        raise StoreError(f"trial kind must be one of {', '.join(TRIAL_KINDS)}, got {kind!r}")
    parsed = None if units is None else parse_units(units)  # refused before any reading
    if sensor is not None:
        check_sensor_id(sensor)
    fmt = detect_format(path, source_name)
    if fmt == "table":
        if compass is not None:
            raise IngestError("--compass applies only to ArduPilot .BIN and .tlog logs, not to a CSV or Parquet "
                              "trial log", file=label)
        return store.trials.ingest_file(path, vehicle_id=vehicle_id, kind=kind, units=units, source_name=source_name,
                                 metadata=None if sensor is None else {"sensor_id": sensor}, options=options)
    if parsed is not None and str(parsed) != ARDUPILOT_UNITS:
        raise IngestError(f"an ArduPilot log's magnetometer is in {ARDUPILOT_UNITS}, not {units!r}", file=label,
                          hint="leave out --units")
    table_options, start_time = _dataflash_options(options, start_time)
    table, metadata = read_log(path, fmt=fmt, compass=compass, label=label, start_time_s=_epoch_s(start_time))
    _refuse_start_beside_gps_time(metadata, options, label)
    metadata["source_file_sha256"] = content_hash = _sha256(path)
    metadata["source_bytes"] = os.path.getsize(path)
    metadata["sensor_id"] = sensor or ardupilot_sensor_id(metadata.get("onboard_compass_params") or {},
                                                          int(metadata.get("compass_instance") or 0))
    if options is not None and options.start_us is not None:
        content_hash = _start_hash(content_hash, options.start_us)
    return store.trials.ingest_table(table, vehicle_id=vehicle_id, kind=kind, units=ARDUPILOT_UNITS,
                              source_name=source_name or path.name, content_hash=content_hash, metadata=metadata,
                              options=table_options)


def _start_hash(file_hash: str, start_us: int) -> str:
    """The content hash of a log put on UTC by ``--start``: another start is another trial."""
    return hashlib.sha256(f"{file_hash}#start={start_us}".encode()).hexdigest()


def _compass_hash(file_hash: str, instance: int) -> str:
    """The content hash of compass ``instance`` (≥ 1) of a log: one trial per compass, each
    found again when the same log is ingested again."""
    return hashlib.sha256(f"{file_hash}#compass{instance}".encode()).hexdigest()


def ingest_every_compass(store, path, *, vehicle_id: str, kind: str, units: str | None = None,
                         source_name: str | None = None, start_time=None, options: LogOptions | None = None) -> list:
    """Ingest an ArduPilot log as one trial per compass it holds (issue 17), each with its
    sensor id from ``COMPASS_DEV_ID`` / ``_DEV_ID2`` / ``_DEV_ID3``; returns their TrialRecords,
    instance 0 first. A CSV/Parquet log is one trial (:func:`ingest_path`)."""
    path = Path(path)
    if detect_format(path, source_name) == "table":
        return [ingest_path(store, path, vehicle_id=vehicle_id, kind=kind, units=units, source_name=source_name,
                            start_time=start_time, options=options)]
    first = ingest_path(store, path, vehicle_id=vehicle_id, kind=kind, units=units, source_name=source_name,
                        start_time=start_time, options=options)
    table_options, start_time = _dataflash_options(options, start_time)
    records = [first]
    label = source_name or str(path)
    instances = first.metadata.get("available_instances") or [first.metadata.get("compass_instance", 0)]
    for instance in instances:
        if instance == first.metadata.get("compass_instance"):
            continue
        table, metadata = read_log(path, compass=int(instance), label=label, start_time_s=_epoch_s(start_time))
        file_hash = _sha256(path)
        if options is not None and options.start_us is not None:
            file_hash = _start_hash(file_hash, options.start_us)
        metadata.update(source_file_sha256=file_hash, source_bytes=os.path.getsize(path))
        metadata["sensor_id"] = ardupilot_sensor_id(metadata.get("onboard_compass_params") or {}, int(instance))
        records.append(store.trials.ingest_table(table, vehicle_id=vehicle_id, kind=kind, units=ARDUPILOT_UNITS,
                                          source_name=f"{source_name or path.name} (compass {instance})",
                                          content_hash=_compass_hash(file_hash, int(instance)), metadata=metadata,
                                          options=table_options))
    return records


__all__ = ["ingest_path", "ingest_every_compass", "read_log_table", "detect_format", "ARDUPILOT_UNITS"]
