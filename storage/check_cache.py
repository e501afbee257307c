"""What ``magcal store check`` verified before, so that a check reads only what changed since.

A trial file is written once (atomically) and never changed; a version record is written once
too. Reading every trial file's Parquet footer and SHA-256, and every version record, makes a
check of a fleet of a thousand (100,000 trial files, 20,000 records) take minutes. So a check
remembers, for each file it found in agreement with the catalog, a *stamp*: the file's size and
modification time, with what of the catalog the file was found to agree with —

- a trial file: the SHA-256 its catalog row records;
- a version record: nothing more (a version's record is written once, its row's other columns
  never change; its status is not compared);
- an audit file (rewritten at every publication and roll-back): a fingerprint of the catalog's
  audit rows of its vehicle (:data:`storage.repair.AUDIT_FINGERPRINT_SQL`, computed by the
  database).

A later check that finds the same stamp does not read the file, nor fetch the catalog rows it
would be compared with. Trial files are remembered by vehicle folder too: a folder whose
listing (every trial's size and time) and whose catalog rows (their paths and hashes, as a
fingerprint the database computes: :data:`storage.repair.TRIAL_FINGERPRINT_SQL`) are both
what a check found in agreement is settled as a whole — its files are still stat'ed, but no
row of it is fetched and no stamp of it compared one by one. Anything else — a new file, a
rewritten one, a catalog row whose recorded hash changed, an audit row added or edited — is
read and verified in full. ``magcal store check --full`` ignores what was remembered and reads
every file (what bit rot, which changes neither size nor time, needs: run it now and then,
e.g. weekly).

The memory is ``<home>/check/verified.json`` (the folders' and records' stamps) and one JSON
file of trial stamps per vehicle folder, ``<home>/check/trials/vehicle=<id>.json``, each
written atomically after a check and only when it changed; a check that cannot write them (a
read-only home) still checks, and a damaged or foreign file is ignored (the next check reads
what it covered). It only ever saves reading: a file it lists is still listed, stat'ed and
compared with its catalog row's stamp on every check.

Stamps are plain strings (JSON reads them fastest), compared whole.

May import: storage (atomic), the standard library.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path

from storage.atomic import atomic_write_bytes

CHECK_DIR = "check"
VERIFIED_FILE = "verified.json"
TRIALS_DIR = "trials"  # under CHECK_DIR: one file of trial stamps per vehicle folder
#: /1 held [size, mtime_ns, sha256] lists; a /1 file is ignored (one full check, then /2).
VERIFIED_FORMAT = "magcal.check-verified/2"


def verified_path(home: Path) -> Path:
    """``<home>/check/verified.json``."""
    return Path(home) / CHECK_DIR / VERIFIED_FILE


def stamp(size: int, mtime_ns: int, agreed_with: str | None = None) -> str:
    """A file's stamp: ``"<size>:<mtime_ns>"``, then ``":<what of the catalog it agreed with>"``."""
    return f"{size}:{mtime_ns}" if agreed_with is None else f"{size}:{mtime_ns}:{agreed_with}"


def folder_stamp(files: dict[str, tuple[int, int] | None], catalog_fingerprint: str) -> str:
    """A vehicle folder's stamp: an MD5 of its trials' paths, how many have a file, the sum of
    their sizes and of their modification times [ns] (any one file written again moves the sum
    of times: a write sets the time to the present), then the fingerprint of its catalog rows."""
    present = [st for st in files.values() if st is not None]
    paths = hashlib.md5("|".join(sorted(files)).encode(), usedforsecurity=False).hexdigest()
    sizes, times = (sum(map(itemgetter(i), present)) for i in (0, 1))
    return f"{paths}:{len(present)}:{sizes}:{times}:{catalog_fingerprint}"


@dataclass
class Verified:
    """What a check found in agreement: ``folders`` vehicle folder → :func:`folder_stamp`, of
    the folders found in agreement whole; ``records`` a version record's, audit file's or
    published document's home-relative path → stamp; ``trials`` vehicle folder → data path →
    stamp (with the row's SHA-256) — of a memory read from a home, only the folders asked for
    so far (:meth:`trial_stamps` reads one folder's file, ``<home>/check/trials/<folder>.json``,
    when first asked: a check reads those of the folders that changed, not 100,000 stamps)."""

    folders: dict[str, str] = field(default_factory=dict)
    records: dict[str, str] = field(default_factory=dict)
    trials: dict[str, dict[str, str]] = field(default_factory=dict)
    home: Path | None = None

    def trial_stamps(self, folder: str) -> dict[str, str]:
        """The stamps of one vehicle folder's trial files ({} when none were remembered)."""
        if folder not in self.trials:
            self.trials[folder] = _read_stamps(self.home, folder) if self.home is not None else {}
        return self.trials[folder]


def _folder_stamps_path(home: Path, folder: str) -> Path:
    return Path(home) / CHECK_DIR / TRIALS_DIR / f"{folder}.json"


def _read_stamps(home: Path, folder: str) -> dict[str, str]:
    try:
        held = json.loads(_folder_stamps_path(home, folder).read_bytes())
    except (OSError, ValueError):
        return {}
    return held if isinstance(held, dict) else {}


def load_verified(home: Path) -> Verified:
    """What the last check verified; empty when there is none or it cannot be read."""
    try:
        held = json.loads(verified_path(home).read_bytes())
    except (OSError, ValueError):
        return Verified()
    if not isinstance(held, dict) or held.get("format") != VERIFIED_FORMAT:
        return Verified()
    folders, records = (held.get(name) for name in ("folders", "records"))
    return Verified(folders if isinstance(folders, dict) else {}, records if isinstance(records, dict) else {},
                    home=Path(home))


def save_verified(home: Path, verified: Verified, before: Verified) -> None:
    """Write what this check verified (atomically, each file): the folders' and records' stamps
    when they changed, the trial stamps of each folder compared file by file whose stamps
    changed; a folder's file no check keeps is removed. A home this process cannot write is
    left as it is (the next check reads everything again)."""
    try:
        (Path(home) / CHECK_DIR / TRIALS_DIR).mkdir(parents=True, exist_ok=True)
        for folder, stamps in verified.trials.items():
            if stamps != before.trial_stamps(folder):
                atomic_write_bytes(_folder_stamps_path(home, folder), json.dumps(stamps, separators=(",", ":")).encode())
        if verified.folders == before.folders and verified.records == before.records:
            return
        for entry in os.scandir(Path(home) / CHECK_DIR / TRIALS_DIR):
            folder = entry.name.removesuffix(".json")
            if entry.name.endswith(".json") and folder not in verified.folders and folder not in verified.trials:
                os.unlink(entry.path)
        body = json.dumps({"format": VERIFIED_FORMAT, "folders": verified.folders, "records": verified.records},
                          separators=(",", ":")).encode()
        atomic_write_bytes(verified_path(home), body)
    except OSError:
        pass


__all__ = ["Verified", "folder_stamp", "load_verified", "save_verified", "stamp", "verified_path", "CHECK_DIR",
           "VERIFIED_FILE"]
