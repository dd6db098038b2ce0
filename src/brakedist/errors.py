"""Errors that reach the user as one line and exit status 2, and the one warning class."""

from __future__ import annotations

import re
from pathlib import Path

#: The most characters of a file's own content that a message may quote (see ``excerpt``):
#: enough to recognise a value, never enough to leak a file or flood a terminal.
EXCERPT_CHARS = 60
#: Longest message and longest file name an error line carries; a longer one is cut (a
#: message built from input we did not bound must still fit on one short line).
MAX_MESSAGE_CHARS = 200
MAX_FILE_CHARS = 160


def excerpt(text: str | bytes | bytearray | memoryview, limit: int = EXCERPT_CHARS) -> str:
    """A short, printable quotation of untrusted input for an error line.

    Args:
        text: the offending value (bytes are decoded as UTF-8 with replacement).
        limit: the most characters quoted.

    Returns:
        ``repr`` of at most ``limit`` characters (control characters escaped), followed by
        the full length when the value was cut, e.g. ``'aaaa...' (52428800 characters)``.
    """
    if isinstance(text, bytes | bytearray | memoryview):
        # Decode only what may be shown: never a 50 MB line for a 60-character quote.
        head = bytes(text[: 4 * limit]).decode("utf-8", errors="replace")
        n = len(text)
        unit = "bytes"
    else:
        head, n, unit = text[: 4 * limit], len(text), "characters"
    if n <= limit and len(head) <= limit:
        return repr(head)
    return f"{head[:limit]!r}... ({n} {unit})"


#: NumPy 2's scalar reprs (``np.float64(0.5)``, ``np.str_('a')``, ``np.True_``): a message
#: that formats a value with ``!r`` shows the plain value instead.
_NP_REPR = re.compile(
    r"\bnp\.(?:float|int|uint|complex|str_|bytes_|bool|longdouble|clongdouble|datetime64|"
    r"timedelta64)\w*\(((?:[^()]|\([^()]*\))*)\)"
)
_NP_BOOL = re.compile(r"\bnp\.(True|False)_")


def plain(text: str) -> str:
    """``text`` with NumPy scalar reprs shown as their values (``np.float64(0.0)`` -> ``0.0``).

    Args:
        text: a message.
    """
    if "np." not in text:
        return text
    return _NP_BOOL.sub(r"\1", _NP_REPR.sub(r"\1", text))


def _cut(text: str, limit: int, keep_tail: bool = False) -> str:
    if len(text) <= limit:
        return text
    return "..." + text[-(limit - 3) :] if keep_tail else text[: limit - 3] + "..."


class InputError(Exception):
    """Bad user input: a file, a row, an argument. The CLI prints ``str(err)`` and exits 2.

    Args:
        message: what is wrong, in words a user can act on (cut to ``MAX_MESSAGE_CHARS``).
        file: the file concerned, if any (its tail is kept if it is very long).
        row: the 1-based data row (header not counted) or line, if any.
    """

    def __init__(self, message: str, file: str | Path | None = None, row: int | None = None):
        self.message = _cut(plain(" ".join(str(message).split())), MAX_MESSAGE_CHARS)
        self.file = None if file is None else _cut(str(file), MAX_FILE_CHARS, keep_tail=True)
        self.row = row
        super().__init__(self.format())

    def format(self) -> str:
        """The one line: ``FILE, row N: message``."""
        where = ""
        if self.file is not None:
            where = self.file
            if self.row is not None:
                where += f", row {self.row}"
            where += ": "
        return f"{where}{self.message}"


class BrakedistWarning(UserWarning):
    """Something was wrong but repaired (e.g. a damaged cache entry rebuilt).

    The CLI prints it as one ``warning: ...`` line on stderr.
    """


class PeerFailure(Exception):
    """Another process of a distributed training stopped, so this one stops too.

    The CLI prints ``str(err)`` as one ``error:`` line where there is one (empty where the
    failing process printed its own line) and exits with ``exit_code``: the failing
    process's own status where it is known (2: bad input), else 1.

    Args:
        message: what happened, or "".
        exit_code: the exit status to end with.
    """

    def __init__(self, message: str = "", exit_code: int = 1):
        self.exit_code = int(exit_code)
        super().__init__(_cut(" ".join(str(message).split()), MAX_MESSAGE_CHARS))
