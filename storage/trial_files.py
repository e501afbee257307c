"""Where trial Parquet files live: a local folder (default ``<home>/trials``) or any file system
pyarrow reaches by URL (``MAGCAL_TRIALS_URL``: a path, ``file:///…``, ``s3://bucket/prefix``).

Every read and write of a trial file goes through :class:`TrialFiles` (pyarrow's file system
layer, ``pyarrow.fs``), so the store, ``magcal store check`` / ``repair`` and the ``samples``
view agree on one layout and one commit protocol::

    <root>/vehicle=<id>/trial=<trial id>/part-0.parquet          a local folder
    <root>/vehicle=<id>/trial=<trial id>/part-<unique>.parquet   a file system without rename

The catalog's ``trials.data_path`` names a file relative to the store as it always did:
``trials/vehicle=…/trial=…`` (a folder holding ``part-0.parquet``) or, on an object store,
``trials/vehicle=…/trial=…/part-<unique>.parquet`` (the file itself); :meth:`TrialFiles.key`
is the one rule turning it into a key under the root.

Crash safety (README.md, "Scaling": trial files):

- **Local folder** (a path or ``file://``): as before — the trial is staged in ``<home>/tmp``,
  its folder renamed into the root carrying a ``.pending-<pid>@<host>`` marker, then the
  catalog row committed, then the marker removed. A folder whose marker's writer is dead and
  which has no row is removed when a store opens (:meth:`TrialFiles.remove_dead_pending`, which
  reads only the vehicle folders changed since an open found them settled: ``SETTLED_FILE``). When
  the root is on another file system than the home, the folder is first copied beside its
  final place under a temporary name, then renamed (the rename stays atomic).
- **Object store** (no atomic rename): the file is written once under a unique name, and the
  catalog row is the commit point: a trial exists when its row names its object. An object
  without a row (a writer killed between the upload and the commit) is never read; ``magcal
  store check`` reports it (``trial_file_without_row``) and ``magcal store repair`` catalogues
  it from its footer — or deletes nothing: you may delete it. Nothing is ever overwritten, so
  no reader can see half a file.

May import: pyarrow, storage.atomic, storage.errors, storage.ingest (names), the standard library.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import secrets
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from storage.atomic import PENDING_PREFIX, HOST, atomic_write_bytes, fsync_path, left_by_dead_writer, temp_name
from storage.errors import StoreError
from storage.ingest import DATA_FILE  # the one file of a trial folder on a local root

#: The environment variable naming where trial files live (see config.settings ``trials_url``).
TRIALS_URL_ENV = "MAGCAL_TRIALS_URL"
#: In a local root, beside the vehicle folders: each vehicle folder an open found settled (no
#: pending trial folder), by name, with its (inode, modification time in ns) then
#: (:meth:`TrialFiles.remove_dead_pending`).
SETTLED_FILE = ".settled-vehicle-folders.json"
#: A vehicle folder changed less than this long ago is not recorded as settled [ns].
SETTLED_AFTER_NS = 2_000_000_000
#: ``data_path`` values start with this (they were relative to the home before roots had URLs).
DATA_PATH_PREFIX = "trials/"


class TrialFilesError(StoreError):
    """The trials URL cannot be used (an unknown scheme, an unreachable file system)."""

    code = "trial_files_unusable"


def trials_url_from_env() -> str | None:
    return os.environ.get(TRIALS_URL_ENV, "").strip() or None


@dataclass(frozen=True)
class PlacedTrial:
    """A trial file put into the root but not committed yet: :meth:`settle` after the catalog
    row is committed, :meth:`discard` if the commit fails."""

    files: "TrialFiles"
    data_path: str
    marker: str | None = None  # local roots: the pending marker's name inside the trial folder

    def settle(self) -> None:
        if self.marker is not None:
            (self.files.local_root / self.files.folder_key(self.data_path) / self.marker).unlink(missing_ok=True)

    def discard(self) -> None:
        self.files.delete(self.data_path)


class TrialFiles:
    """The trial files of one store; see the module docstring.

    ``url`` (default ``MAGCAL_TRIALS_URL``, else ``<home>/trials``): a local path, a ``file://``
    URL, or any URL :func:`pyarrow.fs.FileSystem.from_uri` opens (``s3://bucket/prefix?region=…``).
    ``object_store`` forces the object-store protocol (unique names, the row as commit point) on
    any file system; by default a local root renames and every other one uses unique names.
    """

    def __init__(self, home: Path, url: str | None = None, *, object_store: bool | None = None):
        self.home = Path(home)
        url = url if url is not None else trials_url_from_env()
        self.url = url or str(self.home / "trials")
        parts = urlsplit(self.url)
        if parts.scheme in ("", "file") or len(parts.scheme) == 1:  # a path (a Windows drive letter too)
            root = Path(parts.path if parts.scheme == "file" else self.url).expanduser().absolute()
            try:
                root.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise TrialFilesError(f"cannot create the trials folder {root}: {e.strerror}; check "
                                      f"{TRIALS_URL_ENV}") from e
            self.local_root: Path | None = root
            self.fs = pafs.SubTreeFileSystem(str(root), pafs.LocalFileSystem())
        else:
            try:
                base, path = pafs.FileSystem.from_uri(self.url)
            except Exception as e:  # noqa: BLE001 — pyarrow raises ArrowInvalid / OSError by scheme
                raise TrialFilesError(f"{TRIALS_URL_ENV}={self._redacted()} cannot be opened ({e}); see "
                                      "README.md (Scaling) for the URLs and S3 settings it takes") from e
            self.local_root = None if not isinstance(base, pafs.LocalFileSystem) else Path(path)
            self.fs = pafs.SubTreeFileSystem(path, base)
        self.object_store = (self.local_root is None) if object_store is None else object_store

    # ---- names --------------------------------------------------------------------------

    def _redacted(self) -> str:
        parts = urlsplit(self.url)
        return parts._replace(query="…").geturl() if parts.query else self.url

    def describe(self) -> str:
        return str(self.local_root) if self.local_root is not None and not self.object_store else self._redacted()

    @staticmethod
    def folder_key(data_path: str) -> str:
        """The trial folder of ``data_path`` relative to the root (``vehicle=…/trial=…``)."""
        key = data_path.removeprefix(DATA_PATH_PREFIX)
        return key.rsplit("/", 1)[0] if key.endswith(".parquet") else key

    @staticmethod
    def key(data_path: str) -> str:
        """The trial file of a catalog ``data_path``, relative to the root (the one rule)."""
        key = data_path.removeprefix(DATA_PATH_PREFIX)
        return key if key.endswith(".parquet") else f"{key}/{DATA_FILE}"

    def local_path(self, data_path: str) -> Path | None:
        """The file on the local file system, or None on an object store."""
        return None if self.local_root is None else self.local_root / self.key(data_path)

    def location(self, data_path: str) -> str:
        """The file as a user (and DuckDB, on a local root) names it: a path, or root URL + key."""
        local = self.local_path(data_path)
        return str(local) if local is not None else self.url.split("?", 1)[0].rstrip("/") + "/" + self.key(data_path)

    # ---- reading ------------------------------------------------------------------------

    def exists(self, data_path: str) -> bool:
        return self.fs.get_file_info(self.key(data_path)).type == pafs.FileType.File

    def open_input(self, data_path: str):
        """A random-access file for pyarrow.parquet (``pq.read_table(files.open_input(p))``)."""
        return self.fs.open_input_file(self.key(data_path))

    def read_table(self, data_path: str, **kwargs):
        return pq.read_table(self.key(data_path), filesystem=self.fs, **kwargs)

    def sha256(self, data_path: str) -> str:
        h = hashlib.sha256()
        with self.fs.open_input_stream(self.key(data_path)) as f:
            while block := f.read(8 << 20):
                h.update(block)
        return h.hexdigest()

    def list_data_paths(self) -> list[str]:
        """Every trial file that is data, as catalog ``data_path`` values, sorted: on a local root
        the folders ``trials/vehicle=*/trial=*`` not carrying a live ingest's pending marker
        (without a file too: check reports it); on an object store every ``*.parquet`` object."""
        return sorted(p for p in self.list_data_files() if not self.in_flight(p))

    def list_data_files(self) -> dict[str, tuple[int, int] | None]:
        """Every trial folder (local root) or ``*.parquet`` object, as catalog ``data_path``
        values, with its file's (size [bytes], modification time [ns]) — None for a local trial
        folder without its data file (:meth:`list_vehicle_folders`, flattened)."""
        return {path: st for files in self.list_vehicle_folders().values() for path, st in files.items()}

    def list_vehicle_folders(self) -> dict[str, dict[str, tuple[int, int] | None]]:
        """:meth:`list_data_files` by vehicle folder (``vehicle=<id>`` → data path → stat). One
        stat per trial, no path objects (a fleet's store holds 100,000 of them); a folder a live
        ingest is still committing is listed too (ask :meth:`in_flight` of one the catalog does
        not know)."""
        if self.local_root is not None and not self.object_store:
            return self._list_local_folders()
        selector = pafs.FileSelector("", recursive=True, allow_not_found=True)
        found: dict[str, dict] = {}
        for info in self.fs.get_file_info(selector):
            parts = info.path.split("/")
            if (info.type == pafs.FileType.File and len(parts) == 3 and parts[0].startswith("vehicle=")
                    and parts[1].startswith("trial=") and parts[2].endswith(".parquet")):
                mtime_ns = info.mtime_ns if info.mtime_ns is not None else 0
                found.setdefault(parts[0], {})[DATA_PATH_PREFIX + info.path] = (int(info.size or 0), int(mtime_ns))
        return found

    def _list_local_folders(self) -> dict[str, dict[str, tuple[int, int] | None]]:
        found: dict[str, dict] = {}
        try:
            vehicles = [e for e in os.scandir(self.local_root) if e.name.startswith("vehicle=") and e.is_dir()]
        except FileNotFoundError:
            return found
        stat, data_file = os.stat, f"/{DATA_FILE}"
        for vehicle in vehicles:
            prefix = f"{DATA_PATH_PREFIX}{vehicle.name}/"
            files = found[vehicle.name] = {}
            # Each trial's file stat'ed relative to its vehicle folder (two path parts to resolve,
            # not seven): at 100,000 trials the stat calls are most of a store check.
            folder = os.open(vehicle.path, os.O_RDONLY | os.O_DIRECTORY)
            try:
                with os.scandir(folder) as trials:
                    for trial in trials:
                        if not (trial.name.startswith("trial=") and trial.is_dir()):
                            continue
                        try:
                            st = stat(trial.name + data_file, dir_fd=folder)
                            files[prefix + trial.name] = (st.st_size, st.st_mtime_ns)
                        except FileNotFoundError:
                            files[prefix + trial.name] = None
            finally:
                os.close(folder)
        return found

    def in_flight(self, data_path: str) -> bool:
        """True when a live ingest is still committing this local trial folder (it carries the
        pending marker of a writer that is alive): not data yet. A dead writer's folder is data
        without a row (the next open removes it); an object store has no markers."""
        if self.local_root is None or self.object_store:
            return False
        try:
            markers = [Path(e.path) for e in os.scandir(self.local_root / self.folder_key(data_path))
                       if e.name.startswith(PENDING_PREFIX)]
        except (FileNotFoundError, NotADirectoryError):
            return False
        return bool(markers) and not all(left_by_dead_writer(m) for m in markers)

    def count(self) -> int:
        """The trial files that are data for sure: on a local root, folders carrying no pending
        marker at all (a dead ingest's folder is the next open's to remove, not data)."""
        if self.local_root is not None and not self.object_store:
            return sum(1 for d in self.local_root.glob("vehicle=*/trial=*") if not any(d.glob(PENDING_PREFIX + "*")))
        return len(self.list_data_paths())

    # ---- writing ------------------------------------------------------------------------

    def place(self, staging_dir: Path, vehicle_id: str, trial_id: str) -> PlacedTrial:
        """Put the staged ``part-0.parquet`` of ``staging_dir`` where the trial lives (call under the
        catalog's writers' lock, then commit the row, then :meth:`PlacedTrial.settle`)."""
        folder = f"vehicle={vehicle_id}/trial={trial_id}"
        if self.object_store:
            key = f"{folder}/part-{secrets.token_hex(8)}.parquet"
            self.fs.create_dir(folder, recursive=True)
            try:
                with open(staging_dir / DATA_FILE, "rb") as src, self.fs.open_output_stream(key) as dst:
                    shutil.copyfileobj(src, dst, 8 << 20)
            except BaseException:
                self._delete_key(key)
                raise
            return PlacedTrial(self, DATA_PATH_PREFIX + key)
        final = self.local_root / folder
        final.parent.mkdir(parents=True, exist_ok=True)
        if final.exists():  # the same bytes, left by a process killed between rename and commit
            shutil.rmtree(final, ignore_errors=True)
        marker = f"{PENDING_PREFIX}{os.getpid()}@{HOST}"
        (staging_dir / marker).touch()
        try:
            os.rename(staging_dir, final)
        except OSError as e:
            if e.errno != errno.EXDEV:
                raise
            # Another file system: copy beside the final place, then rename there (atomic again).
            near = final.parent / ("." + temp_name("placing"))
            shutil.copytree(staging_dir, near)
            os.rename(near, final)
        fsync_path(final.parent)
        return PlacedTrial(self, DATA_PATH_PREFIX + folder, marker)

    def delete(self, data_path: str) -> None:
        """Remove a trial's file (its folder on a local root); nothing when it is not there."""
        if self.local_root is not None and not self.object_store:
            shutil.rmtree(self.local_root / self.folder_key(data_path), ignore_errors=True)
            return
        self._delete_key(self.key(data_path))

    def _delete_key(self, key: str) -> None:
        try:
            self.fs.delete_file(key)
        except FileNotFoundError:
            pass

    def remove_dead_pending(self, is_committed) -> None:
        """Tidy a local root after crashed ingests (called when a store opens, under the writers'
        lock): a folder whose row is committed (``is_committed(data_path)``) loses its marker;
        one without a row whose writers are all dead is removed. Copies left by an interrupted
        cross-file-system placement go too. Object stores: nothing (an object without a row is
        reported by check, never removed automatically).

        Only the vehicle folders changed since an open found them settled are read: a trial
        folder (and a placement's copy) enters its vehicle folder by a rename or a mkdir, which
        changes that folder's modification time, and every placement happens under the writers'
        lock this runs under. :data:`SETTLED_FILE` keeps each settled vehicle folder's (inode,
        modification time); a vehicle folder holding a live writer's marker is not settled and
        is read again at the next open. A store of 100,000 trials then opens in one listing of
        the root, not 100,000."""
        if self.local_root is None or self.object_store:
            return
        state_path = self.local_root / SETTLED_FILE
        try:
            before = json.loads(state_path.read_bytes())
            before = before if isinstance(before, dict) else {}
        except (OSError, ValueError):
            before = {}
        settled = {}
        with os.scandir(self.local_root) as entries:
            vehicles = [e for e in entries if e.name.startswith("vehicle=") and e.is_dir(follow_symlinks=False)]
        for vehicle in vehicles:
            seen = _identity(vehicle.path)
            if seen is not None and before.get(vehicle.name) == seen:
                settled[vehicle.name] = seen
                continue
            if self._tidy_vehicle_folder(Path(vehicle.path), is_committed):
                seen = _identity(vehicle.path)  # a removed folder changed it
                # Changed within the last seconds: read again next time (a file system's clock
                # ticks coarsely: a later rename could keep the same time).
                if seen is not None and time.time_ns() - seen[1] > SETTLED_AFTER_NS:
                    settled[vehicle.name] = seen
        if settled != before:
            atomic_write_bytes(state_path, json.dumps(settled, sort_keys=True).encode())

    def _tidy_vehicle_folder(self, vehicle_dir: Path, is_committed) -> bool:
        """:meth:`remove_dead_pending` for one vehicle folder; True when no live writer's marker
        is left in it (the folder is settled)."""
        settled = True
        for near in vehicle_dir.glob(".placing-*"):
            if left_by_dead_writer(near):
                shutil.rmtree(near, ignore_errors=True)
            else:
                settled = False
        for trial_dir in vehicle_dir.glob("trial=*"):
            markers = list(trial_dir.glob(PENDING_PREFIX + "*"))
            if not markers:
                continue
            if is_committed(DATA_PATH_PREFIX + trial_dir.relative_to(self.local_root).as_posix()):
                for marker in markers:
                    marker.unlink(missing_ok=True)
            elif all(left_by_dead_writer(m) for m in markers):  # renamed in, killed before COMMIT
                shutil.rmtree(trial_dir, ignore_errors=True)
            else:
                settled = False
        return settled

    # ---- DuckDB -------------------------------------------------------------------------

    def duckdb_sources(self, data_paths: list[str]) -> list[str] | None:
        """The files as DuckDB's ``read_parquet`` reads them (local paths), or None on a file
        system DuckDB cannot reach without httpfs (the caller then scans them through pyarrow)."""
        if self.local_root is None:
            return None
        return [str(self.local_path(p)) for p in data_paths]

    def dataset(self, data_paths: list[str]):
        """The files as one pyarrow dataset with hive partitions ``vehicle`` and ``trial`` (for
        DuckDB to scan on a file system it cannot reach itself)."""
        keys = [self.key(p) for p in data_paths]
        # Every file's schema, unified: a column one trial has (extra_columns) is null in the others.
        schema = pa.unify_schemas([pq.read_schema(k, filesystem=self.fs) for k in keys])
        schema = pa.unify_schemas([schema, pa.schema([("vehicle", pa.string()), ("trial", pa.string())])])
        return ds.dataset(keys, schema=schema, filesystem=self.fs, format="parquet",
                          partitioning=ds.partitioning(pa.schema([("vehicle", pa.string()), ("trial", pa.string())]),
                                                       flavor="hive"), partition_base_dir="")


__all__ = ["TrialFiles", "PlacedTrial", "TrialFilesError", "TRIALS_URL_ENV", "DATA_FILE", "trials_url_from_env"]


def _identity(path: str) -> list[int] | None:
    """[inode, modification time in ns] of a folder (what changes when an entry is added or removed)."""
    try:
        st = os.stat(path, follow_symlinks=False)
    except FileNotFoundError:
        return None
    return [st.st_ino, st.st_mtime_ns]


#: The name the pyarrow dataset of a non-local root is registered under in an analytics connection.
SAMPLES_DATASET = "trial_files_dataset"


def samples_source(files: TrialFiles, data_paths: list[str], con) -> str:
    """The FROM clause of the ``samples`` view (``{union}`` left for ``union_by_name = true, ``):
    DuckDB's ``read_parquet`` of the local files, or — on a file system DuckDB reaches only with
    the httpfs extension, not loadable offline with DuckDB 2.0 — a pyarrow dataset over the same
    files registered in ``con`` (DuckDB scans it; filters on vehicle_id/trial_id are pushed down)."""
    sources = files.duckdb_sources(data_paths)
    if sources is not None:
        listed = ", ".join("'" + s.replace("'", "''").replace("{", "{{").replace("}", "}}") + "'" for s in sources)
        return ("read_parquet([" + listed + "], hive_partitioning = true, {union}"
                "hive_types = {{'vehicle': VARCHAR, 'trial': VARCHAR}})")
    con.register(SAMPLES_DATASET, files.dataset(data_paths))
    return SAMPLES_DATASET
