"""Messages without the server's file system: paths made home-relative or cut to a file name.

A run's ``error`` is read by engineers through the API and the reports, on other machines; the
store's absolute paths tell them nothing they can use and tell an attacker the server's layout.
Inside the store a path is kept relative to the store's home (``trials/vehicle=AUV-01/…``, which
``magcal store check`` and the README name the same way); any other absolute path is cut to its
last component (the file's name).

May import: the standard library.
"""

from __future__ import annotations

import re
from pathlib import Path

# An absolute POSIX path of at least two components, not inside a URL or a relative path.
_ABS_PATH = re.compile(r"(?<![\w.:/=~-])/(?:[\w.@+=~-]+/)+([\w.@+=~-]*)")


def home_relative(message: str | None, home: Path | str | None) -> str | None:
    """``message`` with paths inside ``home`` made relative to it and other absolute paths cut
    to their file name. None stays None."""
    if not message:
        return message
    if home is not None:
        root = str(Path(home)).rstrip("/")
        if root:
            message = message.replace(root + "/", "").replace(root, ".")
    return _ABS_PATH.sub(lambda m: m.group(1) or m.group(0).rstrip("/").rsplit("/", 1)[-1], message)


__all__ = ["home_relative"]
