"""Messages without the server's file system or secrets: paths made home-relative or cut to a
file name, and URL passwords masked.

A run's ``error`` is read by engineers through the API and the reports, on other machines; the
store's absolute paths tell them nothing they can use and tell an attacker the server's layout.
Inside the store a path is kept relative to the store's home (``trials/vehicle=AUV-01/…``, which
``magcal store check`` and the README name the same way); any other absolute path is cut to its
last component (the file's name).

A URL's password is masked wherever a message shows a URL (issue 25 item 6): in the user
information (``postgresql://user:***@host/db``, also when the password holds a raw ``@``), in a
``password=`` parameter, and in a driver's error text, which may quote a piece of it (libpq reads
``user:s3cr@t@host`` as the host ``t@host``).

May import: the standard library.
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import parse_qsl, unquote, urlsplit

#: What a masked password reads as.
MASK = "***"
# A URL's user information: from the scheme to the *last* '@' of the authority, so a raw '@' in
# a password (which should be %40) is masked whole.
_USERINFO = re.compile(r"\b([a-zA-Z][a-zA-Z0-9+.-]*://)([^\s/?#'\"<>]*)@")
# A password as a URL parameter (``?password=``) or a libpq keyword (``password=… host=…``).
_PASSWORD_PARAMETER = re.compile(r"(?i)\b(password|passwd|pwd|sslpassword|secret)=('[^']*'|[^&\s#'\";]*)")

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


def redacted_url(url: str) -> str:
    """``url`` with its password masked: in the user information (also when the password holds a
    raw ``@``) and in ``password=`` parameters. The user name, host and database stay."""
    return redact_urls(url)


def redact_urls(message: str | None) -> str | None:
    """``message`` with the password of every URL in it masked (see :func:`redacted_url`) and
    every ``password=`` parameter or keyword masked. None stays None."""
    if not message:
        return message

    def userinfo(m: re.Match) -> str:
        user, colon, _ = m.group(2).partition(":")
        return f"{m.group(1)}{user}:{MASK}@" if colon else m.group(0)

    message = _USERINFO.sub(userinfo, message)
    return _PASSWORD_PARAMETER.sub(lambda m: f"{m.group(1)}={MASK}", message)


def password_fragments(url: str) -> list[str]:
    """The pieces of ``url``'s password a driver may quote: the whole password (as written and
    decoded), each piece of it around a raw ``@`` (libpq splits the authority at the first one,
    taking the rest as the host name), and ``password=`` parameter values; longest first."""
    try:
        parts = urlsplit(url)
    except ValueError:
        return []
    found = set()
    authority = parts.netloc.rpartition("@")[0]
    password = authority.partition(":")[2]
    if password:
        found |= {password, unquote(password), *password.split("@")}
    for name, value in parse_qsl(parts.query, keep_blank_values=False):
        if name.lower() in ("password", "passwd", "pwd", "sslpassword"):
            found |= {value}
    return sorted((f for f in found if f), key=len, reverse=True)


def redact_driver_text(text: str, url: str) -> str:
    """A driver's error ``text`` about a connection to ``url`` without any piece of its password
    (:func:`password_fragments`: ``t@127.0.0.1`` from ``user:s3cr@t@127.0.0.1`` becomes
    ``***@127.0.0.1``) and with every URL in it masked."""
    for fragment in password_fragments(url):
        text = text.replace(fragment + "@", MASK + "@")
        if len(fragment) >= 3:  # shorter pieces would mask ordinary words; followed by '@' they are caught above
            text = text.replace(fragment, MASK)
    return redact_urls(text)


__all__ = ["home_relative", "redacted_url", "redact_urls", "password_fragments", "redact_driver_text", "MASK"]
