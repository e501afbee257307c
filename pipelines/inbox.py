"""The inbox watcher: a log dropped at ``DIR/<vehicle_id>/<kind>/<name>`` is processed once.

**When a file is taken.** A file has landed when its size, modification time and inode have not
changed for ``settle_s`` seconds (``MAGCAL_INBOX_SETTLE_S``, default 10 s) as seen by the
watcher's own polls. Names that writers use while writing — starting with ``.`` or ending in
``.part`` or ``.tmp`` — are ignored, so a writer that writes ``x.csv.part`` and renames it to
``x.csv`` is never seen half-written. A file that changed while it was being ingested or
processed was not complete: the trial just stored from it is taken back (while nothing uses
it), the file stays where it is and is taken again once it has settled.

**What happens to it.** Each landed file is ingested (the ``inbox_ingest`` flow), then
``process_trial`` runs for the new trials — after the whole batch is ingested, so a spin test,
out-and-back and validation dropped together make one calibration; for an ArduPilot log with
several compasses, for each compass's trial, each on its own sensor's set, a failure of one
not stopping the others (:func:`pipelines.flows.process_each_compass`) — and the file is moved to
``processed/`` or ``failed/`` beside it with ``<name>.result.json`` holding the outcome or the
error (a name too long for the result file's is shortened, the result saying the full name).

**A whole mission log** dropped at ``DIR/<vehicle_id>/auto/<name>`` (issue 24) is cut into the
trials it holds (spin test, out-and-back run, survey legs: :mod:`storage.segmented`), each window
ingested as a trial of its kind and all of them processed, in time order: the automatic
processing after each mission, from the raw log. Its result lists the windows (``segments``) and
every trial (``more_trials`` beyond the first).

**What is refused** (moved into ``failed/`` beside it, with a result, and logged): a symbolic
link anywhere in the inbox — a vehicle folder, a kind folder or a file — as the link itself,
never followed; a folder or a special file where a log is expected (``dir.csv``); a log at the
inbox root or in a vehicle folder instead of ``<vehicle_id>/<kind>/``; a file of another type;
anything named ``processed`` or ``failed`` that is not the watcher's folder (it would be in its
way). Every file is opened without following links, read through that descriptor, and moved
relative to folders opened the same way, so nothing outside the inbox is ever read or moved.
Errors quote a file's content only as a short, sanitised excerpt (:mod:`fleet.messages`).

A bad file never stops the watcher: a file removed mid-ingest, a name too long, a folder that
cannot be written are logged and left behind. ``stop()`` (the CLI's SIGTERM) ends it after the
file in hand. Polling only (no inotify).

May import: storage, pipelines, the standard library (prefect through the flows).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import stat
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from calibration.trial import TRIAL_KINDS
from config.settings import get_settings
from fleet.inbox_ingest import AUTO_FOLDER
from fleet.messages import safe_error_text
from pipelines.flows import inbox_ingest, process_each_compass, process_trial
from storage.discard import discard_new_trial
from storage.errors import StoreError
from storage.store import Store

SUFFIXES = (".csv", ".parquet", ".bin", ".tlog")
#: Compressed CSV logs, told by the whole ending (a ``.gz`` alone could be anything).
COMPRESSED_CSV_ENDINGS = (".csv.gz", ".csv.zst")
DONE_FOLDERS = ("processed", "failed")
#: Endings of names that writers use while writing (and names starting with ``.``): never taken.
WRITING_SUFFIXES = (".part", ".tmp")
RESULT_SUFFIX = ".result.json"
#: The mode of a result file: the watcher's user only.
RESULT_MODE = 0o600
#: Longest file name in a folder [bytes] (Linux's NAME_MAX).
NAME_MAX_BYTES = 255

_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
_FILE_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)


class InboxError(Exception):
    """Something about the inbox or a file in it; ``code`` is stable (recorded as ``error_code``)."""

    code = "inbox_error"


class InboxMissingError(InboxError, FileNotFoundError):
    """The inbox folder itself does not exist (or is not a folder)."""

    code = "inbox_missing"


class InboxRefusal(InboxError, ValueError):
    """A file or folder in the inbox that the watcher will not take, and why."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


