"""``magcal segments FILE`` and ``magcal ingest FILE --segments`` (issue 24, item 6).

``segments`` proposes the trial windows of a whole log (spin test, out-and-back run, survey legs:
:func:`calibration.segments.find_segments`) as a table, or JSON with ``--json``; it needs no store
and stores nothing. ``ingest --vehicle V --segments`` ingests each proposed window as its own
trial of its kind (:func:`storage.segmented.ingest_segments`).

The options that tell what a log does not say itself (``--site``, ``--start``, ``--since``,
``--until``) are declared in :func:`services.cli.parser.add_log_options`.

May import: calibration.segments, storage, services.cli (common, exits), the standard library.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

from calibration.segments import find_segments
from services.cli import common as cli_common
from services.cli.exits import EXIT_OK, PreconditionError
from storage.log_options import log_options
from storage.segmented import ingest_segments as store_segments
from storage.segmented import read_whole_log


def _iso(seconds: float) -> str:
    when = _dt.datetime.fromtimestamp(seconds, _dt.timezone.utc)
    return when.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def segment_rows(segmentation, t0_s: float | None) -> list[dict]:
    """The proposed windows as JSON-able rows (``since``/``until`` ready for ``ingest``)."""
    rows = []
    for s in segmentation.segments:
        rows.append({"kind": s.kind, "since": _iso(s.start_s), "until": _iso(s.end_s),
                     "start_offset_s": None if t0_s is None else round(s.start_s - t0_s, 1),
                     "duration_s": round(s.duration_s, 1), "yaw_coverage_deg": s.yaw_coverage_deg,
                     "roll_span_deg": round(s.roll_span_deg, 1), "pitch_span_deg": round(s.pitch_span_deg, 1),
                     "headings_deg": list(s.headings_deg), "why": s.why})
    return rows


def _table_text(rows: list[dict], legs, source: str) -> str:
    if not rows:
        return f"no spin test, out-and-back run or survey legs found ({len(legs)} straight legs; heading from {source})"
    head = f"{'kind':<13} {'since':<25} {'until':<25} {'duration':>9}  why"
    lines = [head] + [f"{r['kind']:<13} {r['since']:<25} {r['until']:<25} {r['duration_s']:>8.0f}s  {r['why']}"
                      for r in rows]
    lines.append(f"({len(legs)} straight legs; heading from {source})")
    return "\n".join(lines)


def cmd_segments(args, out) -> int:
    path = Path(args.file)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    options = log_options(args.site, args.start)
    trial = read_whole_log(path, compass=args.compass, options=options, source_name=path.name)
    segmentation = find_segments(trial)
    rows = segment_rows(segmentation, float(trial.time_s[0]))
    legs = [{"since": _iso(leg.start_s), "until": _iso(leg.end_s), "duration_s": round(leg.duration_s, 1),
             "heading_deg": leg.heading_deg} for leg in segmentation.legs]
    result = {"file": path.name, "first_sample": _iso(float(trial.time_s[0])),
              "last_sample": _iso(float(trial.time_s[-1])), "heading_source": segmentation.heading_source,
              "segments": rows, "legs": legs}
    out.result(result, _table_text(rows, legs, segmentation.heading_source))
    return EXIT_OK


def ingest_segments(args, out, options) -> int:
    """``magcal ingest FILE --vehicle V --segments``: every proposed window, each its own trial
    (the store is opened once the options are known to be right)."""
    if not args.segments:
        raise PreconditionError("--kind is required (calibration, out_and_back, validation or mission), or "
                                "--segments to ingest the windows `magcal segments` proposes")
    if args.kind is not None:
        raise PreconditionError("--segments gives each window its own kind: leave out --kind")
    if options.windowed:
        raise PreconditionError("--segments chooses the windows itself: leave out --since/--until")
    if args.process:
        raise PreconditionError("--segments with --process is not supported: drop the log in the inbox's "
                                "<vehicle>/auto/ folder to segment, ingest and process it")
    path = Path(args.file)
    store = cli_common.writable_store(args, out)
    new_vehicle = cli_common.vehicle_to_write(store, args.vehicle, new_vehicle=args.new_vehicle)
    out.status(f"segmenting {path} and ingesting its windows as trials of {args.vehicle}")
    segmentation, done = store_segments(store, path, vehicle_id=args.vehicle, units=args.units, compass=args.compass,
                                        sensor=args.sensor, options=options, source_name=path.name)
    if new_vehicle and done:
        out.note(new_vehicle)
    rows = segment_rows(segmentation, None)
    entries = []
    for row, item in zip(rows, done):
        entries.append(dict(row, trials=[r.to_dict() for r in item.trials]))
    lines = [f"{e['kind']:<13} {e['since']} – {e['until']}: " + ", ".join(
        f"trial {t['trial_id']} ({t['n_rows']} rows) " + ("stored" if t["created"] else "was already stored")
        for t in e["trials"]) for e in entries]
    text = "\n".join(lines) if lines else "no spin test, out-and-back run or survey legs found: nothing stored"
    out.result({"segments": entries}, text)
    return EXIT_OK


__all__ = ["cmd_segments", "ingest_segments", "segment_rows"]
