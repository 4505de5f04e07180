"""Errors and warnings raised by every reader of :mod:`pfslam.datasets`.

A reader never lets a bare ``ValueError``, ``IndexError``, ``EOFError`` or ``zlib.error`` escape
for bad *content*: it raises :class:`DataFormatError`, which names the file, the 1-based line, what
was expected there and what was found.  The CLI prints it as
``pfslam: error: FILE:LINE: expected ..., found ...`` (``docs/design.md``, section CLI).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["DataFormatError", "DataFormatWarning", "DatasetNotFound"]


class DataFormatError(ValueError):
    """Malformed input in a data file.

    Parameters
    ----------
    path : str or Path
        The file.
    line : int
        1-based line number (0 when the problem is not tied to a line, e.g. an empty file).
    expected : str
        What the reader expected there, in words.
    found : object
        What it found (shown with ``repr``).

    The message is ``"{path}:{line}: expected {expected}, found {found!r}"``.
    """

    def __init__(self, path: str | Path, line: int, expected: str, found: object) -> None:
        self.path = str(path)
        self.line = int(line)
        self.expected = str(expected)
        self.found = found
        super().__init__(f"{self.path}:{self.line}: expected {self.expected}, found {found!r}")

    def __reduce__(self):  # keep pickling (multiprocessing) working with the 4-argument constructor
        return (type(self), (self.path, self.line, self.expected, self.found))


class DataFormatWarning(UserWarning):
    """Suspicious but readable input (e.g. timestamps going backwards); counted in the reader's stats."""


class DatasetNotFound(FileNotFoundError):
    """A dataset name or path that could not be found; the message says where it was looked for and
    where the data can be downloaded."""
