"""What ``magcal store check`` verified before, so that a check reads only what changed since.

A trial file is written once (atomically) and never changed; a version record is written once
too. Reading every trial file's Parquet footer and SHA-256, and every version record, makes a
check of a fleet of a thousand (100,000 trial files, 20,000 records) take minutes. So a check
remembers, for each file it found in agreement with the catalog, the file's size and
modification time (and, for a trial file, the SHA-256 it verified): a later check that finds
the same size, the same modification time and, for a trial file, the same SHA-256 in the catalog
row, does not read the file again. Anything else — a new file, a rewritten one, a catalog row
whose recorded hash changed — is read and verified in full. ``magcal store check --full``
ignores what was remembered and reads every file (what bit rot, which changes neither size nor
time, needs: run it now and then, e.g. weekly).

The memory is one JSON file, ``<home>/check/verified.json``, written atomically after a check;
a check that cannot write it (a read-only home) still checks, and a damaged or foreign file is
ignored (the next check is a full one). It only ever saves reading: a file it lists is still
listed, stat'ed and compared with its catalog row on every check.

May import: storage (atomic), the standard library.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from storage.atomic import atomic_write_bytes

CHECK_DIR = "check"
VERIFIED_FILE = "verified.json"
VERIFIED_FORMAT = "magcal.check-verified/1"


def verified_path(home: Path) -> Path:
    """``<home>/check/verified.json``."""
    return Path(home) / CHECK_DIR / VERIFIED_FILE


@dataclass
class Verified:
    """What a check found in agreement: ``trials`` data path → [size, mtime_ns, sha256];
    ``records`` a version record's or audit file's home-relative path → [size, mtime_ns]."""

    trials: dict[str, list] = field(default_factory=dict)
    records: dict[str, list] = field(default_factory=dict)

    def trial_unchanged(self, data_path: str, size: int, mtime_ns: int, row_sha256: str | None) -> bool:
        """True when the trial file was verified before at this size and time, against the
        SHA-256 its catalog row still records."""
        seen = self.trials.get(data_path)
        return seen is not None and row_sha256 is not None and seen == [size, mtime_ns, row_sha256]

    def record_unchanged(self, rel: str, size: int, mtime_ns: int) -> bool:
        return self.records.get(rel) == [size, mtime_ns]


def load_verified(home: Path) -> Verified:
    """What the last check verified; empty when there is none or it cannot be read."""
    try:
        held = json.loads(verified_path(home).read_bytes())
    except (OSError, ValueError):
        return Verified()
    if not isinstance(held, dict) or held.get("format") != VERIFIED_FORMAT:
        return Verified()
    trials, records = held.get("trials"), held.get("records")
    return Verified(trials if isinstance(trials, dict) else {}, records if isinstance(records, dict) else {})


def save_verified(home: Path, verified: Verified) -> None:
    """Write what this check verified (atomically); a home this process cannot write is left
    as it is (the next check reads everything again)."""
    body = json.dumps({"format": VERIFIED_FORMAT, "trials": verified.trials, "records": verified.records},
                      separators=(",", ":")).encode()
    try:
        verified_path(home).parent.mkdir(exist_ok=True)
        atomic_write_bytes(verified_path(home), body)
    except OSError:
        pass


__all__ = ["Verified", "load_verified", "save_verified", "verified_path", "CHECK_DIR", "VERIFIED_FILE"]
