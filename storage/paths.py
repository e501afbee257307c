"""Where a store lives and how user-given names become safe names inside it.

Vehicle ids and file names come from users; they never become raw file-system paths. A vehicle
id must match :data:`VEHICLE_ID_PATTERN` (letters, digits, ``.``, ``_``, ``-``, starting with a
letter or digit, at most 64 characters), so it can name a folder as it is: ``..``, ``/``, ``\\``,
NUL, absolute paths and the empty string are refused, not rewritten. A source file name is only
informational: it is reduced to its last component and to safe characters.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from storage.errors import InvalidIdentifierError

DEFAULT_HOME = "magcal-data"
HOME_ENV = "MAGCAL_HOME"

VEHICLE_ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
TRIAL_ID_PATTERN = re.compile(r"t_[0-9a-f]{16}")
RUN_ID_PATTERN = re.compile(r"run_[0-9a-f]{16}")
TOKEN_ID_PATTERN = re.compile(r"tok_[0-9a-f]{12}")

_UNSAFE_NAME_CHARS = re.compile(r"[^A-Za-z0-9._ -]+")


def resolve_home(home: str | os.PathLike | None = None) -> Path:
    """The store's root folder: ``home`` if given, else ``$MAGCAL_HOME``, else ``./magcal-data``."""
    if home is None or str(home) == "":
        home = os.environ.get(HOME_ENV) or DEFAULT_HOME
    return Path(home).expanduser().absolute()


def check_vehicle_id(vehicle_id) -> str:
    """Return ``vehicle_id`` if it is a safe identifier, else raise :class:`InvalidIdentifierError`."""
    if not isinstance(vehicle_id, str) or not VEHICLE_ID_PATTERN.fullmatch(vehicle_id):
        raise InvalidIdentifierError(
            f"vehicle id {vehicle_id!r} is not allowed: use 1-64 letters, digits, '.', '_' or '-', "
            "starting with a letter or digit (no '/', '..', spaces or control characters)"
        )
    return vehicle_id


def check_trial_id(trial_id) -> str:
    if not isinstance(trial_id, str) or not TRIAL_ID_PATTERN.fullmatch(trial_id):
        raise InvalidIdentifierError(f"trial id {trial_id!r} is not a trial id (expected t_ and 16 hex digits)")
    return trial_id


def check_run_id(run_id) -> str:
    if not isinstance(run_id, str) or not RUN_ID_PATTERN.fullmatch(run_id):
        raise InvalidIdentifierError(f"run id {run_id!r} is not a run id (expected run_ and 16 hex digits)")
    return run_id


def safe_source_name(name) -> str:
    """An informational file name: the last path component, safe characters only, ≤ 200 chars.

    It is stored in the catalog and never used to build a path.
    """
    text = str(name if name is not None else "").replace("\x00", "")
    text = re.split(r"[\\/]", text)[-1]
    text = _UNSAFE_NAME_CHARS.sub("_", text).strip(" .")
    return text[:200] or "unnamed"


def inside(root: Path, *parts: str) -> Path:
    """``root / parts`` after checking that the result stays inside ``root`` (belt and braces)."""
    path = root.joinpath(*parts)
    resolved_root = root.resolve()
    resolved = path.resolve()
    if resolved != resolved_root and resolved_root not in resolved.parents:
        raise InvalidIdentifierError(f"path {'/'.join(parts)!r} would leave the store folder {root}")
    return path
