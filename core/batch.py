"""Batches of videos on Dask: the same per-video work as the single-video commands, resumable.

``nurbsface batch`` (app/cmd_batch.py) and the Python API are the same thing::

    from dask.distributed import Client
    from nurbsface.core.batch import BatchOptions, find_videos, run_batch

    items = find_videos(["corpus/"], out_dir="out/")
    with Client("tcp://scheduler:8786") as client:        # or local_cluster(...)
        result = run_batch(items, "out/", client, options=BatchOptions(jobs=("lips", "lipsync")))

**One task per video.** :func:`run_batch` submits :func:`process_video` once per video with
nothing but paths and a small options dict; the worker opens the video itself (so workers need
nurbsface installed and the input and output folders on a filesystem they share with the
client) and returns a small JSON-ready row (status, one-line error, timings, per-video figures).
No frame, track or mesh travels over the network.

**Same outputs as the single-video commands.** Per video the jobs call the core functions those
commands call, with their default arguments, so the files match byte for byte: ``lips`` is
``analyze_video`` + ``LipTrack.save`` (+ ``to_csv``) as ``nurbsface lips``; ``lipsync`` is
``render_lipsync`` + ``write_report`` as ``nurbsface lipsync`` (its report holds timings, so
only the video and the figures repeat exactly); ``project`` is ``nurbsface new --video --bake``;
``glb`` is ``nurbsface export PROJECT --glb`` of that project. The lip track is computed once
per video and shared by the jobs (``render_lipsync`` would compute the very same track).

**Atomic per video.** Every output of a video is written to a temporary file beside its target
(one :class:`nurbsface.core.atomic.OutputPlan` per video) and renamed onto it only after all of
that video's jobs succeeded; a failure removes them all. Temporaries left by a worker that was killed are
removed the next time that video is processed.

**Manifest.** ``DIR/batch-manifest.jsonl`` gets one JSON line per finished video (appended by
the client process alone, ``O_APPEND``, one ``write`` per line, ``fsync``). Its rows say input
path, size and modification time (ns), options, outputs, status, error and timings; the last
row of a video wins. A re-run skips a video whose last row is ``done`` with the same input
size, mtime and options and whose outputs still exist; everything else (failed, changed, never
finished) is redone. A torn last line (the client killed mid-write) is ignored and cut off. A
lock file keeps two batches from writing one manifest at the same time.

**Failure isolation.** A corrupt video, a video without lips or any bug gives a ``failed`` row
with a one-line error; a worker that dies (out of memory: the Dask nanny restarts it) makes
Dask give up on that task after ``distributed.scheduler.allowed-failures`` retries
(:func:`local_cluster` sets it) and the video becomes a ``failed`` row too.
"""

from __future__ import annotations

import contextlib
import csv
import fnmatch
import io
import json
import math
import os
import socket
import tempfile
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .atomic import OutputPlan, atomic_write_json, atomic_write_text
from .errors import NurbsfaceError, one_line
from .progress import ProgressFn, report

JOBS = ("lips", "lipsync", "project", "glb")
MANIFEST_NAME = "batch-manifest.jsonl"
LOCK_NAME = ".batch-manifest.lock"
SUMMARY_CSV = "batch-summary.csv"
SUMMARY_JSON = "batch-summary.json"
ROW_FORMAT = "nurbsface-batch-row"
ROW_VERSION = 1
SUMMARY_FORMAT = "nurbsface-batch-summary"
SUMMARY_VERSION = 1
#: suffixes of a text file listing inputs (one path a line)
LIST_SUFFIXES = (".txt", ".lst", ".list")

__all__ = [
    "JOBS",
    "BatchOptions",
    "VideoItem",
    "BatchResult",
    "find_videos",
    "output_paths",
    "process_video",
    "run_batch",
    "read_manifest",
    "Manifest",
    "plan",
    "summary_rows",
    "write_summary",
    "local_cluster",
    "MANIFEST_NAME",
]


