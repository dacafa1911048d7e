"""Errors the user sees as one clear line (the CLI and the editor print ``str(err)``)."""

from __future__ import annotations

from pathlib import Path


class NurbsfaceError(Exception):
    """Base of every error meant for the user: the message names the file and the problem."""


_CONTROL = {i: f"\\x{i:02x}" for i in list(range(32)) + [127]}
_CONTROL.update({10: "\\n", 13: "\\r", 9: "\\t"})


#: longest piece (a path, a field name, a problem) one_line keeps; the middle of longer ones goes
MAX_PIECE = 300


def one_line(text: str, limit: int = MAX_PIECE) -> str:
    """``text`` with control characters (newlines included) escaped, so a message built from a
    file's own field names or values stays one line, and at most about ``limit`` characters
    (a 200 MB path must not become a 200 MB message)."""
    text = str(text)
    if len(text) > limit:
        half = max(limit // 2 - 3, 8)
        text = f"{text[:half]}...{text[-half:]}"
    return text.translate(_CONTROL)


class FileFormatError(NurbsfaceError, ValueError):
    """A file that cannot be read or does not hold valid data.

    ``str(err)`` reads ``"<path>: <field>: <problem>"`` (the field part only when known).
    """

    def __init__(self, path, problem: str, field: str | None = None):
        self.path = None if path is None else Path(path)
        self.problem = problem
        self.field = field
        where = "" if path is None else f"{one_line(path)}: "
        what = f"{one_line(field)}: " if field else ""
        super().__init__(f"{where}{what}{one_line(problem)}")


class OutputExistsError(NurbsfaceError, FileExistsError):
    """An export would overwrite an existing file and ``force`` was not given."""

    def __init__(self, path, what: str = "already exists"):
        self.path = Path(path)
        super().__init__(f"{one_line(path)}: {what} (use --force to overwrite)")


class NurbsfaceWarning(UserWarning):
    """Something the user should know about that did not stop the work (damaged video frames
    skipped, ...): the CLI prints it as one ``nurbsface: warning:`` line."""


class Cancelled(NurbsfaceError):
    """Long work stopped because the user cancelled it."""
