"""Error messages that never carry a file's content: short, sanitised excerpts only.

A file dropped in the inbox (or handed to ``magcal apply``) may be anything — a copy of a
``.env`` holding a password, the system password file. Its error message lands in a
``result.json``, a log and a terminal, so the words that come from the file are cut to an
excerpt of at most :data:`EXCERPT_CHARS` printable characters, and whatever follows a ``=``
(how secrets are written in ``KEY=value`` files) is replaced by ``…``. The words that come from
the code are kept.

May import: storage (error types), the standard library.
"""

from __future__ import annotations

import re
from storage.errors import IngestError, StoreError

#: Longest excerpt of a file's content in a message [characters].
EXCERPT_CHARS = 24
#: Longest message built here [characters].
MESSAGE_CHARS = 400

_QUOTED = re.compile(r"'((?:[^'\\]|\\.)*)'|\"((?:[^\"\\]|\\.)*)\"")


def content_excerpt(text, limit: int = EXCERPT_CHARS) -> str:
    """``text`` (words read from a file) as a short, printable excerpt safe to show.

    Non-printable characters become ``?``; a ``KEY=value`` keeps only ``KEY=…``; more than
    ``limit`` [characters] are cut and end in ``…``.
    """
    text = "".join(c if c.isprintable() else "?" for c in str(text))
    key, equals, rest = text.partition("=")
    if equals and rest:
        text = key + "=…"
    return text if len(text) <= limit else text[: limit - 1] + "…"


def excerpt_quoted(text: str, limit: int = EXCERPT_CHARS) -> str:
    """Every quoted part of ``text`` ('…' or "…", where messages put what they read) as an excerpt."""
    def one(m: re.Match) -> str:
        inner = m.group(1) if m.group(1) is not None else m.group(2)
        return repr(content_excerpt(inner, limit))
    return _QUOTED.sub(one, text)


def one_line(text: str) -> str:
    """The first non-empty line of ``text``, printable, at most :data:`MESSAGE_CHARS` long."""
    lines = [line for line in str(text).strip().splitlines() if line.strip()]
    line = "".join(c if c.isprintable() else "?" for c in (lines[0] if lines else ""))
    return line if len(line) <= MESSAGE_CHARS else line[: MESSAGE_CHARS - 1] + "…"


def safe_error_text(error: BaseException) -> str:
    """One line saying what went wrong with a file, its content reduced to short excerpts.

    For an :class:`storage.errors.IngestError` the offending column and value are excerpts and
    a driver's message appended to the problem (pyarrow quotes the line it failed on) is
    dropped; the store's own errors and OS errors (paths) are kept; in any other error (a
    driver's, which may quote what it read) every quoted part is an excerpt.
    """

    if isinstance(error, IngestError):
        full = str(error)
        problem = error.problem
        start = full.find(problem)
        hint = full[start + len(problem):] if start >= 0 else ""
        cut = problem.find(": ", problem.find("cannot be read as"))
        if "cannot be read as" in problem and cut >= 0:  # a driver's text after it quotes what it read
            problem = problem[:cut]
        where = [f"{error.file}:"]
        if error.column is not None:
            where.append(f"column {content_excerpt(error.column)!r}")
        if error.row is not None:
            where.append(f"data row {error.row}")
        if error.value is not None:
            value = error.value if isinstance(error.value, (int, float)) else content_excerpt(error.value)
            where.append(f"value {value!r}")
        head = where[0] + (" " + ", ".join(where[1:]) + ":" if len(where) > 1 else "")
        return one_line(f"{head} {problem}{hint}")
    if isinstance(error, (StoreError, OSError)):  # the project's own words, or a path
        return one_line(str(error)) or type(error).__name__
    return one_line(excerpt_quoted(str(error))) or type(error).__name__


def sanitised_ingest_error(error):
    """A copy of an :class:`storage.errors.IngestError` whose message and ``value`` /
    ``column`` are excerpts (:func:`safe_error_text`): what may be logged and stored."""

    value = error.value if error.value is None or isinstance(error.value, (int, float)) else content_excerpt(error.value)
    copy = IngestError(error.problem, file=error.file,
                       column=None if error.column is None else content_excerpt(error.column), row=error.row,
                       value=value)
    copy.args = (safe_error_text(error),)
    return copy


__all__ = ["content_excerpt", "excerpt_quoted", "one_line", "safe_error_text", "sanitised_ingest_error",
           "EXCERPT_CHARS"]