# --------------------------------------------------------------------------- options, items
@dataclass(frozen=True)
class BatchOptions:
    """What to make per video. ``jobs`` a subset of :data:`JOBS` (order does not matter);
    ``csv`` also the track as CSV (with ``lips``); ``calibrate`` as ``--calibrate`` of
    ``nurbsface lipsync`` and ``nurbsface new``; ``head_size`` as ``lipsync --head-size``."""

    jobs: tuple[str, ...] = ("lips",)
    csv: bool = False
    calibrate: bool = False
    head_size: int | None = None

    def __post_init__(self):
        jobs = tuple(dict.fromkeys(self.jobs))
        bad = [j for j in jobs if j not in JOBS]
        if bad or not jobs:
            raise NurbsfaceError(
                f"--jobs: unknown job {', '.join(map(repr, bad)) or '(none)'}; "
                f"choose from {', '.join(JOBS)}"
            )
        object.__setattr__(self, "jobs", tuple(j for j in JOBS if j in jobs))
        if self.csv and "lips" not in self.jobs:
            raise NurbsfaceError("--csv needs the lips job (--jobs lips,...)")
        if self.head_size is not None and not 64 <= int(self.head_size) <= 4096:
            raise NurbsfaceError(f"--head-size must be in [64, 4096] pixels, got {self.head_size}")

    def to_dict(self) -> dict:
        return {
            "jobs": list(self.jobs),
            "csv": bool(self.csv),
            "calibrate": bool(self.calibrate),
            "head_size": None if self.head_size is None else int(self.head_size),
        }

    @classmethod
    def from_dict(cls, d: dict) -> BatchOptions:
        return cls(
            jobs=tuple(d.get("jobs", ("lips",))),
            csv=bool(d.get("csv", False)),
            calibrate=bool(d.get("calibrate", False)),
            head_size=d.get("head_size"),
        )


@dataclass(frozen=True)
class VideoItem:
    """One input video: ``path`` absolute, ``rel`` its outputs' base name relative to the output
    folder, POSIX style, without suffix (``"speakers/GRID_swiz3n"``)."""

    path: Path
    rel: str


def output_paths(out_dir, rel: str, options: BatchOptions) -> dict[str, Path]:
    """Targets of one video: ``{kind: path}`` with kinds ``lips`` (``<rel>.lips.json``),
    ``lips_csv`` (``.lips.csv``), ``lipsync`` (``.lipsync.mp4``), ``lipsync_report``
    (``.lipsync.json``), ``project`` (``.project.json``), ``glb`` (``.glb``), as ``options``
    asks."""
    base = Path(out_dir) / rel
    name = base.name
    folder = base.parent
    out: dict[str, Path] = {}
    if "lips" in options.jobs:
        out["lips"] = folder / f"{name}.lips.json"
        if options.csv:
            out["lips_csv"] = folder / f"{name}.lips.csv"
    if "lipsync" in options.jobs:
        out["lipsync"] = folder / f"{name}.lipsync.mp4"
        out["lipsync_report"] = folder / f"{name}.lipsync.json"
    if "project" in options.jobs:
        out["project"] = folder / f"{name}.project.json"
    if "glb" in options.jobs:
        out["glb"] = folder / f"{name}.glb"
    return out


def _is_list_file(p: Path) -> bool:
    return p.suffix.lower() in LIST_SUFFIXES


def _read_list(p: Path) -> list[Path]:
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise NurbsfaceError(f"{p}: a list of videos must be UTF-8 text") from None
    out = []
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        q = Path(s).expanduser()
        out.append(q if q.is_absolute() else p.parent / q)
    return out


def _inside(p: Path, folder: Path | None) -> bool:
    if folder is None:
        return False
    try:
        p.relative_to(folder)
        return True
    except ValueError:
        return False


