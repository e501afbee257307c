"""The inbox watcher: a log dropped at ``DIR/<vehicle_id>/<kind>/<name>`` is processed once.

A file has landed when its size and modification time are the same on two polls (a writer
still copying it changes them); names ending in ``.part`` or starting with ``.`` are ignored,
so an uploader may write ``x.csv.part`` and rename it. Each landed file is ingested (the
``ingest_trial`` flow), then ``process_trial`` runs for the new trials — after the whole batch
is ingested, so a spin test, out-and-back and validation dropped together make one calibration
— and the file is moved to ``processed/`` or ``failed/`` beside it with ``<name>.result.json``
holding the outcome or the error. A bad file never stops the watcher. Polling only (no inotify).

May import: storage, pipelines, the standard library (prefect through the flows).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from calibration.trial import TRIAL_KINDS

SUFFIXES = (".csv", ".parquet", ".bin", ".tlog")
#: Compressed CSV logs, told by the whole ending (a ``.gz`` alone could be anything).
COMPRESSED_CSV_ENDINGS = (".csv.gz", ".csv.zst")
DONE_FOLDERS = ("processed", "failed")


@dataclass(frozen=True)
class Landed:
    path: Path
    vehicle_id: str
    kind: str


def candidates(inbox: Path) -> list[Path]:
    """Files at ``inbox/<vehicle>/<kind>/<name>`` (not in processed/ or failed/), oldest first."""
    found = []
    for vehicle_dir in sorted(p for p in inbox.iterdir() if p.is_dir() and not p.name.startswith(".")):
        for kind_dir in sorted(p for p in vehicle_dir.iterdir() if p.is_dir() and not p.name.startswith(".")):
            for f in kind_dir.iterdir():
                if f.is_file() and not f.name.startswith(".") and not f.name.endswith((".part", ".result.json")):
                    found.append(f)
    return sorted(found, key=lambda p: (p.stat().st_mtime, str(p)))


def _signature(path: Path):
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return (st.st_size, st.st_mtime_ns)


def _move_aside(path: Path, folder: str, outcome: dict) -> dict:
    target_dir = path.parent / folder
    target_dir.mkdir(exist_ok=True)
    target = target_dir / path.name
    if target.exists():  # the same name dropped again: keep both
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S%f")
        target = target_dir / f"{path.stem}.{stamp}{path.suffix}"
    os.replace(path, target)
    outcome = dict(outcome, file=target.name, moved_to=str(target))
    sidecar = target.with_name(target.name + ".result.json")
    tmp = sidecar.with_name("." + sidecar.name + ".tmp")
    tmp.write_text(json.dumps(outcome, indent=1, default=str))
    os.replace(tmp, sidecar)
    return outcome


class InboxWatcher:
    """Polls an inbox folder and processes what lands in it (see the module's docstring).

    ``ingest`` and ``process`` are the flows (injectable for tests of the mechanics).
    """

    def __init__(self, inbox, home, *, interval_s: float = 2.0, ingest=None, process=None, echo=None):
        self.inbox = Path(inbox).expanduser().absolute()
        self.home = str(home)
        self.interval_s = float(interval_s)
        self._seen: dict[Path, tuple] = {}
        self._ingest = ingest
        self._process = process
        self.echo = echo or (lambda message: None)

    def _flows(self):
        if self._ingest is None or self._process is None:
            from pipelines.flows import ingest_trial
            from pipelines.processing import process_trial
            self._ingest = self._ingest or ingest_trial
            self._process = self._process or process_trial
        return self._ingest, self._process

    def landed(self) -> list[Path]:
        """Files whose size and mtime did not change since the previous poll."""
        if not self.inbox.is_dir():
            raise FileNotFoundError(f"inbox folder {self.inbox} does not exist")
        now = {p: _signature(p) for p in candidates(self.inbox)}
        ready = [p for p, sig in now.items() if sig is not None and self._seen.get(p) == sig]
        self._seen = {p: s for p, s in now.items() if p not in ready}
        return ready

    def process_batch(self, paths: list[Path]) -> list[dict]:
        """Ingest every file, then process the new trials; move each file aside with its outcome."""
        ingest, process = self._flows()
        results, pending = [], []
        for path in paths:
            vehicle_id, kind = path.parent.parent.name, path.parent.name
            base = {"source": str(path.relative_to(self.inbox)), "vehicle_id": vehicle_id, "kind": kind,
                    "at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
            try:
                if kind not in TRIAL_KINDS:
                    raise ValueError(f"folder {kind!r} is not a trial kind; use one of {', '.join(TRIAL_KINDS)}")
                if path.suffix.lower() not in SUFFIXES and not path.name.lower().endswith(COMPRESSED_CSV_ENDINGS):
                    raise ValueError(f"{path.name}: not a trial log "
                                     f"({', '.join(SUFFIXES + COMPRESSED_CSV_ENDINGS)} expected)")
                record = ingest(str(path), vehicle_id, kind, home=self.home, source_name=path.name)
            except Exception as e:  # the file's fault (or the store's): record it and go on
                outcome = dict(base, status="failed", error=_one_line(e), error_type=type(e).__name__)
                outcome = _move_aside(path, "failed", outcome)
                self.echo(f"failed     {base['source']}: {outcome['error']}")
                results.append(outcome)
                continue
            pending.append((path, dict(base, status="processed", trial_id=record["trial_id"],
                                       new_trial=bool(record["created"]), n_rows=record["n_rows"])))
        # Calibration sets before missions: a mission dropped with its vehicle's first set is then checked.
        pending.sort(key=lambda item: item[1]["kind"] == "mission")
        for path, outcome in pending:
            try:
                outcome["processing"] = process(outcome["trial_id"], home=self.home)
            except Exception as e:  # the trial is stored; its processing failed and says why
                outcome["processing_error"] = _one_line(e)
            outcome = _move_aside(path, "processed", outcome)
            self.echo(f"processed  {outcome['source']} → {outcome['trial_id']}: {_summary(outcome)}")
            results.append(outcome)
        return results

    def poll(self) -> list[dict]:
        ready = self.landed()
        return self.process_batch(ready) if ready else []

    def run_once(self, settle_s: float | None = None) -> list[dict]:
        """Process what is in the inbox now (two polls ``settle_s`` apart) and return."""
        self.landed()
        time.sleep(self.interval_s if settle_s is None else settle_s)
        return self.poll()

    def run(self, *, max_polls: int | None = None) -> int:
        """Poll until interrupted (or ``max_polls``); returns the number of files handled."""
        handled, polls = 0, 0
        while max_polls is None or polls < max_polls:
            polls += 1
            try:
                handled += len(self.poll())
            except FileNotFoundError:
                raise
            except Exception as e:  # never let one bad poll stop the watcher
                self.echo(f"poll failed: {_one_line(e)}")
            time.sleep(self.interval_s)
        return handled


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def _summary(outcome: dict) -> str:
    if "processing_error" in outcome:
        return f"processing failed: {outcome['processing_error']}"
    p = outcome.get("processing") or {}
    action = p.get("action", "?")
    if action == "calibrated":
        c = p["calibration"]
        return f"calibrated: version {c['version']} {c['status']}"
    if action == "drift_checked":
        d = p["drift"]
        return "drift check " + ("FLAGGED: " + "; ".join(d.get("reasons") or []) if d.get("flagged") else "ok")
    return f"{action}" + (f" ({p['reason']})" if p.get("reason") else "")


__all__ = ["InboxWatcher", "candidates", "SUFFIXES"]
