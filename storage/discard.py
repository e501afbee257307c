"""Undo an ingest that was just made from a file that turned out to be still growing.

The inbox watcher ingests a file once it has settled, and checks afterwards that it did not
change meanwhile; if it did, the trial it stored holds a truncated copy and is taken back with
:func:`discard_new_trial` — only while nothing refers to it (no calibration run, coefficient
version or drift check names it): a trial that has been used is data, never deleted. The file
itself stays in the inbox and is ingested again once it has settled.

May import: storage, the standard library.
"""

from __future__ import annotations

import os
import secrets

from storage.atomic import HOST
from storage.catalog import transaction
from storage.errors import ConflictError, NotFoundError
from storage.ingest import remove_tree
from storage.paths import check_trial_id, inside


def trial_references(con, trial_id: str) -> list[str]:
    """What in the catalog names ``trial_id``: 'run <id>', 'version <v>', 'drift check <id>'."""
    pattern = f"%{trial_id}%"  # trial ids are 't_' + 16 hex digits: no LIKE wildcard in them
    found = [f"run {r[0]}" for r in con.execute(
        "SELECT run_id FROM calibration_runs WHERE CAST(inputs AS VARCHAR) LIKE ?", [pattern]).fetchall()]
    found += [f"version {r[0]} of {r[1]}" for r in con.execute(
        "SELECT version, vehicle_id FROM coefficient_versions WHERE CAST(document AS VARCHAR) LIKE ?",
        [pattern]).fetchall()]
    found += [f"drift check {r[0]}" for r in con.execute(
        "SELECT id FROM drift_checks WHERE trial_id = ?", [trial_id]).fetchall()]
    return found


def discard_new_trial(store, trial_id: str, content_sha256: str) -> None:
    """Remove the trial ``trial_id`` (its catalog row, then its Parquet folder).

    Parameters
    ----------
    store : storage.Store
    trial_id : the trial an ingest has just created
    content_sha256 : the hash that ingest reported, so that only that very trial is removed

    Raises NotFoundError when no such trial (with that hash) exists and ConflictError when
    anything refers to it. The row goes first: a process killed in between leaves a folder
    without a row (a copy of data, never a row without its data).
    """
    check_trial_id(trial_id)
    with store._catalog.exclusive() as con:
        row = con.execute("SELECT data_path FROM trials WHERE trial_id = ? AND content_sha256 = ?",
                          [trial_id, content_sha256]).fetchone()
        if row is None:
            raise NotFoundError(f"no trial {trial_id} with that content in the store at {store.home}")
        used = trial_references(con, trial_id)
        if used:
            raise ConflictError(f"trial {trial_id} is used by {', '.join(used)}; it is kept")
        with transaction(con):
            con.execute("DELETE FROM trials WHERE trial_id = ?", [trial_id])
        folder = inside(store.home, *row[0].split("/"))
        if folder.exists():
            # Out of trials/ first (a store-known temporary name of this process), then removed.
            aside = store.home / "tmp" / f"discard-{os.getpid()}-{secrets.token_hex(6)}@{HOST}"
            os.rename(folder, aside)
            remove_tree(aside)


__all__ = ["discard_new_trial", "trial_references"]
