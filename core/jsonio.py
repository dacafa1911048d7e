"""Reading JSON data files with one clear error per problem (files are data, never code).

Every loader of the project (landmarks, muscle sets, FACS tables, lip tracks, projects, the
head's parameters) reads through :func:`read_json`, so a missing file, a folder, bytes that are
not UTF-8, broken JSON, NaN/Infinity or absurd nesting all give the same kind of one-line
:class:`~nurbsface.core.errors.FileFormatError` naming the file.
"""

from __future__ import annotations

import json
from pathlib import Path

from .errors import FileFormatError


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed (numbers must be finite)")


#: the largest JSON data file read (bytes): bigger ones are refused before reading
MAX_JSON_BYTES = 256 * 1024 * 1024


def read_json(path, what: str = "data file"):
    """Parse the JSON file at ``path``; FileFormatError naming the file on any problem."""
    import stat

    path = Path(path)
    try:  # a device or FIFO would block or never end; a huge file would exhaust memory
        st = path.stat()
        if not stat.S_ISDIR(st.st_mode) and not stat.S_ISREG(st.st_mode):
            raise FileFormatError(path, f"is not a regular file (a device or pipe), not a {what}")
        if st.st_size > MAX_JSON_BYTES:
            raise FileFormatError(path, f"is {st.st_size / 1e6:.0f} MB, larger than a {what} "
                                  f"may be ({MAX_JSON_BYTES / 1e6:.0f} MB)")
    except OSError:
        pass  # reported below
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FileFormatError(path, "no such file") from None
    except IsADirectoryError:
        raise FileFormatError(path, f"is a folder, not a {what}") from None
    except OSError as exc:
        raise FileFormatError(path, f"cannot read: {exc.strerror or exc}") from None
    if raw.startswith(b"\xef\xbb\xbf"):  # a byte-order mark some editors write: UTF-8 all the same
        raw = raw[3:]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileFormatError(path, f"not UTF-8 text (byte {exc.start})") from None
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise FileFormatError(path, f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except (ValueError, RecursionError) as exc:
        raise FileFormatError(path, f"not valid JSON: {exc}") from None


def check_header(data, source, fmt: str, version: int, what: str = "data file") -> dict:
    """The top of every versioned data file: an object with ``format == fmt`` and a ``version``
    this build reads. Returns ``data``; FileFormatError naming the file and the field otherwise."""
    if not isinstance(data, dict):
        raise FileFormatError(source, f"not a {what} (the top level must be a JSON object)")
    if data.get("format") != fmt:
        raise FileFormatError(source, f"expected {fmt!r}, got {data.get('format')!r}", "format")
    if data.get("version") != version:
        raise FileFormatError(source, f"unsupported version {data.get('version')!r} "
                              f"(this build reads {version})", "version")
    return data
