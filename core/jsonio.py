"""Reading JSON data files with one clear error per problem (files are data, never code).

Every loader of the project (landmarks, muscle sets, FACS tables, lip tracks, projects, the
head's parameters, the default gains) reads through :func:`read_json`, so a missing file, a
folder, bytes that are not UTF-8, broken JSON, NaN/Infinity or absurd nesting all give the same
kind of one-line :class:`~nurbsface.core.errors.FileFormatError` naming the file.

The parsed data is then checked with one :class:`Reader` (``r = Reader(source)``; ``r.obj(x,
field, required=FIELDS)``, ``r.number``, ``r.integer``, ``r.string``, ``r.choice``, ``r.array``,
``r.numbers`` ...): every error is ``"<file>: <field path>: <problem>"``. Each record type keeps
its own field list next to its class (``Gains.FIELDS``, ``RenderSettings.FIELDS``, ...).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import FileFormatError

#: the largest magnitude :meth:`Reader.numbers` accepts (coordinates, weights): beyond it
#: products overflow float64
MAX_COORDINATE = 1e12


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
            raise FileFormatError(
                path,
                f"is {st.st_size / 1e6:.0f} MB, larger than a {what} "
                f"may be ({MAX_JSON_BYTES / 1e6:.0f} MB)",
            )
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
        raise FileFormatError(
            path, f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from None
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
        raise FileFormatError(
            source,
            f"unsupported version {data.get('version')!r} (this build reads {version})",
            "version",
        )
    return data


class Reader:
    """Type checks for loaded JSON that raise :class:`FileFormatError` naming file and field."""

    def __init__(self, source):
        self.source = source

    def fail(self, field: str, problem: str):
        raise FileFormatError(self.source, problem, field)

    def obj(
        self,
        x,
        field: str,
        required: Sequence[str] = (),
        optional: Sequence[str] = (),
        opaque: bool = False,
    ) -> dict:
        if not isinstance(x, dict):
            self.fail(field, f"must be an object, got {_kind(x)}")
        for k in required:
            if k not in x:
                self.fail(f"{field}.{k}" if field else k, "missing")
        if not opaque:
            allowed = set(required) | set(optional)
            for k in x:
                if k not in allowed:
                    self.fail(f"{field}.{k}" if field else str(k), "unknown field")
        return x

    def array(self, x, field: str) -> list:
        if not isinstance(x, list):
            self.fail(field, f"must be an array, got {_kind(x)}")
        return x

    def string(self, x, field: str, allow_empty: bool = False) -> str:
        if not isinstance(x, str):
            self.fail(field, f"must be a string, got {_kind(x)}")
        if not allow_empty and not x:
            self.fail(field, "must not be empty")
        return x

    def boolean(self, x, field: str) -> bool:
        if not isinstance(x, bool):
            self.fail(field, f"must be true or false, got {_kind(x)}")
        return x

    def number(
        self, x, field: str, lo: float | None = None, hi: float | None = None, lo_open: bool = False
    ) -> float:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            self.fail(field, f"must be a number, got {_kind(x)}")
        try:
            x = float(x)
        except OverflowError:
            self.fail(field, "number too large")
        if not math.isfinite(x):
            self.fail(field, f"must be finite, got {x!r}")
        if lo is not None and (x < lo or (lo_open and x == lo)):
            self.fail(field, f"must be {'>' if lo_open else '>='} {lo:g}, got {x:g}")
        if hi is not None and x > hi:
            self.fail(field, f"must be <= {hi:g}, got {x:g}")
        return x

    def integer(self, x, field: str, lo: int | None = None, hi: int | None = None) -> int:
        if isinstance(x, bool) or not isinstance(x, int):
            self.fail(field, f"must be an integer, got {_kind(x)}")
        if lo is not None and x < lo:
            self.fail(field, f"must be >= {lo}, got {x}")
        if hi is not None and x > hi:
            self.fail(field, f"must be <= {hi}, got {x}")
        return x

    def numbers(self, x, field: str, shape: Sequence[int | None]) -> np.ndarray:
        """An array of finite numbers of ``shape`` (None: any length on that axis) as float64."""
        try:
            a = np.array(x, dtype=float)
        except (TypeError, ValueError):
            self.fail(field, "must be an array of numbers")
        if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
            want = tuple("n" if s is None else s for s in shape)
            self.fail(field, f"must have shape {want}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            self.fail(field, "contains NaN or infinite values")
        if a.size and np.abs(a).max() > MAX_COORDINATE:
            self.fail(field, f"holds a number beyond +-{MAX_COORDINATE:g} (absurd for a model)")
        return a

    def optional(self, x, field: str, check, *args, **kw):
        """``None`` stays None; anything else goes through ``check(x, field, ...)``."""
        return None if x is None else check(x, field, *args, **kw)

    def choice(self, x, field: str, choices: Sequence[str]) -> str:
        if not isinstance(x, str) or x not in choices:
            self.fail(field, f"must be one of {', '.join(map(repr, choices))}, got {_short(x)}")
        return x


def _kind(x) -> str:
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "a boolean"
    if isinstance(x, (int, float)):
        return f"the number {x!r}"
    if isinstance(x, str):
        return f"the string {_short(x)}"
    if isinstance(x, list):
        return "an array"
    if isinstance(x, dict):
        return "an object"
    return type(x).__name__


def _short(x) -> str:
    s = repr(x)
    return s if len(s) <= 40 else s[:37] + "..."
