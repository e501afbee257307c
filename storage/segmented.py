"""A whole log cut into its trials: read it whole, propose its windows, ingest each (issue 24, item 6).

:func:`read_whole_log` reads any supported log (CSV, Parquet, ArduPilot .BIN/.tlog) through the
same checks as an ingest (:func:`storage.ingest.stage_file` / :func:`storage.ingest.stage_table`,
with the caller's ``--site``/``--start``) into a :class:`calibration.trial.TrialData`, staged in a
private temporary folder and stored nowhere; :func:`propose_segments` runs
:func:`calibration.segments.find_segments` on it; :func:`ingest_segments` ingests each proposed
window as its own trial (``--since``/``--until`` set to the window's first and last sample), each
with its kind, through :func:`storage.formats.ingest_path` — the one ingest road — so ingesting
the same log again finds the same trials. ``magcal segments``, ``magcal ingest --segments`` and
the inbox's ``<vehicle>/auto/`` folder call these.

May import: calibration, storage, pyarrow, numpy, the standard library.
"""

from __future__ import annotations

import dataclasses
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from calibration.segments import Segment, Segmentation, find_segments
from calibration.trial import TrialData
from storage.errors import IngestError
from storage.formats import ARDUPILOT_UNITS, detect_format, ingest_every_compass, ingest_path
from storage.atomic import temp_name
from storage.ingest import remove_tree, stage_file, stage_table
from storage.log_options import NO_OPTIONS, LogOptions, TimeBound
from storage.mavlink import read_log
from storage.schema import TRIAL_SCHEMA, trial_arrays


@dataclass(frozen=True)
class IngestedSegment:
    """A proposed window and the trials it was stored as (one per compass of an ArduPilot log)."""

    segment: Segment
    trials: tuple  # storage.TrialRecord, the chosen (or first) compass first


def read_whole_log(path, *, compass: int | None = None, options: LogOptions | None = None,
                   source_name: str | None = None, temp_dir=None) -> TrialData:
    """The whole log as checked arrays (mag in the log's own units), stored nowhere.

    ``options`` gives the site and the start of a boot clock (a window in it is ignored: the
    whole log is read). Raises :class:`storage.errors.IngestError` like an ingest would.
    """
    path = Path(path)
    label = source_name or str(path)
    options = NO_OPTIONS if options is None else LogOptions(site=options.site, start_us=options.start_us)
    fmt = detect_format(path, source_name)
    # In the store's tmp/ under a name that says who writes it (the store's recovery tidies a dead one's).
    staging = Path(tempfile.mkdtemp(prefix="magcal-segments-")) if temp_dir is None else \
        Path(temp_dir) / temp_name("segments")
    staging.mkdir(parents=True, exist_ok=True)
    try:
        if fmt == "table":
            if compass is not None:
                raise IngestError("--compass applies only to ArduPilot .BIN and .tlog logs, not to a CSV or Parquet "
                                  "trial log", file=label)
            staged = stage_file(path, label, staging, None, options)
        else:
            start_s = None if options.start_us is None else options.start_us / 1e6
            table, _ = read_log(path, fmt=fmt, compass=compass, label=label, start_time_s=start_s)
            staged = stage_table(table, label, staging, "0" * 64, None, LogOptions(site=options.site))
        table = pq.read_table(staged.data_file, schema=TRIAL_SCHEMA)
    finally:
        remove_tree(staging)
    columns = trial_arrays(table)
    site = None if staged.site_lat_deg is None else (staged.site_lat_deg, staged.site_lon_deg)
    units = ARDUPILOT_UNITS if fmt != "table" else "sensor units"
    return dataclasses.replace(TrialData.from_columns(columns, units=units, kind="mission", trial_id=label),
                               site_deg=site)


def propose_segments(path, *, compass: int | None = None, options: LogOptions | None = None,
                     source_name: str | None = None, temp_dir=None) -> Segmentation:
    """The trial windows :func:`calibration.segments.find_segments` finds in a whole log."""
    return find_segments(read_whole_log(path, compass=compass, options=options, source_name=source_name,
                                        temp_dir=temp_dir))


def segment_options(options: LogOptions | None, segment: Segment) -> LogOptions:
    """The caller's site and start, with the window of ``segment`` (its first and last sample)."""
    options = NO_OPTIONS if options is None else options
    return dataclasses.replace(options, since=TimeBound(utc_us=int(round(segment.start_s * 1e6))),
                               until=TimeBound(utc_us=int(round(segment.end_s * 1e6))))


def ingest_segments(store, path, *, vehicle_id: str, units: str | None = None, compass: int | None = None,
                    sensor: str | None = None, options: LogOptions | None = None,
                    source_name: str | None = None) -> tuple[Segmentation, list[IngestedSegment]]:
    """Propose the windows of a whole log and ingest each as a trial of its kind.

    An ArduPilot log without ``compass`` and ``sensor`` gives one trial per compass and window
    (:func:`storage.formats.ingest_every_compass`), as a plain ingest does. Returns the
    segmentation and what each window was stored as; a log in which nothing is found stores nothing.
    """
    path = Path(path)
    segmentation = propose_segments(path, compass=compass, options=options, source_name=source_name,
                                    temp_dir=store.home / "tmp")
    every_compass = compass is None and sensor is None and detect_format(path, source_name) != "table"
    done = []
    for segment in segmentation.segments:
        window = segment_options(options, segment)
        if every_compass:
            records = ingest_every_compass(store, path, vehicle_id=vehicle_id, kind=segment.kind, units=units,
                                           source_name=source_name, options=window)
        else:
            records = [ingest_path(store, path, vehicle_id=vehicle_id, kind=segment.kind, units=units, compass=compass,
                                   sensor=sensor, source_name=source_name, options=window)]
        done.append(IngestedSegment(segment, tuple(records)))
    return segmentation, done


__all__ = ["read_whole_log", "propose_segments", "ingest_segments", "segment_options", "IngestedSegment"]
