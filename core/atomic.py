"""Atomic writes: a temp file in the same folder, fsync, rename.

A crash or an exception mid-write leaves the previous file (if any) untouched and no temp file
behind. Use :func:`atomic_write_text`/``bytes`` for small files and :func:`atomic_path` for files
written by a library (a video encoder, an image writer) that wants a path.

:class:`OutputPlan` is the transaction of a whole command run: every output (files and folders)
is declared and checked up front (exists without ``force``, is one of the run's inputs, folder
missing or read-only, disk full), each is written to a temporary beside its target and all are
moved into place only when the whole run succeeded. Temporaries are named
``.<name>.nf<pid>-<random>.tmp<suffix>``: :func:`scrub_temp_names` turns such a name in a message
back into the real output, and a later run removes the ones a killed process (SIGKILL) left.
"""

from __future__ import annotations

import contextlib
import fnmatch
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from .errors import NurbsfaceError, OutputExistsError

#: the temporaries' name: ``.<target name>.nf<pid>-<random>.tmp<suffix>``
_TEMP_RE = re.compile(r"\.(?P<name>[^/\\]+?)\.nf(?P<pid>\d+)-[A-Za-z0-9_]+\.tmp(?:\.[A-Za-z0-9]+)?")


def _temp_prefix(name: str) -> str:
    return f".{name}.nf{os.getpid()}-"


def is_temp_path(path) -> bool:
    """True when ``path`` is a temporary made by this module (its name has the temp pattern)."""
    return _TEMP_RE.fullmatch(Path(path).name) is not None


def scrub_temp_names(text: str) -> str:
    """``text`` with every temporary's name replaced by the real output's name, so a message
    never names ``.x.glb.nf12-ab3.tmp.glb`` but ``x.glb``."""
    return _TEMP_RE.sub(lambda m: m.group("name"), str(text))


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, owned by someone else
        return True
    return True


def clean_stale_temps(target) -> list[Path]:
    """Remove the temporaries of ``target`` left by a process that no longer runs (a SIGKILL
    mid-write). Temporaries of running processes are left alone. Returns what was removed."""
    target = Path(target)
    folder = target.parent if str(target.parent) else Path(".")
    removed: list[Path] = []
    try:
        entries = list(folder.glob(f".{glob_escape(target.name)}.nf*-*.tmp*"))
    except OSError:
        return removed
    for p in entries:
        m = _TEMP_RE.fullmatch(p.name)
        if m is None or m.group("name") != target.name or _pid_alive(int(m.group("pid"))):
            continue
        with contextlib.suppress(OSError):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
    return removed


def glob_escape(name: str) -> str:
    return re.sub(r"([*?\[])", r"[\1]", name)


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
    if is_temp_path(path):  # already the temporary of an OutputPlan: write it directly
        yield path
        return
    if not force and path.exists():
        raise OutputExistsError(path)
    folder = path.parent if str(path.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    clean_stale_temps(path)
    sfx = path.suffix if suffix is None else suffix
    fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path.name), suffix=f".tmp{sfx}", dir=folder)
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


# --------------------------------------------------------------------------- output plans
#: free space a folder must have before a run writes into it (bytes; an estimate can raise it)
MIN_FREE_BYTES = 4 * 1024 * 1024


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.resolve() == b.resolve():
            return True
    except (OSError, RuntimeError):
        pass
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


class _Out:
    def __init__(self, path: Path, kind: str, pattern: str | None, names, estimate: int):
        self.path = path
        self.kind = kind  # "file" | "folder"
        self.pattern = pattern
        self.names = None if names is None else list(names)
        self.estimate = int(estimate)
        self.tmp: Path | None = None

    def matches(self, name: str) -> bool:
        if self.names is not None:
            return name in self.names
        return fnmatch.fnmatchcase(name, self.pattern or "*")