def find_videos(inputs: Iterable, *, out_dir=None) -> list[VideoItem]:
    """The videos named by ``inputs``: video files, folders (searched recursively for files with
    a video suffix, :data:`nurbsface.core.video.VIDEO_SUFFIXES`; hidden files and anything inside
    ``out_dir`` skipped when it lies below the folder, and ``*.lipsync.mp4`` files inside
    ``out_dir`` always) or text files (``.txt``/``.lst``/``.list``) listing paths, one a line,
    relative to the list's folder, ``#`` comments.

    The outputs mirror the input layout: a video found in folder ``F`` writes under
    ``DIR/<path relative to F>``; a listed video under its path relative to the list's folder
    (its file name if outside); a video named directly under its file name. Raises
    :class:`NurbsfaceError` for an input that does not exist, for no video at all, and when two
    videos would write the same outputs. A path named twice is taken once.
    """
    from .video import VIDEO_SUFFIXES

    out_res = Path(out_dir).resolve() if out_dir is not None else None
    found: list[tuple[Path, Path]] = []  # (absolute path, relative output path with suffix)

    def add_file(p: Path, root: Path | None):
        ap = p.resolve() if p.exists() else Path(os.path.abspath(p))
        rel = Path(ap.name)
        if root is not None and _inside(ap, root):
            rel = ap.relative_to(root)
        found.append((ap, rel))

    for raw in inputs:
        p = Path(raw).expanduser()
        if p.is_dir():
            root = p.resolve()
            # DIR below the searched folder: not searched (its lipsync MP4s are outputs)
            skip_dir = out_res if out_res is not None and not _inside(root, out_res) else None
            for dirpath, dirnames, filenames in os.walk(root):
                d = Path(dirpath)
                dirnames[:] = sorted(
                    n
                    for n in dirnames
                    if not n.startswith(".") and not _inside((d / n).resolve(), skip_dir)
                )
                in_out = _inside(d.resolve(), out_res)
                for n in sorted(filenames):
                    if n.startswith(".") or Path(n).suffix.lower() not in VIDEO_SUFFIXES:
                        continue
                    if in_out and n.endswith(".lipsync.mp4"):  # an output of an earlier batch
                        continue
                    add_file(d / n, root)
        elif p.is_file() and _is_list_file(p):
            root = p.parent.resolve()
            for q in _read_list(p):
                add_file(q, root)
        elif p.exists():
            add_file(p, None)
        else:
            raise NurbsfaceError(f"{p}: no such file or folder")
    items: list[VideoItem] = []
    seen: dict[Path, VideoItem] = {}
    by_rel: dict[str, Path] = {}
    for ap, rel in found:
        if ap in seen:
            continue
        r = rel.with_suffix("").as_posix()
        if r in by_rel:
            raise NurbsfaceError(
                f"{by_rel[r]} and {ap} would write the same outputs ({r}.*): "
                "rename one or run them in separate batches"
            )
        by_rel[r] = ap
        it = VideoItem(ap, r)
        seen[ap] = it
        items.append(it)
    if not items:
        raise NurbsfaceError("no video found in " + ", ".join(str(x) for x in inputs))
    return items


