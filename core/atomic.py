"""Atomic writes: a temp file in the same folder, fsync, rename.

A crash or an exception mid-write leaves the previous file (if any) untouched and no temp file
behind. Use :func:`atomic_write_text`/``bytes`` for small files, :func:`atomic_path` for files
written by a library (a video encoder, an image writer) that wants a path, and
:func:`atomic_folder` for a folder of files (an image or OBJ sequence) that appears whole.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .errors import OutputExistsError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path, *, force: bool = True, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temp path beside ``path``; on success fsync it and rename it onto ``path``.

    ``force=False`` refuses (:class:`OutputExistsError`) when ``path`` exists. The temp file keeps
    the target's suffix (encoders choose the container from it) unless ``suffix`` is given.
    On any exception the temp file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    if not force and path.exists():
        raise OutputExistsError(path)
    folder = path.parent if str(path.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    sfx = path.suffix if suffix is None else suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{sfx}", dir=folder)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp makes the file 0600; give it the mode a plain open() would (or the old file's)
        try:
            mode = path.stat().st_mode & 0o777
        except OSError:
            mode = 0o666 & ~_umask()
        os.chmod(tmp_path, mode)
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
        _fsync_dir(folder)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise


def atomic_write_bytes(path, data: bytes, *, force: bool = True) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path, force=force) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path, text: str, *, force: bool = True) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"), force=force)


def atomic_write_json(path, obj, *, force: bool = True, indent: int | None = 1) -> None:
    """Serialise ``obj`` as JSON (no NaN allowed) and write it atomically."""
    text = json.dumps(obj, indent=indent, allow_nan=False, ensure_ascii=False)
    atomic_write_text(path, text + "\n", force=force)


@contextlib.contextmanager
def atomic_folder(path, *, force: bool = False) -> Iterator[Path]:
    """Yield a fresh temp folder beside ``path``; on success it replaces ``path``.

    ``force=False`` refuses (:class:`OutputExistsError`) when ``path`` exists. On an exception
    the temp folder is deleted and ``path`` is left as it was. With ``force`` an existing
    ``path`` is moved aside, the new folder renamed into place, then the old one deleted.
    """
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(path)
    parent = path.parent if str(path.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent))
    try:
        yield tmp
        old = None
        if path.exists() or path.is_symlink():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=parent))
            os.rmdir(old)
            os.replace(path, old)
        try:
            os.replace(tmp, path)
        except BaseException:
            if old is not None:
                os.replace(old, path)
            raise
        if old is not None:
            if old.is_dir() and not old.is_symlink():
                shutil.rmtree(old, ignore_errors=True)
            else:
                old.unlink()
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