class OutputPlan:
    """All outputs of one run, written as one transaction.

    ::

        with OutputPlan(force=args.force, inputs=[video, project]) as plan:
            out = plan.file(args.out)              # declare (and check at once)
            seq = plan.folder(args.png_seq, "frame_*.png")
            ...                                    # the long work
            write_track(plan.temp(out))            # write the temporaries
        # here every output is in place; on an exception none was touched

    Declaring an output checks it at once: a second output with the same path, an output that
    is (the same file as) one of ``inputs``, an existing file without ``force``, a folder where a
    file is wanted (or the reverse), a missing or read-only folder, too little free space: each
    is a one-line :class:`NurbsfaceError` naming the output. The temporary (a file, or a folder
    for folder outputs) is made beside the target at once, so "cannot write here" shows before
    any work. On leaving the ``with`` block normally every temporary is fsynced and renamed onto
    its target; a folder output moves its files into the target folder one by one, adding or
    replacing only the files this run wrote (never deleting anything else). On any exception
    (Ctrl+C and SIGTERM included) every temporary is removed and the message of a
    NurbsfaceError/OSError names the real output instead of the temporary.
    """

    def __init__(self, *, force: bool = False, inputs: Iterable = ()):
        self.force = bool(force)
        self.inputs: list[Path] = []
        self._outs: list[_Out] = []
        self._done = False
        for p in inputs:
            self.add_input(p)

    # ---- declaring
    def add_input(self, path) -> None:
        """Also protect ``path`` (no output may be it); checks the outputs declared so far."""
        if path is None or isinstance(path, dict):
            return
        p = Path(path)
        self.inputs.append(p)
        for o in self._outs:
            self._check_input(o, p)

    def _check_input(self, o: _Out, inp: Path) -> None:
        if o.kind == "file":
            if _same_file(o.path, inp):
                raise NurbsfaceError(
                    f"{o.path}: is an input of this command; it would be "
                    "overwritten (write the output somewhere else)"
                )
        else:
            if _same_file(o.path, inp):
                raise NurbsfaceError(f"{o.path}: is an input of this command, not an output folder")
            if _same_file(o.path, inp.parent) and o.matches(inp.name):
                raise NurbsfaceError(
                    f"{o.path}: the input {inp.name} would be overwritten by "
                    "this command's output files (use another folder)"
                )

    def file(self, path, *, estimate: int = 0) -> Path:
        """Declare an output file; returns its (real) path. ``estimate``: bytes it may take."""
        return self._add(Path(path), "file", None, None, estimate)

    def folder(self, path, pattern: str = "*", *, names=None, estimate: int = 0) -> Path:
        """Declare an output folder receiving files named like ``pattern`` (or exactly
        ``names``); returns its path. Existing files of that pattern need ``force``; other
        files in the folder are never touched."""
        return self._add(Path(path), "folder", pattern, names, estimate)

    def _add(self, path: Path, kind: str, pattern, names, estimate) -> Path:
        if self._done:
            raise RuntimeError("this output plan is finished")
        o = _Out(path, kind, pattern, names, estimate)
        for other in self._outs:
            if _same_file(other.path, path):
                raise NurbsfaceError(f"{path}: given as two outputs of this command")
        for inp in self.inputs:
            self._check_input(o, inp)
        self._check_target(o)
        self._make_temp(o)
        self._outs.append(o)
        return path

    def _check_target(self, o: _Out) -> None:
        path = o.path
        if o.kind == "file":
            if path.is_dir():
                raise NurbsfaceError(f"{path}: is a folder (give a file name)")
            if (
                (path.exists() or path.is_symlink())
                and not path.is_file()
                and not path.is_symlink()
            ):
                raise NurbsfaceError(f"{path}: is not a regular file")
            if path.exists() and not self.force:
                raise OutputExistsError(path)
            parent = path.parent if str(path.parent) else Path(".")
        else:
            if path.exists() and not path.is_dir():
                if not self.force:
                    raise OutputExistsError(path, "already exists and is not a folder")
                raise NurbsfaceError(f"{path}: exists and is not a folder")
            if path.is_dir() and not self.force:
                try:
                    clash = sorted(n for n in os.listdir(path) if o.matches(n))
                except OSError as exc:
                    raise NurbsfaceError(
                        f"{path}: cannot list the folder: {exc.strerror}"
                    ) from None
                if clash:
                    raise OutputExistsError(
                        path,
                        f"already holds {clash[0]}"
                        + (f" and {len(clash) - 1} more" if len(clash) > 1 else ""),
                    )
            parent = path.parent if str(path.parent) else Path(".")
        if not parent.is_dir():
            what = "is not a folder" if parent.exists() else "does not exist"
            raise NurbsfaceError(f"{path}: the folder {parent} {what}")
        try:
            free = shutil.disk_usage(parent).free
        except OSError:
            free = None
        need = max(MIN_FREE_BYTES, o.estimate)
        if free is not None and free < need:
            raise NurbsfaceError(
                f"{path}: not enough free space in {parent} "
                f"({free / 1e6:.1f} MB free, needs {need / 1e6:.1f} MB)"
            )

    def _make_temp(self, o: _Out) -> None:
        clean_stale_temps(o.path)
        parent = o.path.parent if str(o.path.parent) else Path(".")
        try:
            if o.kind == "file":
                fd, tmp = tempfile.mkstemp(
                    prefix=_temp_prefix(o.path.name), suffix=f".tmp{o.path.suffix}", dir=parent
                )
                os.close(fd)
            else:
                tmp = tempfile.mkdtemp(prefix=_temp_prefix(o.path.name), suffix=".tmp", dir=parent)
        except OSError as exc:
            raise NurbsfaceError(
                f"{o.path}: cannot write in {parent}: {exc.strerror or exc}"
            ) from None
        o.tmp = Path(tmp)

    # ---- using
    def temp(self, path) -> Path:
        """The temporary to write for the declared output ``path`` (a folder for folders)."""
        p = Path(path)
        for o in self._outs:
            if o.path == p or _same_file(o.path, p):
                assert o.tmp is not None  # _add makes the temporary of every output
                return o.tmp
        raise KeyError(f"{path} is not an output of this plan")

    @property
    def outputs(self) -> list[Path]:
        return [o.path for o in self._outs]

    # ---- finishing
    def commit(self) -> None:
        """Move every temporary into place (call once, after all outputs are written)."""
        if self._done:
            return
        try:
            for o in self._outs:
                assert o.tmp is not None  # _add makes the temporary of every output
                if o.kind == "file":
                    if not o.tmp.exists():
                        raise NurbsfaceError(f"{o.path}: was not written")
                    with open(o.tmp, "rb+") as fh:
                        os.fsync(fh.fileno())
                    try:
                        mode = o.path.stat().st_mode & 0o777
                    except OSError:
                        mode = 0o666 & ~_umask()
                    os.chmod(o.tmp, mode)
            for o in self._outs:
                parent = o.path.parent if str(o.path.parent) else Path(".")
                assert o.tmp is not None
                if o.kind == "file":
                    os.replace(o.tmp, o.path)
                else:
                    o.path.mkdir(exist_ok=True)
                    for name in sorted(os.listdir(o.tmp)):
                        os.replace(o.tmp / name, o.path / name)
                    os.rmdir(o.tmp)
                    _fsync_dir(o.path)
                _fsync_dir(parent)
        except BaseException as exc:
            self.abort()
            _rename_in(exc, self._outs)
            raise
        self._done = True

    def abort(self) -> None:
        """Remove every temporary; the targets stay as they were."""
        self._done = True
        for o in self._outs:
            if o.tmp is None:
                continue
            with contextlib.suppress(OSError):
                if o.tmp.is_dir() and not o.tmp.is_symlink():
                    shutil.rmtree(o.tmp)
                elif o.tmp.exists() or o.tmp.is_symlink():
                    o.tmp.unlink()

    def __enter__(self) -> OutputPlan:
        return self

    def __exit__(self, et, ev, tb):
        if et is None:
            self.commit()
            return False
        self.abort()
        if ev is not None:
            _rename_in(ev, self._outs)
        return False