# --------------------------------------------------------------------------- worker side
def _finite(x):
    """``x`` with non-finite floats as None (rows are strict JSON)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _clean_stale_temps(targets: Iterable[Path]) -> None:
    """Remove temporaries of ``targets`` left by an earlier, killed attempt (the names
    core/atomic.py gives: ``.<name>.<tag>.tmp<suffix>``, nested ones with two dots), whatever
    process made them: the manifest lock says no other batch writes here, and a worker killed
    on another host has a pid that means nothing on this one."""
    by_folder: dict[Path, list[str]] = {}
    for t in targets:
        by_folder.setdefault(t.parent, []).append(t.name)
    for folder, names in by_folder.items():
        try:
            entries = os.listdir(folder)
        except OSError:
            continue
        pats = [f".{n}.*.tmp*" for n in names] + [f"..{n}.*.tmp*" for n in names]
        for e in entries:
            if any(fnmatch.fnmatchcase(e, pat) for pat in pats):
                with contextlib.suppress(OSError):
                    os.unlink(folder / e)


def _make_project(src: Path, track, calibrate: bool):
    """The project ``nurbsface new P --video src --bake [--calibrate]`` makes (app/cmd_new.py),
    from the lip track of ``src``."""
    from . import lipsync as L
    from .commands import BakeLipTrack
    from .muscles import MuscleSet
    from .project import Project
    from .scene import Scene
    from .timeline import LipSource, Timeline

    project = Project()
    project.timeline = Timeline(
        fps=float(track.fps),
        duration=len(track.frames) / float(track.fps),
        lip_source=LipSource(data=track.to_dict()),
    )
    project.video = src.resolve()
    scene = Scene.from_project(project)
    if calibrate:
        result, muscles = scene.lip_result, scene.muscles
        assert result is not None and isinstance(muscles, MuscleSet)  # the project has a lip source
        project.gains = L.calibrate(
            result, scene.mesh, muscles.deform, muscles.names, base=project.gains
        )
        scene = Scene.from_project(project)
    BakeLipTrack(project.timeline, scene.lip_bake_tracks()).do()
    return project


def _median(values) -> float | None:
    v = sorted(x for x in values if x is not None and math.isfinite(x))
    if not v:
        return None
    m = len(v) // 2
    return float(v[m]) if len(v) % 2 else float(0.5 * (v[m - 1] + v[m]))


def _run_jobs(src: Path, tmp: dict[str, Path], options: BatchOptions, timings: dict) -> dict:
    """Do the jobs of one video, writing into the temporaries ``tmp``; returns its figures."""
    from .lips.track import analyze_video

    t = time.perf_counter()
    track = analyze_video(src)  # smooth=True: the default of `nurbsface lips` and the others
    timings["lips"] = time.perf_counter() - t
    n = len(track.frames)
    found = [f for f in track.frames if f.found]
    figures: dict = {
        "frames": n,
        "found_fraction": len(found) / max(n, 1),
        "median_confidence": _median(f.confidence for f in found),
        "fps": float(track.fps),
        "notes": list(track.notes),
    }
    if not found:
        from .video import is_grayscale_video

        hint = (
            " (the video is grayscale: lips are found by their colour, use a colour video)"
            if is_grayscale_video(src)
            else ""
        )
        raise NurbsfaceError(f"{src}: no lips found in any frame{hint}")  # as `nurbsface new`
    if "lips" in tmp:
        track.save(tmp["lips"])
        if "lips_csv" in tmp:
            track.to_csv(tmp["lips_csv"])
    if "lipsync" in tmp:
        from .lipsync_video import render_lipsync, write_report

        t = time.perf_counter()
        run_ = render_lipsync(
            src,
            tmp["lipsync"],
            track=track,
            calibrate=options.calibrate,
            force=True,
            head_size=options.head_size,
        )
        write_report(tmp["lipsync_report"], run_)
        timings["lipsync"] = time.perf_counter() - t
        med = run_.report().get("median_error") or {}
        figures["fidelity_median"] = {k: med.get(k) for k in ("w", "h1", "h2", "gap")}
    if "project" in tmp or "glb" in tmp:
        t = time.perf_counter()
        project = _make_project(src, track, options.calibrate)
        if "project" in tmp:
            project.save(tmp["project"])
            proj_file = tmp["project"]
            scratch = None
        else:  # the glb alone: the project goes through a scratch file as `export` reads one
            fd, scratch = tempfile.mkstemp(
                prefix=f".{tmp['glb'].name}.", suffix=".tmp.json", dir=tmp["glb"].parent
            )
            os.close(fd)
            project.save(scratch)
            proj_file = Path(scratch)
        timings["project"] = time.perf_counter() - t
        try:
            if "glb" in tmp:
                from . import export as E
                from .project import Project
                from .scene import Scene

                t = time.perf_counter()
                scene = Scene.from_project(Project.load(proj_file))
                res = E.export_glb(scene, tmp["glb"], force=True)
                timings["glb"] = time.perf_counter() - t
                figures["glb_targets"] = len(res.get("targets", []))
                if "rig_error" in res:
                    figures["glb_rig_rms_mm"] = res["rig_error"].get("rms_mm")
        finally:
            if scratch is not None:
                with contextlib.suppress(OSError):
                    os.unlink(scratch)
    return figures


def _base_row(path, rel: str, options: dict) -> dict:
    from nurbsface import __version__

    return {
        "format": ROW_FORMAT,
        "version": ROW_VERSION,
        "nurbsface": __version__,
        "input": str(path),
        "rel": rel,
        "size": None,
        "mtime_ns": None,
        "options": options,
        "outputs": {},
        "status": "failed",
        "error": None,
        "figures": {},
        "timings": {},
    }


def process_video(path: str, out_dir: str, rel: str, options: dict) -> dict:
    """Run the jobs of one video (on a Dask worker, or anywhere) and return its manifest row.

    ``path`` the input video, ``out_dir`` the batch's output folder, ``rel`` the outputs' base
    name (:class:`VideoItem`), ``options`` :meth:`BatchOptions.to_dict`. All outputs appear
    together or not at all. Never raises for a bad video: the row's ``status`` is ``"done"`` or
    ``"failed"`` with a one-line ``error`` (and a ``traceback`` for a bug).
    """
    t0 = time.perf_counter()
    row = _base_row(path, rel, options)
    row["started"] = time.time()
    row["host"] = socket.gethostname()
    row["pid"] = os.getpid()
    timings: dict = {}
    src = Path(path)
    try:
        opts = BatchOptions.from_dict(options)
        st = src.stat()
        row["size"], row["mtime_ns"] = int(st.st_size), int(st.st_mtime_ns)
        targets = output_paths(out_dir, rel, opts)
        _clean_stale_temps(targets.values())
        for p in targets.values():
            p.parent.mkdir(parents=True, exist_ok=True)
        # one transaction per video: every output checked (not an input, space) and written to
        # a temporary beside it; all renamed into place only when every job succeeded
        with OutputPlan(force=True, inputs=[src]) as plan:
            tmp = {k: plan.temp(plan.file(p)) for k, p in targets.items()}
            figures = _run_jobs(src, tmp, opts, timings)
        row["figures"] = figures
        row["outputs"] = {
            k: Path(p).relative_to(Path(out_dir)).as_posix() for k, p in targets.items()
        }
        row["status"] = "done"
    except NurbsfaceError as exc:
        row["error"] = one_line(str(exc))
    except FileNotFoundError as exc:
        row["error"] = one_line(f"{exc.filename or src}: no such file")
    except OSError as exc:
        name = f"{exc.filename}: " if getattr(exc, "filename", None) else f"{src}: "
        row["error"] = one_line(f"{name}{exc.strerror or exc}")
    except MemoryError:
        row["error"] = one_line(f"{src}: out of memory")
    except Exception as exc:  # a bug: still one row, the batch goes on
        row["error"] = one_line(f"{src}: internal error: {type(exc).__name__}: {exc}")
        row["traceback"] = traceback.format_exc(limit=20)
    if row["status"] != "done":
        row["figures"] = {}
    timings["total"] = time.perf_counter() - t0
    row["timings"] = {k: round(v, 4) for k, v in timings.items()}
    row["finished"] = time.time()
    return _finite(row)


# --------------------------------------------------------------------------- manifest
def read_manifest(path) -> tuple[list[dict], int]:
    """The rows of a manifest file and how many lines could not be read (a torn last line, cut
    by a kill in mid-write, is not counted). A missing file is ``([], 0)``."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return [], 0
    rows: list[dict] = []
    bad = 0
    lines = data.split(b"\n")
    torn = lines[-1] != b""  # the file does not end in a newline: the last line is torn
    for i, raw in enumerate(lines):
        if not raw.strip():
            continue
        try:
            row = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            if not (torn and i == len(lines) - 1):
                bad += 1
            continue
        if (
            isinstance(row, dict)
            and row.get("format") == ROW_FORMAT
            and isinstance(row.get("rel"), str)
        ):
            rows.append(row)
        else:
            bad += 1
    return rows, bad