class IngestRefused(InboxError, ValueError):
    """The ingest refused the file (the trial-log contract, another vehicle's file, a bad vehicle id)."""

    code = "refused"

    def __init__(self, message: str, error_type: str | None = None):
        super().__init__(message)
        self.error_type = error_type or "IngestError"


@dataclass(frozen=True)
class Found:
    """Something in the inbox: its path parts below the inbox, its lstat signature, and the
    refusal when it is refused on sight (else it is a file to ingest)."""

    parts: tuple[str, ...]
    signature: tuple
    refusal: InboxRefusal | None = None

    @property
    def source(self) -> str:
        return printable("/".join(self.parts))


def printable(text: str) -> str:
    """A name as it may appear in a log line (no control characters: a name cannot forge a line)."""
    return "".join(c if c.isprintable() else "?" for c in text)


def _signature(st: os.stat_result) -> tuple:
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def _is_writing_name(name: str) -> bool:
    return name.startswith(".") or name.lower().endswith(WRITING_SUFFIXES)


def _scandir(folder: Path) -> list[tuple[str, os.stat_result]]:
    """(name, lstat) of each entry of ``folder``, by name; entries that vanish meanwhile are left out."""
    out = []
    try:
        names = sorted(os.listdir(folder))
    except (FileNotFoundError, NotADirectoryError):
        return []
    for name in names:
        try:
            out.append((name, os.lstat(folder / name)))
        except FileNotFoundError:
            continue
    return out


def _link_refusal(parts: tuple[str, ...], what: str) -> InboxRefusal:
    return InboxRefusal("symlink", f"{printable('/'.join(parts))} is a symbolic link ({what}); links are not "
                                   "followed: copy the file or folder itself into the inbox")


def _unreadable(parts: tuple[str, ...], error: OSError) -> InboxRefusal:
    return InboxRefusal("unreadable", f"{printable('/'.join(parts))}: the watcher cannot list this folder "
                                      f"({error.strerror}); it is skipped until it changes: give the watcher's user "
                                      "read and search permission on it")


def _misplaced(parts: tuple[str, ...]) -> InboxRefusal:
    return InboxRefusal("misplaced", f"{printable('/'.join(parts))}: a log must be dropped at "
                                     "<vehicle_id>/<kind>/<name> inside the inbox, not here")


def _in_the_way(parts: tuple[str, ...]) -> InboxRefusal:
    return InboxRefusal("in_the_way", f"{printable('/'.join(parts))}: the name {parts[-1]!r} is kept for the "
                                      "watcher's own folder; this was moved into it")


def scan(inbox: Path) -> tuple[list[Found], list[Found]]:
    """What the inbox holds: (files to ingest at ``<vehicle>/<kind>/<name>``, things refused on
    sight), each oldest first; and nothing else is looked at (see the module's docstring).

    Stray files that are not logs (a README at the root) are neither taken nor refused.
    """
    inbox = Path(inbox)
    take, refuse = [], []

    def level(folder: Path, parts: tuple[str, ...], depth: int) -> None:
        try:
            entries = _scandir(folder)
        except OSError as e:
            if not parts:  # the inbox itself: every poll says so (the watcher's run loop)
                raise InboxError(f"inbox folder {folder} cannot be listed: {e.strerror}") from e
            try:
                signature = _signature(os.lstat(folder))
            except FileNotFoundError:
                return
            refuse.append(Found(parts, signature, _unreadable(parts, e)))
            return
        for name, st in entries:
            here = parts + (name,)
            if _is_writing_name(name) or (depth == 2 and name.endswith(RESULT_SUFFIX)):
                continue
            mode = st.st_mode
            if name in DONE_FOLDERS:
                if not stat.S_ISDIR(mode):
                    refuse.append(Found(here, _signature(st), _in_the_way(here)))
                continue
            if stat.S_ISLNK(mode):
                what = ("a vehicle folder", "a kind folder", "a log")[depth]
                refuse.append(Found(here, _signature(st), _link_refusal(here, what)))
            elif depth < 2 and stat.S_ISDIR(mode):
                level(folder / name, here, depth + 1)
            elif depth < 2:
                if stat.S_ISREG(mode) and name.lower().endswith(SUFFIXES + COMPRESSED_CSV_ENDINGS):
                    refuse.append(Found(here, _signature(st), _misplaced(here)))
            elif stat.S_ISDIR(mode):
                refuse.append(Found(here, _signature(st), InboxRefusal(
                    "not_a_file", f"{printable('/'.join(here))} is a folder, not a log file")))
            elif not stat.S_ISREG(mode):
                refuse.append(Found(here, _signature(st), InboxRefusal(
                    "not_a_file", f"{printable('/'.join(here))} is not a regular file (a pipe, socket or device)")))
            else:
                take.append(Found(here, _signature(st)))

    level(inbox, (), 0)
    order = (lambda f: (f.signature[3], f.parts))
    return sorted(take, key=order), sorted(refuse, key=order)


