"""Where a ``magcal`` command writes: its result on stdout (JSON with ``--json``, else text),
progress and notes on stderr, and the plain-text tables of the listing commands.

May import: the standard library only.
"""

from __future__ import annotations

import json
import sys


class Out:
    """Where a command writes: JSON or text on stdout; progress and notes on stderr (always),
    status lines of quick commands on a terminal only."""

    def __init__(self, as_json: bool, verbose: bool = False):
        self.as_json = as_json
        self.verbose = verbose
        self.tty = sys.stderr.isatty()

    def result(self, data, text: str | None = None) -> None:
        if self.as_json:
            sys.stdout.write(json.dumps(data, indent=1, default=str, sort_keys=False) + "\n")
        else:
            sys.stdout.write((text if text is not None else json.dumps(data, indent=1, default=str)) + "\n")
        sys.stdout.flush()

    def progress(self, message: str) -> None:
        """A step of a long command (flows, demo): on stderr with or without a terminal."""
        sys.stderr.write(f"magcal: {message}\n")
        sys.stderr.flush()

    def status(self, message: str) -> None:
        """What a quick command is doing, for a person watching: on a terminal only."""
        if self.tty:
            self.progress(message)

    def note(self, message: str) -> None:
        """Always shown (stderr): something the user should know, never mixed with --json output."""
        sys.stderr.write(f"magcal: {message}\n")
        sys.stderr.flush()


def table(rows: list[dict], columns: list[str], *, cut: bool = True) -> str:
    """``rows`` as a text table of ``columns`` (``(none)`` when empty); ``cut``: cells longer
    than 70 characters end in ``...``."""
    if not rows:
        return "(none)"
    text = _short if cut else _cell
    cells = [[("" if r.get(c) is None else text(r.get(c))) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths)).rstrip()]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths)).rstrip() for row in cells]
    return "\n".join(lines)


def _cell(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return "; ".join(_cell(v) for v in value)
    return value if isinstance(value, str) else json.dumps(value, default=str)


def _short(value) -> str:
    text = _cell(value)
    return text if len(text) <= 70 else text[:67] + "..."


__all__ = ["Out", "table"]