def _latest(rows: Iterable[dict]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for r in rows:
        out[r["rel"]] = r
    return out


class Manifest:
    """The manifest of an output folder, open for appending (a context manager).

    Entering takes the folder's lock (:class:`NurbsfaceError` when another batch holds it),
    reads the rows (:attr:`rows`, :attr:`bad_lines`) and cuts a torn last line off, so the next
    row starts on a line of its own. :meth:`append` writes one row as one line: one ``write``
    on an ``O_APPEND`` descriptor, then ``fsync``.
    """

    def __init__(self, out_dir):
        self.out_dir = Path(out_dir)
        self.path = self.out_dir / MANIFEST_NAME
        self.rows: list[dict] = []
        self.bad_lines = 0
        self._fd: int | None = None
        self._lock_fd: int | None = None

    def __enter__(self) -> Manifest:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._lock()
        try:
            self.rows, self.bad_lines = read_manifest(self.path)
            self._cut_torn_tail()
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        except BaseException:
            self._unlock()
            raise
        return self

    def _lock(self) -> None:
        self._lock_fd = os.open(self.out_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            import fcntl
        except ImportError:  # Windows: no advisory locks; one batch per folder is up to the user
            return
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self._lock_fd)
            self._lock_fd = None
            raise NurbsfaceError(
                f"{self.out_dir}: another nurbsface batch is writing to this "
                "folder (its manifest is locked)"
            ) from None

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the descriptor releases the flock
            self._lock_fd = None

    def _cut_torn_tail(self) -> None:
        try:
            size = self.path.stat().st_size
        except FileNotFoundError:
            return
        if size == 0:
            return
        with open(self.path, "rb+") as fh:
            fh.seek(-1, os.SEEK_END)
            if fh.read(1) == b"\n":
                return
            fh.seek(0)
            keep = fh.read().rfind(b"\n") + 1
            fh.truncate(keep)
            fh.flush()
            os.fsync(fh.fileno())

    def append(self, row: dict) -> None:
        if self._fd is None:
            raise RuntimeError("manifest is not open")
        line = (
            json.dumps(_finite(row), allow_nan=False, ensure_ascii=False, separators=(",", ":"))
            + "\n"
        ).encode("utf-8")
        n = os.write(self._fd, line)
        if n != len(line):
            raise OSError(f"{self.path}: short write ({n} of {len(line)} bytes; disk full?)")
        os.fsync(self._fd)
        self.rows.append(row)

    def latest(self) -> dict[str, dict]:
        """The last row of every video (by ``rel``)."""
        return _latest(self.rows)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        self._unlock()

    def __exit__(self, *exc):
        self.close()
        return False


def _is_current(row: dict | None, item: VideoItem, out_dir: Path, options: dict) -> bool:
    """True when ``row`` says ``item`` is done with these options, the input has not changed
    (size and mtime) and every output is still there."""
    if not row or row.get("status") != "done" or row.get("input") != str(item.path):
        return False
    if row.get("options") != options:
        return False
    try:
        st = item.path.stat()
    except OSError:
        return False
    if row.get("size") != st.st_size or row.get("mtime_ns") != st.st_mtime_ns:
        return False
    outs = row.get("outputs")
    if not isinstance(outs, dict) or not outs:
        return False
    return all(isinstance(p, str) and (out_dir / p).is_file() for p in outs.values())


def plan(
    items: Sequence[VideoItem],
    latest: dict[str, dict],
    out_dir,
    options: BatchOptions,
    force: bool = False,
) -> tuple[list[VideoItem], list[dict]]:
    """Split ``items`` into (to do, rows of the ones already done and unchanged)."""
    out_dir = Path(out_dir)
    opts = options.to_dict()
    todo: list[VideoItem] = []
    done: list[dict] = []
    for it in items:
        row = latest.get(it.rel)
        if not force and row is not None and _is_current(row, it, out_dir, opts):
            done.append(row)
        else:
            todo.append(it)
    return todo, done


# --------------------------------------------------------------------------- client side
@dataclass
class BatchResult:
    """What :func:`run_batch` did: ``rows`` of the videos processed in this run (in the order
    they finished), ``skipped`` the rows of videos already done, ``stopped`` True when
    ``fail_fast`` stopped it, ``seconds`` its wall time."""

    rows: list[dict] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    stopped: bool = False
    seconds: float = 0.0
    bad_manifest_lines: int = 0

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.rows if r.get("status") != "done"]

    def all_rows(self) -> list[dict]:
        return list(self.skipped) + list(self.rows)


