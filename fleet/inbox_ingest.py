"""The inbox's ingest: a trial log stored, or a refused file as an outcome (not an exception).

A file that breaks the trial-log contract (or belongs to another vehicle, or sits in a folder
whose name is no vehicle id) is the file's fault: the watcher records it in ``failed/`` and
goes on. Returned rather than raised, it makes no failed flow run and no traceback in
Prefect's log — only the watcher's one line. The refusal's text quotes the file's content
as short excerpts only (:func:`fleet.messages.safe_error_text`).

A whole log in ``<vehicle>/auto/`` (:data:`AUTO_FOLDER`, issue 24) is cut into its trials:
the windows :func:`storage.segmented.ingest_segments` proposes (spin test, out-and-back run,
survey legs), each ingested as a trial of its kind — the automatic processing after a mission,
no person cutting the log. A log in which no window is found is refused.

The flow ``inbox_ingest`` (:mod:`pipelines.flows`) runs :func:`ingest_or_refuse` as one task.

May import: storage, fleet, the standard library.
"""

from __future__ import annotations

import logging

from fleet.messages import safe_error_text
from storage.errors import ConflictError, IngestError, InvalidIdentifierError
from storage.formats import ingest_every_compass
from storage.segmented import ingest_segments
from storage.store import Store

#: The inbox folder (in place of a kind) whose whole logs are segmented into their trials.
AUTO_FOLDER = "auto"

#: Errors that are the file's (or its folder's) fault: refusals, never retried.
REFUSALS = (IngestError, ConflictError, InvalidIdentifierError)


def ingest_or_refuse(store: Store, path: str, vehicle_id: str, kind: str, source_name: str | None = None,
                     log: logging.Logger | logging.LoggerAdapter | None = None) -> dict:
    """The trial record as a dict, or ``{refused: message, error_type}`` for a refused file.

    An ArduPilot log makes one trial per compass (issue 17,
    :func:`storage.formats.ingest_every_compass`, as ``magcal ingest`` and the upload do): the
    first compass's record, with ``other_compasses`` (their records) when the log holds more."""
    try:
        if kind == AUTO_FOLDER:
            return _ingest_whole_log(store, path, vehicle_id, source_name)
        records = ingest_every_compass(store, path, vehicle_id=vehicle_id, kind=kind,
                                       source_name=source_name)
    except REFUSALS as e:
        message = safe_error_text(e)
        (log or logging.getLogger("magcal.inbox")).info("refused: %s", message)
        return {"refused": message, "error_type": type(e).__name__}
    first = records[0].to_dict()
    if len(records) > 1:
        first["other_compasses"] = [r.to_dict() for r in records[1:]]
    return first


def _ingest_whole_log(store, path: str, vehicle_id: str, source_name: str | None) -> dict:
    """The first window's trial record, with ``segments`` (each window: kind, edges, its trials)
    and ``more_trials`` (the records of every other trial the windows made, in time order)."""
    segmentation, done = ingest_segments(store, path, vehicle_id=vehicle_id, source_name=source_name)
    if not done:
        raise IngestError(f"no spin test, out-and-back run or survey legs found ({len(segmentation.legs)} straight "
                          f"legs; heading from {segmentation.heading_source}): nothing stored",
                          file=source_name or path, hint="put it in a kind folder to ingest it whole")
    trials = [record.to_dict() for item in done for record in item.trials]
    first = trials[0]
    first["segments"] = [{"kind": item.segment.kind, "start_s": item.segment.start_s, "end_s": item.segment.end_s,
                          "why": item.segment.why, "trial_ids": [r.trial_id for r in item.trials]} for item in done]
    first["more_trials"] = trials[1:]
    return first


__all__ = ["ingest_or_refuse", "AUTO_FOLDER", "REFUSALS"]
