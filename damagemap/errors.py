"""Errors the user can act on.

:class:`InputError` is raised for bad input (a file missing, malformed, of the wrong size...). Its
message is one line that names the file and what is wrong; the CLI prints it and exits with
status 2, without a traceback. Everything else is a bug and keeps its traceback.
"""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad user input. ``str(err)`` is a one-line message naming the file and the problem."""

    def __init__(self, message: str, path: str | Path | None = None):
        message = " ".join(str(message).split())  # one line, whatever the caller passed
        self.path = None if path is None else Path(path)
        super().__init__(f"{path}: {message}" if path is not None else message)