def _worker_lost_row(item: VideoItem, options: dict, exc: BaseException) -> dict:
    row = _base_row(item.path, item.rel, options)
    name = type(exc).__name__
    if name == "KilledWorker":
        msg = (
            f"{item.path}: the worker processing it died (out of memory or killed) and Dask "
            "gave up on it"
        )
    else:
        msg = f"{item.path}: task failed: {name}: {exc}"
    row["error"] = one_line(msg)
    try:
        st = item.path.stat()
        row["size"], row["mtime_ns"] = int(st.st_size), int(st.st_mtime_ns)
    except OSError:
        pass
    row["finished"] = time.time()
    return row


def _capacity(client, in_flight: int | None) -> int:
    if in_flight:
        return int(in_flight)
    try:
        return max(1, sum(client.nthreads().values()))
    except Exception:  # the scheduler is briefly unreachable: keep one video going
        return 1


def run_batch(
    items: Sequence[VideoItem],
    out_dir,
    client,
    *,
    options: BatchOptions | None = None,
    force: bool = False,
    fail_fast: bool = False,
    progress: ProgressFn | None = None,
    on_row: Callable[[dict], None] | None = None,
    task: Callable | None = None,
    in_flight: int | None = None,
) -> BatchResult:
    """Process ``items`` on the Dask ``client``: one task per video not already done.

    ``out_dir`` must be reachable by the workers at the same path (a shared filesystem).
    ``force`` redoes videos the manifest says are done; ``fail_fast`` cancels what is left at
    the first failed video. ``progress(done, total, label)`` after each finished video;
    ``on_row(row)`` too, after its row is in the manifest. ``task`` replaces
    :func:`process_video` (same signature and return, importable on the workers).

    ``in_flight``: videos submitted at a time; default the cluster's worker threads (asked
    again after every video, so workers that join or leave count). No more than that: Dask
    counts a task as having killed a worker when it was merely queued on a worker that died
    (``KilledWorker`` after ``allowed-failures`` deaths), so with one video per worker thread
    only the video that made its worker run out of memory is blamed. An adaptive cluster that
    scales on pending work wants a larger number.

    KeyboardInterrupt (Ctrl+C, or SIGTERM turned into it by the caller) cancels the tasks in
    flight and propagates; what finished is in the manifest.
    """
    from dask.distributed import as_completed

    options = options or BatchOptions()
    task = task or process_video
    out_dir = Path(out_dir).resolve()
    opts = options.to_dict()
    t0 = time.perf_counter()
    result = BatchResult()
    with Manifest(out_dir) as man:
        result.bad_manifest_lines = man.bad_lines
        todo, result.skipped = plan(items, man.latest(), out_dir, options, force)
        total = len(todo)
        report(progress, 0, total, "")
        queue = iter(todo)
        running: dict = {}
        seq = [0]
        ac = as_completed()

        def submit_one() -> bool:
            it = next(queue, None)
            if it is None:
                return False
            fut = client.submit(
                task,
                str(it.path),
                str(out_dir),
                it.rel,
                opts,
                pure=False,
                key=f"nurbsface-batch-{seq[0]}-{os.urandom(4).hex()}",
            )
            seq[0] += 1
            running[fut] = it
            ac.add(fut)
            return True

        def refill() -> None:
            want = _capacity(client, in_flight) - len(running)
            for _ in range(max(want, 0 if running else 1)):
                if not submit_one():
                    break

        n_failed = 0
        try:
            refill()
            for fut in ac:
                it = running.pop(fut)
                if fut.status == "finished":
                    row = fut.result()
                elif fut.status == "cancelled":
                    continue
                else:
                    row = _worker_lost_row(it, opts, fut.exception())
                fut.release()
                man.append(row)
                result.rows.append(row)
                if row.get("status") != "done":
                    n_failed += 1
                if on_row is not None:
                    on_row(row)
                el = time.perf_counter() - t0
                done = len(result.rows)
                report(
                    progress,
                    done,
                    total,
                    f"{done / el:.2f} videos/s" + (f", {n_failed} failed" if n_failed else ""),
                )
                if fail_fast and row.get("status") != "done":
                    result.stopped = True
                    break
                refill()
        finally:
            if running:
                client.cancel(list(running))
    result.seconds = time.perf_counter() - t0
    return result


