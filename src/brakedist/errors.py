"""Errors that reach the user as one line and exit status 2."""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad user input: a file, a row, an argument. The CLI prints ``str(err)`` and exits 2.

    Args:
        message: what is wrong, in words a user can act on.
        file: the file concerned, if any.
        row: the 1-based data row (header not counted) or line, if any.
    """

    def __init__(self, message: str, file: str | Path | None = None, row: int | None = None):
        self.message = message
        self.file = None if file is None else str(file)
        self.row = row
        super().__init__(self.format())

    def format(self) -> str:
        where = ""
        if self.file is not None:
            where = self.file
            if self.row is not None:
                where += f", row {self.row}"
            where += ": "
        return f"{where}{self.message}"