def _rename_in(exc: BaseException, outs) -> None:
    """Make ``exc`` name the real outputs instead of their temporaries."""
    pairs = [(str(o.tmp), str(o.path)) for o in outs if o.tmp is not None]

    def fix(text):
        if not isinstance(text, str):
            return text
        for a, b in pairs:
            text = text.replace(a, b)
        return scrub_temp_names(text)

    if isinstance(exc, NurbsfaceError):
        if exc.args:
            with contextlib.suppress(Exception):
                exc.args = (fix(exc.args[0]),) + tuple(exc.args[1:])
    elif isinstance(exc, OSError):
        with contextlib.suppress(Exception):
            if exc.filename is not None:
                exc.filename = fix(str(exc.filename))
            if exc.filename2 is not None:
                exc.filename2 = fix(str(exc.filename2))


# --------------------------------------------------------------------------- atomic folders
@contextlib.contextmanager
def atomic_folder(path, *, force: bool = False, pattern: str = "*") -> Iterator[Path]:
    """Yield a fresh temp folder beside ``path``; on success its files move into ``path``.

    Only the files written into the temp folder are added to ``path`` (same-named ones are
    replaced); nothing else in ``path`` is ever deleted. ``force=False`` refuses
    (:class:`OutputExistsError`-like one-line error) when ``path`` already holds files named like
    ``pattern``. On an exception the temp folder is deleted and ``path`` is left as it was.
    When ``path`` is itself the temporary of an :class:`OutputPlan`, it
    is used directly (the plan moves the files at the end of the run).
    """
    path = Path(path)
    if is_temp_path(path):
        path.mkdir(exist_ok=True)
        yield path
        return
    with OutputPlan(force=force) as plan:
        plan.folder(path, pattern)
        yield plan.temp(path)