#: Dask's nanny starts workers with ``MALLOC_TRIM_THRESHOLD_=65536`` to hand freed memory back
#: to the OS; setting it turns off glibc's adaptive mmap threshold, so every frame-sized NumPy
#: temporary is a fresh mmap (page faults, zeroing). Measured on a loaded 2-core machine (best
#: of 5 videos, 5 process pairs): the lip analysis was 1.0-2.4x slower with the variable set. A
#: video task's memory is bounded (frames are streamed), so the batch's local cluster leaves it
#: unset (a ``None`` value unsets it).
_MALLOC_TRIM_KEY = "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"


def local_cluster(
    n_workers: int | None = None,
    *,
    memory_limit="auto",
    allowed_failures: int = 1,
    dashboard: bool = True,
    silence_logs: int | None = None,
):
    """A Dask ``LocalCluster`` for batches: one single-threaded worker process per core (or
    ``n_workers``), each under a nanny that restarts it when it passes ``memory_limit``
    (per worker: ``"2GiB"``, bytes, a fraction of RAM, or ``"auto"``: the RAM split evenly);
    ``allowed_failures`` retries of a video whose worker died before it is reported failed.
    The workers run without Dask's ``MALLOC_TRIM_THRESHOLD_`` (see :data:`_MALLOC_TRIM_KEY`)."""
    import logging

    import dask
    from dask.distributed import LocalCluster

    if n_workers is None:
        n_workers = available_cores()
    with dask.config.set(
        {"distributed.scheduler.allowed-failures": int(allowed_failures), _MALLOC_TRIM_KEY: None}
    ):
        return LocalCluster(
            n_workers=int(n_workers),
            threads_per_worker=1,
            processes=True,
            memory_limit=memory_limit,
            dashboard_address=":0",  # any free port, never a clash
            scheduler_kwargs=None if dashboard else {"dashboard": False},
            silence_logs=logging.ERROR if silence_logs is None else silence_logs,
        )