def candidates(inbox: Path) -> list[Path]:
    """Files at ``inbox/<vehicle>/<kind>/<name>`` to be ingested (not in processed/ or failed/), oldest first."""
    inbox = Path(inbox)
    return [inbox.joinpath(*f.parts) for f in scan(inbox)[0]]


def _fit_name(name: str, suffix: str, *, reserve: int = 0) -> str:
    """``name + suffix``, shortened (a ``~`` and 8 hex digits of the name's hash) when it would
    not fit in NAME_MAX_BYTES with ``reserve`` bytes to spare."""
    budget = NAME_MAX_BYTES - reserve - len(suffix.encode())
    if len(name.encode()) <= budget:
        return name + suffix
    tag = "~" + hashlib.sha256(name.encode("utf-8", "surrogateescape")).hexdigest()[:8]
    head = name.encode("utf-8", "surrogateescape")[: budget - len(tag)].decode("utf-8", "ignore")
    return head + tag + suffix


def result_name(name: str) -> str:
    """The result file's name for a file named ``name`` (its temporary ``.<result>.tmp`` fits too)."""
    return _fit_name(name, RESULT_SUFFIX, reserve=len(". .tmp") - 1)


def _exists(name: str, dir_fd: int) -> bool:
    try:
        os.stat(name, dir_fd=dir_fd, follow_symlinks=False)
        return True
    except FileNotFoundError:
        return False


def _now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


