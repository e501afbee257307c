"""Files the store writes beside its catalog: atomic replacement and named temporaries.

A file a vehicle or a repair reads (published documents, version records, token snapshots) is
replaced atomically by :func:`atomic_write_bytes`. Every temporary the store makes is named by
:func:`temp_name` (``<word>-<pid>-<random>@<host>``) so that opening a store can tell a live
writer's leftovers from a dead one's (:func:`left_by_dead_writer`).

May import: the standard library.
"""

from __future__ import annotations

import os
import re
import secrets
import socket
import time
from pathlib import Path

#: Age after which a staging folder of another host counts as abandoned [s].
STALE_STAGING_S = 6 * 3600
HOST = re.sub(r"[^A-Za-z0-9.-]", "_", socket.gethostname())[:64] or "host"
#: A trial folder carries ``.pending-<pid>@<host>`` from its rename into trials/ until its row is committed.
PENDING_PREFIX = ".pending-"
#: Names the store gives its own temporaries: ``<word>-<pid>[-<random>]@<host>`` (a leading dot allowed).
WRITER_NAME = re.compile(r"^\.?[a-z]+-(?P<pid>\d+)(?:-[0-9a-f]+)?@(?P<host>[A-Za-z0-9._-]+)$")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so a reader sees the old file or the new one, never half."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".tmp-{os.getpid()}-{secrets.token_hex(4)}-{path.name}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    fsync_path(path.parent)


def fsync_path(path: Path) -> None:
    """fsync a file or a directory (a rename or a new entry is durable once its directory is)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def temp_name(word: str) -> str:
    """A name for a temporary in ``<home>/tmp`` that says who writes it: ``<word>-<pid>-<random>@<host>``,
    so :meth:`Store.open` can tell a live writer's file from a dead one's (see :func:`left_by_dead_writer`)."""
    return f"{word}-{os.getpid()}-{secrets.token_hex(6)}@{HOST}"


def left_by_dead_writer(path: Path) -> bool:
    """True when ``path`` is one of the store's own temporaries (named by :func:`temp_name` or the
    pending marker) whose writer is gone: a dead process of this host, or — another host's
    processes cannot be checked, nor can a name without a host — older than STALE_STAGING_S."""
    m = WRITER_NAME.match(path.name)
    if m is not None and m["host"] == HOST:
        return not pid_alive(int(m["pid"]))
    try:
        return time.time() - path.lstat().st_mtime > STALE_STAGING_S
    except FileNotFoundError:
        return False