def _warm_worker() -> None:
    """Import what a video task needs (numpy, OpenCV, PyAV, the lip tracker), so a worker pays
    its imports when it starts, not inside the first video's timing; OpenCV to one thread."""
    import cv2

    cv2.setNumThreads(1)
    from . import video  # noqa: F401
    from .lips import track  # noqa: F401


def single_thread_plugin(*, ignore_sigint: bool = False):
    """A Dask worker plugin (``client.register_plugin(single_thread_plugin())``) that keeps
    OpenCV to one thread in each worker process (one task per worker thread already uses the
    cores; OpenCV's own pool would only oversubscribe them) and imports the lip tracker ahead.
    Dask applies it to every worker, those that join later and those its nanny restarts.
    (BLAS threads are already one: the nanny sets ``OMP_NUM_THREADS=1``.)

    ``ignore_sigint``: the workers ignore Ctrl+C (for a local cluster, whose worker processes
    share the terminal: the client alone handles it and closes them, instead of every worker
    printing its own KeyboardInterrupt)."""
    from distributed import WorkerPlugin

    class SingleThreadWorker(WorkerPlugin):
        name = "nurbsface-single-thread"

        def setup(self, worker):
            _warm_worker()
            if ignore_sigint:
                import signal

                with contextlib.suppress(ValueError):  # not the main thread: leave it
                    signal.signal(signal.SIGINT, signal.SIG_IGN)

    return SingleThreadWorker()


def available_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


# --------------------------------------------------------------------------- summary
SUMMARY_COLUMNS = (
    "rel",
    "status",
    "error",
    "frames",
    "found_pct",
    "median_confidence",
    "fidelity_w",
    "fidelity_h1",
    "fidelity_h2",
    "fidelity_gap",
    "wall_s",
    "this_run",
    "input",
)


def summary_rows(result_rows: Iterable[dict], skipped: Iterable[dict] = ()) -> list[dict]:
    """One flat record per video, worst first: failed videos, then by lowest found %, largest
    median fidelity error, lowest median confidence."""
    out = []
    for this_run, rows in ((True, result_rows), (False, skipped)):
        for r in rows:
            f = r.get("figures") or {}
            fid = f.get("fidelity_median") or {}
            ff = f.get("found_fraction")
            out.append(
                {
                    "rel": r.get("rel"),
                    "status": r.get("status"),
                    "error": r.get("error") or "",
                    "frames": f.get("frames"),
                    "found_pct": None if ff is None else round(100.0 * ff, 2),
                    "median_confidence": f.get("median_confidence"),
                    "fidelity_w": fid.get("w"),
                    "fidelity_h1": fid.get("h1"),
                    "fidelity_h2": fid.get("h2"),
                    "fidelity_gap": fid.get("gap"),
                    "wall_s": (r.get("timings") or {}).get("total"),
                    "this_run": this_run,
                    "input": r.get("input"),
                }
            )

    def worst(s):
        fids = [
            s[k]
            for k in ("fidelity_w", "fidelity_h1", "fidelity_h2", "fidelity_gap")
            if s[k] is not None
        ]
        return (
            s["status"] == "done",
            s["found_pct"] if s["found_pct"] is not None else -1.0,
            -max(fids) if fids else 0.0,
            s["median_confidence"] if s["median_confidence"] is not None else -1.0,
            s["rel"] or "",
        )

    out.sort(key=worst)
    return _finite(out)


def write_summary(
    out_dir, records: list[dict], *, seconds: float | None = None
) -> tuple[Path, Path]:
    """Write ``batch-summary.csv`` and ``batch-summary.json`` (atomically) into ``out_dir``."""
    out_dir = Path(out_dir)
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(SUMMARY_COLUMNS)
    for s in records:
        wr.writerow(["" if s.get(k) is None else s.get(k) for k in SUMMARY_COLUMNS])
    p_csv, p_json = out_dir / SUMMARY_CSV, out_dir / SUMMARY_JSON
    atomic_write_text(p_csv, buf.getvalue())
    n_failed = sum(s["status"] != "done" for s in records)
    atomic_write_json(
        p_json,
        {
            "format": SUMMARY_FORMAT,
            "version": SUMMARY_VERSION,
            "videos": len(records),
            "failed": n_failed,
            "seconds": None if seconds is None else round(seconds, 3),
            "rows": records,
        },
    )
    return p_csv, p_json