class InboxWatcher:
    """Polls an inbox folder and processes what lands in it (see the module's docstring).

    ``ingest`` and ``process`` are the flows (injectable for tests of the mechanics);
    ``settle_s`` [s] defaults to ``MAGCAL_INBOX_SETTLE_S``; ``echo`` receives each log line.
    """

    def __init__(self, inbox, home, *, interval_s: float = 2.0, settle_s: float | None = None, ingest=None,
                 process=None, echo=None):
        self.inbox = Path(inbox).expanduser().absolute()
        self.home = str(home)
        self.interval_s = float(interval_s)
        if settle_s is None:
            settle_s = get_settings().inbox_settle_s
        self.settle_s = float(settle_s)
        self._seen: dict[tuple, tuple] = {}      # parts → (signature, first seen [monotonic s])
        self._stuck: dict[tuple, tuple] = {}     # parts → signature: could not be moved; left until it changes
        self._noted: dict[tuple, tuple] = {}     # parts → signature of refusals already logged
        self._stop = threading.Event()
        self._ingest = ingest
        self._process = process
        self.echo = echo or (lambda message: None)

    # ---- control ------------------------------------------------------------------------

    def stop(self) -> None:
        """End :meth:`run` after the file in hand (safe to call from a signal handler)."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def _flows(self):
        if self._ingest is None or self._process is None:
            self._ingest = self._ingest or inbox_ingest
            self._process = self._process or process_trial
        return self._ingest, self._process

    # ---- what has landed ----------------------------------------------------------------

    def _scan(self) -> tuple[list[Found], list[Found]]:
        try:
            st = os.stat(self.inbox)
        except FileNotFoundError:
            st = None
        if st is None or not stat.S_ISDIR(st.st_mode):
            raise InboxMissingError(f"inbox folder {self.inbox} does not exist")
        take, refuse = scan(self.inbox)
        live = {f.parts for f in take} | {f.parts for f in refuse}
        for book in (self._stuck, self._noted):
            for parts in [p for p in book if p not in live]:
                del book[parts]
        take = [f for f in take if self._stuck.get(f.parts) != f.signature]
        refuse = [f for f in refuse if self._stuck.get(f.parts) != f.signature]
        return take, refuse

    def _settled(self, take: list[Found], now_s: float) -> tuple[list[Found], list[Found]]:
        """(files unchanged for settle_s, files still changing); updates what was seen."""
        ready, waiting, seen = [], [], {}
        for f in take:
            signature, first_s = self._seen.get(f.parts, (None, None))
            if signature != f.signature:
                first_s = now_s
            if now_s - first_s >= self.settle_s and signature == f.signature:
                ready.append(f)
            else:
                waiting.append(f)
                seen[f.parts] = (f.signature, first_s)
        self._seen = seen
        return ready, waiting

    def landed(self) -> list[Path]:
        """Files whose size, modification time and inode have not changed for settle_s."""
        ready, _ = self._settled(self._scan()[0], time.monotonic())
        return [self.inbox.joinpath(*f.parts) for f in ready]

    # ---- folders and moves (every folder opened without following links) ------------------

    def _open_folder(self, parts: tuple[str, ...]) -> int:
        fd = os.open(self.inbox, os.O_RDONLY | os.O_DIRECTORY | getattr(os, "O_CLOEXEC", 0))
        try:
            for part in parts:
                inner = os.open(part, _DIR_FLAGS, dir_fd=fd)
                os.close(fd)
                fd = inner
        except BaseException:
            os.close(fd)
            raise
        return fd

    def _done_folder(self, parent: tuple[str, ...], folder: str, results: list[dict]) -> int:
        """An fd of ``parent/folder`` (processed/ or failed/), made if needed; anything else of
        that name (a file, a link) is moved into the new ``failed/`` with a result of its own."""
        pfd = self._open_folder(parent)
        try:
            try:
                os.mkdir(folder, dir_fd=pfd)
            except FileExistsError:
                st = os.stat(folder, dir_fd=pfd, follow_symlinks=False)
                if not stat.S_ISDIR(st.st_mode):
                    aside = f".{folder}.in-the-way.{time.time_ns()}"
                    os.rename(folder, aside, src_dir_fd=pfd, dst_dir_fd=pfd)
                    os.mkdir(folder, dir_fd=pfd)
                    ffd = self._done_folder(parent, "failed", results)
                    try:
                        here = parent + (folder,)
                        refusal = _in_the_way(here)
                        outcome = self._outcome_base(here, status="failed")
                        outcome.update(error=str(refusal), error_code=refusal.code, error_type="InboxRefusal")
                        target = self._move(pfd, aside, ffd, wanted=folder)
                        results.append(self._write_result(ffd, target, parent + ("failed",), outcome))
                        self.echo(f"failed     {printable('/'.join(here))}: {outcome['error']}")
                    finally:
                        os.close(ffd)
            return os.open(folder, _DIR_FLAGS, dir_fd=pfd)
        finally:
            os.close(pfd)

    @staticmethod
    def _move(src_fd: int, name: str, dst_fd: int, wanted: str | None = None) -> str:
        """Move ``name`` (the entry itself, never what a link points to) into the folder of
        ``dst_fd`` under ``wanted`` (default ``name``) or, taken, a stamped name; returns it."""
        target = wanted or name
        if _exists(target, dst_fd):  # the same name dropped again: keep both
            stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S%f")
            stem, dot, suffix = target.rpartition(".") if "." in target.lstrip(".") else (target, "", "")
            target = _fit_name(f"{stem}.{stamp}", f"{dot}{suffix}")
        os.rename(name, target, src_dir_fd=src_fd, dst_dir_fd=dst_fd)
        return target

    def _write_result(self, dst_fd: int, target: str, dst_parts: tuple[str, ...], outcome: dict) -> dict:
        outcome = dict(outcome, file=printable(target), moved_to=str(self.inbox.joinpath(*dst_parts, target)))
        sidecar = result_name(target)
        if sidecar != target + RESULT_SUFFIX:
            outcome["result_file"] = sidecar
        tmp = f".{sidecar}.tmp"
        # 0600 like the rest of the store (issue 25 item 6): a result may say more than its file's name.
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, RESULT_MODE, dir_fd=dst_fd)
        os.fchmod(fd, RESULT_MODE)  # a temporary left by an earlier crash keeps its mode through O_TRUNC
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(outcome, indent=1, default=str))
        os.replace(tmp, sidecar, src_dir_fd=dst_fd, dst_dir_fd=dst_fd)
        return outcome

    def _move_aside(self, parts: tuple[str, ...], folder: str, outcome: dict, results: list[dict]) -> dict:
        """Move the entry at ``parts`` into ``folder`` beside it and write its result there."""
        parent, name = parts[:-1], parts[-1]
        dfd = self._done_folder(parent, folder, results)
        try:
            pfd = self._open_folder(parent)
            try:
                target = self._move(pfd, name, dfd)
            finally:
                os.close(pfd)
            return self._write_result(dfd, target, parent + (folder,), outcome)
        finally:
            os.close(dfd)

    def _leave_result(self, parts: tuple[str, ...], folder: str, outcome: dict, results: list[dict]) -> dict:
        """The result of an entry that is no longer there to move (removed mid-ingest)."""
        parent, name = parts[:-1], parts[-1]
        dfd = self._done_folder(parent, folder, results)
        try:
            outcome = self._write_result(dfd, name, parent + (folder,), outcome)
            outcome["moved_to"] = None
            return outcome
        finally:
            os.close(dfd)

    # ---- one batch ----------------------------------------------------------------------

    def _outcome_base(self, parts: tuple[str, ...], **extra) -> dict:
        vehicle_id = parts[0] if len(parts) > 1 else None
        kind = parts[1] if len(parts) > 2 else None
        return dict({"source": printable("/".join(parts)), "vehicle_id": vehicle_id, "kind": kind,
                     "at": _now_iso()}, **extra)

    def _refuse(self, found: Found, results: list[dict]) -> None:
        refusal = found.refusal
        if refusal.code == "in_the_way":  # moved into the folder that takes its name
            os.close(self._done_folder(found.parts[:-1], found.parts[-1], results))
            return
        if refusal.code == "unreadable":  # left where it is (a whole vehicle's folder, perhaps): said once
            outcome = self._outcome_base(found.parts, status="failed", error=str(refusal), error_code=refusal.code,
                                         error_type=type(refusal).__name__, moved_to=None)
            self.echo(f"skipped    {outcome['error']}")  # the message starts with the folder's name
            results.append(outcome)
            return
        outcome = self._outcome_base(found.parts, status="failed", error=str(refusal), error_code=refusal.code,
                                     error_type=type(refusal).__name__)
        outcome = self._move_aside(found.parts, "failed", outcome, results)
        self.echo(f"failed     {found.source}: {outcome['error']}")
        results.append(outcome)

    def _handle_trouble(self, found: Found, error: BaseException, results: list[dict]) -> None:
        """Anything unexpected with one entry: logged, a result left where one can be written,
        and the entry left alone until it changes (so that it does not jam every poll)."""
        message = safe_error_text(error)
        self.echo(f"could not handle {found.source}: {message}")
        self._stuck[found.parts] = found.signature
        outcome = self._outcome_base(found.parts, status="failed", error=message, error_type=type(error).__name__,
                                     error_code=getattr(error, "code", "unexpected"), moved_to=None)
        try:
            parent = found.parts[:-1]
            dfd = self._done_folder(parent, "failed", results)
            try:
                self._write_result(dfd, found.parts[-1], parent + ("failed",), outcome)
            finally:
                os.close(dfd)
        except Exception:  # nowhere to write it: the log line above is the record
            pass
        outcome["moved_to"] = None
        results.append(outcome)

    def _open_landed(self, found: Found) -> int:
        """A read-only fd of the landed file, opened without following a link."""
        kfd = self._open_folder(found.parts[:-1])
        try:
            fd = os.open(found.parts[-1], _FILE_FLAGS, dir_fd=kfd)
        finally:
            os.close(kfd)
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            os.close(fd)
            raise InboxRefusal("not_a_file", f"{found.source} is not a regular file")
        return fd

    def _path_signature(self, found: Found) -> tuple | None:
        try:
            kfd = self._open_folder(found.parts[:-1])
        except FileNotFoundError:
            return None
        try:
            return _signature(os.stat(found.parts[-1], dir_fd=kfd, follow_symlinks=False))
        except FileNotFoundError:
            return None
        finally:
            os.close(kfd)

    def _discard(self, record: dict) -> str:
        """Take back a trial just stored from a file that changed; says what was done."""
        if not record.get("created"):
            return f"its content was stored before as trial {record['trial_id']}, which is kept"
        try:
            discard_new_trial(Store.open(self.home), record["trial_id"], record["content_sha256"])
        except StoreError as e:
            return f"trial {record['trial_id']} is kept: {safe_error_text(e)}"
        return f"trial {record['trial_id']} was taken back"

    def _deferred(self, found: Found, why: str, record: dict | None, results: list[dict]) -> None:
        # every trial the file made: an ArduPilot log's other compasses too (issue 17)
        undone = "" if record is None else "".join("; " + self._discard(r) for r in [
            record, *record.get("other_compasses", []), *record.get("more_trials", [])])
        self._seen.pop(found.parts, None)
        outcome = self._outcome_base(found.parts, status="deferred", reason=why + undone,
                                     retry=f"taken again once it has not changed for {self.settle_s:g} s")
        self.echo(f"deferred   {found.source}: {outcome['reason']}; {outcome['retry']}")
        results.append(outcome)

    def process_batch(self, paths) -> list[dict]:
        """Ingest every file, then process the new trials; move each file aside with its outcome.

        ``paths`` are :class:`Found` entries (or paths of files inside the inbox). Returns one
        outcome per entry handled: status ``processed``, ``failed`` or ``deferred`` (it changed
        while being ingested or processed; left in place for a later poll).
        """
        entries = [p if isinstance(p, Found) else self._found(Path(p)) for p in paths]
        results: list[dict] = []
        pending, opened = [], []
        try:
            ingest = None
            for found in entries:
                if self.stopping:
                    break
                if found.refusal is not None:
                    try:
                        self._refuse(found, results)
                    except Exception as e:
                        self._handle_trouble(found, e, results)
                    continue
                if ingest is None:
                    ingest, process = self._flows()
                try:
                    item = self._ingest_one(found, ingest, results)
                except Exception as e:
                    self._handle_trouble(found, e, results)
                    continue
                if item is not None:
                    pending.append(item)
                    opened.append(item[1])
            # Calibration sets before missions: a mission dropped with its vehicle's first set is then checked.
            pending.sort(key=lambda item: item[2]["kind"] == "mission")
            for found, fd, outcome, record in pending:
                if self.stopping:
                    break
                try:
                    self._process_one(found, fd, outcome, record, process, results)
                except Exception as e:
                    self._handle_trouble(found, e, results)
        finally:
            for fd in opened:
                os.close(fd)
        return results

    def _found(self, path: Path) -> Found:
        parts = path.absolute().relative_to(self.inbox).parts
        return Found(tuple(parts), _signature(os.lstat(path)))

    def _ingest_one(self, found: Found, ingest, results: list[dict]):
        vehicle_id, kind = found.parts[0], found.parts[1]
        base = self._outcome_base(found.parts)
        try:
            if kind not in TRIAL_KINDS and kind != AUTO_FOLDER:
                raise InboxRefusal("not_a_trial_kind",
                                   f"folder {printable(kind)!r} is not a trial kind; use one of {', '.join(TRIAL_KINDS)} "
                                   f"(or {AUTO_FOLDER}/ for a whole log to be cut into its trials)")
            if not found.parts[-1].lower().endswith(SUFFIXES + COMPRESSED_CSV_ENDINGS):
                raise InboxRefusal("not_a_trial_log", f"{printable(found.parts[-1])}: not a trial log "
                                                      f"({', '.join(SUFFIXES + COMPRESSED_CSV_ENDINGS)} expected)")
            try:
                fd = self._open_landed(found)
            except FileNotFoundError as e:
                raise InboxRefusal("vanished", f"{found.source} was removed before it could be ingested") from e
            except OSError as e:
                if e.errno in (40, 20):  # ELOOP, ENOTDIR: a link appeared in its place
                    raise _link_refusal(found.parts, "it became one") from e
                raise
        except Exception as e:  # the file's fault: record it and go on
            return self._fail(found, base, e, results)
        try:
            before = _signature(os.fstat(fd))
            if before != found.signature:  # changed between the poll and the open
                os.close(fd)
                self._deferred(found, "it changed since the last poll", None, results)
                return None
            source = f"/proc/self/fd/{fd}" if os.path.isdir("/proc/self/fd") else str(self.inbox.joinpath(*found.parts))
            record = ingest(source, vehicle_id, kind, home=self.home, source_name=found.parts[-1])
            if "refused" in record:  # the inbox flow returns a refusal (no failed run, no traceback)
                raise IngestRefused(record["refused"], record.get("error_type"))
        except Exception as e:  # the file's fault (or the store's): record it and go on
            os.close(fd)
            return self._fail(found, base, e, results)
        except BaseException:
            os.close(fd)
            raise
        if _signature(os.fstat(fd)) != before:
            os.close(fd)
            self._deferred(found, "it changed while it was being ingested (still being written?)", record, results)
            return None
        outcome = dict(base, status="processed", trial_id=record["trial_id"], new_trial=bool(record["created"]),
                       n_rows=record["n_rows"])
        if record.get("other_compasses"):  # issue 17: one trial per compass of an ArduPilot log
            outcome["sensor_id"] = (record.get("metadata") or {}).get("sensor_id")
            outcome["other_compasses"] = [
                {"trial_id": r["trial_id"], "sensor_id": (r.get("metadata") or {}).get("sensor_id"),
                 "compass_instance": (r.get("metadata") or {}).get("compass_instance"), "new_trial": bool(r["created"])}
                for r in record["other_compasses"]]
        if record.get("segments"):  # issue 24: a whole log in auto/, cut into its trials
            outcome["segments"] = record["segments"]
            outcome["more_trials"] = [{"trial_id": r["trial_id"], "kind": r["kind"], "new_trial": bool(r["created"])}
                                      for r in record["more_trials"]]
        return found, fd, outcome, record

    def _fail(self, found: Found, base: dict, error: Exception, results: list[dict]) -> None:
        outcome = dict(base, status="failed", error=safe_error_text(error),
                       error_type=getattr(error, "error_type", type(error).__name__),
                       error_code=getattr(error, "code", None) or "refused")
        if getattr(error, "code", None) == "vanished":
            outcome = self._leave_result(found.parts, "failed", outcome, results)
        else:
            outcome = self._move_aside(found.parts, "failed", outcome, results)
        self.echo(f"failed     {found.source}: {outcome['error']}")
        results.append(outcome)

    def _process_one(self, found: Found, fd: int, outcome: dict, record: dict, process, results: list[dict]) -> None:
        # the trial is stored; a processing that failed says why (per compass of an ArduPilot log, issue 17)
        # an auto/ log's other windows too (issue 24): processed after the first, in time order
        others = (outcome.get("other_compasses") or []) + (outcome.get("more_trials") or [])
        done = process_each_compass([outcome["trial_id"], *(o["trial_id"] for o in others)], self.home, process)
        for entry, result in zip([outcome, *others], done):
            entry.update({k: v for k, v in result.items() if k in ("processing", "processing_error")})
        if _signature(os.fstat(fd)) != found.signature:
            self._deferred(found, "it changed while it was being processed (still being written?)", record, results)
            return
        now = self._path_signature(found)
        if now is None:  # removed meanwhile: the trial holds what it had; say so beside where it was
            outcome["warning"] = "the file was removed from the inbox while it was being ingested; the trial is stored"
            outcome = self._leave_result(found.parts, "processed", outcome, results)
        elif now != found.signature:  # replaced (a writer renamed a new version over it): that one comes next
            outcome["warning"] = "the file was replaced while it was being ingested; the new one is taken when settled"
            self.echo(f"processed  {outcome['source']} (its earlier content) → {outcome['trial_id']}; "
                      "a new file of that name is left for the next poll")
            results.append(outcome)
            return
        else:
            outcome = self._move_aside(found.parts, "processed", outcome, results)
        others = "".join(f" (+ compass {o['compass_instance']}, sensor {o['sensor_id']} → {o['trial_id']}: "
                         f"{_summary(o)})" for o in outcome.get("other_compasses") or [])
        others += "".join(f" (+ {o['kind']} → {o['trial_id']}: {_summary(o)})" for o in outcome.get("more_trials") or [])
        self.echo(f"processed  {outcome['source']} → {outcome['trial_id']}{others}: {_summary(outcome)}")
        results.append(outcome)

    # ---- polling ------------------------------------------------------------------------

    def poll(self) -> list[dict]:
        """One poll: refuse what is refused on sight, take what has settled."""
        take, refuse = self._scan()
        ready, _ = self._settled(take, time.monotonic())
        refuse = [f for f in refuse if self._noted.get(f.parts) != f.signature]
        for f in refuse:
            self._noted[f.parts] = f.signature
        return self.process_batch(refuse + ready) if (refuse or ready) else []

    def run_once(self, settle_s: float | None = None) -> list[dict]:
        """Process what is in the inbox now and return: files are watched for ``settle_s`` [s]
        (default the watcher's); one still changing is reported as ``deferred``."""
        if settle_s is not None:
            self.settle_s = float(settle_s)
        take, _ = self._scan()
        self._settled(take, time.monotonic())
        deadline = time.monotonic() + self.settle_s
        while not self.stopping and time.monotonic() < deadline:
            self._stop.wait(min(0.5, max(0.0, deadline - time.monotonic())))
        if self.stopping:
            return []
        try:
            results = self.poll()
        except (Exception, KeyboardInterrupt):
            raise
        except BaseException:  # a stop signal inside a flow (see run)
            if not self.stopping:
                raise
            return []
        handled = {r["source"] for r in results}
        for parts in self._seen:
            if printable("/".join(parts)) not in handled:
                results.append(self._outcome_base(parts, status="deferred",
                                                  reason=f"it changed within the last {self.settle_s:g} s "
                                                         "(still being written?)",
                                                  retry="taken by a later run once it has settled"))
        return results

    def run(self, *, max_polls: int | None = None) -> int:
        """Poll until stopped (or ``max_polls``); returns the number of files handled.

        Raises InboxMissingError when the inbox folder itself goes away; anything wrong with
        one file or one poll is logged and the watcher goes on. A stop signal that interrupts a
        flow (Prefect's TerminationSignal on SIGTERM, after :meth:`stop`) ends it quietly.
        """
        handled, polls = 0, 0
        try:
            while not self.stopping and (max_polls is None or polls < max_polls):
                polls += 1
                try:
                    handled += sum(r["status"] != "deferred" for r in self.poll())
                except InboxMissingError:
                    raise
                except Exception as e:  # never let one bad poll stop the watcher
                    self.echo(f"poll failed: {safe_error_text(e)}")
                if max_polls is None or polls < max_polls:
                    self._stop.wait(self.interval_s)
        except (Exception, KeyboardInterrupt):
            raise
        except BaseException:
            if not self.stopping:
                raise
        return handled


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
        return "drift check " + ("FLAGGED: " + "; ".join(r["message"] for r in d.get("reasons") or []) if d.get("flagged") else "ok")
    return f"{action}" + (f" ({p['reason']})" if p.get("reason") else "")


def _processing_failed(outcome: dict) -> bool:
    """The file's trial, or one of its other compasses' trials, was stored but not processed."""
    return "processing_error" in outcome or any("processing_error" in o for o in
                                                (outcome.get("other_compasses") or []) + (outcome.get("more_trials") or []))


def summary_counts(results: list[dict]) -> dict:
    """How many files were processed, failed (refused, or stored but their processing failed —
    any compass's, for an ArduPilot log) and deferred (still being written)."""
    failed = sum(r["status"] == "failed" or _processing_failed(r) for r in results)
    deferred = sum(r["status"] == "deferred" for r in results)
    return {"handled": len(results) - deferred, "processed": len(results) - deferred - failed, "failed": failed,
            "deferred": deferred}


__all__ = ["InboxWatcher", "InboxError", "InboxMissingError", "InboxRefusal", "Found", "candidates", "scan",
           "result_name", "summary_counts", "SUFFIXES", "WRITING_SUFFIXES"]
