"""Project files: one JSON file holding everything an animation needs.

Layout (``version`` 1; every field required, ``null`` where optional)::

    {"format": "nurbsface-project", "version": 1,
     "mesh": "builtin" | "<path>",
     "landmarks": null | {"path": "<path>"} | {"embedded": {"format": "nurbsface-landmarks", ...}},
     "muscles": null | {"format": "...", ...}        (the muscle set, validated by core/muscles.py),
     "timeline": {"fps", "duration", "tracks", "events", "lip_source"}   (core/timeline.py;
                  the lip track is the timeline's lip source: {"path": ...} or {"embedded": ...}),
     "video": null | "<path>",
     "gains": {"rows": {muscle: {feature: gain}}, "neutral_frame": null | int,
               "relaxed_fraction": (0, 1]}      (core/lipsync.py Gains: S and the neutral reference),
     "render": {"size": [w, h], "view": "front"|..., "background": [r, g, b] (0-255), "fps": > 0}}

Paths are stored relative to the project file's folder (POSIX separators), held absolute in
memory, so a project folder can be moved and "save as" elsewhere re-relativises them.

The file is canonical: sorted keys, indent 1, floats in Python's shortest round-trip form
(``repr``), so save -> load -> save gives the same bytes. Saves are atomic
(:mod:`nurbsface.core.atomic`); loading never writes. A bad file raises :class:`FileFormatError`
``"<file>: <field path>: <problem>"``.

Autosave: :func:`autosave_path` (``.<stem>.autosave.json`` beside the project),
:func:`write_autosave`, :func:`find_recovery` (the autosave when newer than the project),
:func:`load_recovery`; a successful :meth:`Project.save` deletes the autosave.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from psygnal import Signal

from .atomic import atomic_path
from .camera import VIEWS as RENDER_VIEWS  # plain numpy module, no rendering import
from .errors import FileFormatError, NurbsfaceError
from .jsonio import Reader, read_json
from .lipsync import Gains, default_gains
from .muscles import MuscleSet
from .timeline import Timeline

__all__ = [
    "PROJECT_FORMAT",
    "PROJECT_VERSION",
    "BUILTIN_MESH",
    "RENDER_VIEWS",
    "RenderSettings",
    "Project",
    "autosave_path",
    "write_autosave",
    "find_recovery",
    "load_recovery",
    "dumps",
    "FRAME_COUNT_SLACK",
    "track_video_mismatch",
    "video_timing",
    "timeline_is_the_videos",
    "check_track_matches_video",
]

PROJECT_FORMAT = "nurbsface-project"
PROJECT_VERSION = 1
BUILTIN_MESH = "builtin"
LANDMARKS_FORMAT = "nurbsface-landmarks"
LIPTRACK_FORMAT = "nurbsface-liptrack"

_TOP_FIELDS = (
    "format",
    "version",
    "mesh",
    "landmarks",
    "muscles",
    "timeline",
    "video",
    "gains",
    "render",
)
_FIELDS = ("mesh", "landmarks", "muscles", "timeline", "video", "gains", "render")


def dumps(obj) -> str:
    """The canonical project JSON text (sorted keys, indent 1, no NaN, trailing newline)."""
    return "".join(_iterencode(obj))


def _iterencode(obj):
    enc = json.JSONEncoder(sort_keys=True, indent=1, ensure_ascii=False, allow_nan=False)
    yield from enc.iterencode(obj)
    yield "\n"


@dataclasses.dataclass(frozen=True)
class RenderSettings:
    """Output settings: ``size`` (w, h) pixels, camera ``view`` preset (core/camera.py VIEWS),
    ``background`` (r, g, b) 0-255, ``fps`` of rendered videos."""

    FIELDS = ("size", "view", "background", "fps")  # the stored record's fields

    size: tuple[int, int] = (800, 800)
    view: str = "front"
    background: tuple[int, int, int] = (38, 41, 48)
    fps: float = 25.0

    def __post_init__(self):
        size = tuple(self.size)
        if len(size) != 2 or not all(
            isinstance(s, int) and not isinstance(s, bool) and 16 <= s <= 8192 for s in size
        ):
            raise NurbsfaceError(f"render size must be two integers in 16..8192, got {self.size!r}")
        bg = tuple(self.background)
        if len(bg) != 3 or not all(
            isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in bg
        ):
            raise NurbsfaceError(
                f"render background must be three integers 0..255, got {self.background!r}"
            )
        if self.view not in RENDER_VIEWS:
            raise NurbsfaceError(
                f"render view must be one of {', '.join(RENDER_VIEWS)}, got {self.view!r}"
            )
        fps = float(self.fps)
        if not 0 < fps <= 1000:
            raise NurbsfaceError(f"render fps must be in (0, 1000], got {self.fps!r}")
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "background", bg)
        object.__setattr__(self, "fps", fps)

    def replace(self, **changes) -> RenderSettings:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return {
            "size": list(self.size),
            "view": self.view,
            "background": list(self.background),
            "fps": self.fps,
        }


def _field(name: str, doc: str) -> property:
    return property(lambda self: self._values[name], lambda self, v: self._set(name, v), doc=doc)


def _abspath(p) -> Path:
    return Path(os.path.abspath(os.fspath(p)))


class Project:
    """Everything an animation needs; the editor's document.

    Attributes (each a property; setting one emits ``field_changed(name)`` then ``changed()``,
    so ``SetValue(project, "gains", None, new)`` is an undoable edit):

    - ``mesh``: ``"builtin"`` or an absolute :class:`Path`;
    - ``landmarks``: None, a Path, or an embedded ``{name: vertex_index}``;
    - ``muscles``: None or a :class:`~nurbsface.core.muscles.MuscleSet` (a dict given is parsed
      into one; it is serialised again only on save);
    - ``timeline``: :class:`Timeline` (its ``changed`` is relayed as ``field_changed("timeline")``);
    - ``video``: None or a Path; the lip track is ``timeline.lip_source``;
    - ``gains``: :class:`nurbsface.core.lipsync.Gains` (S of Tang eq. 13 + the neutral reference);
    - ``render``: :class:`RenderSettings`;
    - ``path``: the file it was loaded from / last saved to (None for a new project).
    """

    field_changed = Signal(str)
    changed = Signal()
    saved = Signal(object)  # Path

    mesh = _field("mesh", '"builtin" or the absolute Path of the mesh file.')
    landmarks = _field("landmarks", "None, a Path, or an embedded {name: vertex_index}.")
    muscles = _field("muscles", "None or the MuscleSet (a dict given is parsed into one).")
    timeline = _field("timeline", "The Timeline.")
    video = _field("video", "None or the absolute Path of the video.")
    gains = _field("gains", "lipsync.Gains: S of Tang eq. 13 and the neutral-reference choice.")
    render = _field("render", "RenderSettings.")

    def __init__(
        self,
        mesh: str | Path = BUILTIN_MESH,
        landmarks=None,
        muscles=None,
        timeline: Timeline | None = None,
        video=None,
        gains: Gains | None = None,
        render: RenderSettings | None = None,
        path=None,
    ):
        self._values: dict[str, Any] = {}
        self._timeline: Timeline | None = None
        self.path = None if path is None else _abspath(path)
        self._set("mesh", mesh, emit=False)
        self._set("landmarks", landmarks, emit=False)
        self._set("muscles", muscles, emit=False)
        self._set("timeline", timeline if timeline is not None else Timeline(), emit=False)
        self._set("video", video, emit=False)
        # the shipped gains of the built-in head; a project on another head gets gains measured
        # on that head when it is made (``nurbsface new --mesh``: lipsync.gains_for)
        self._set("gains", gains if gains is not None else default_gains(), emit=False)
        self._set("render", render or RenderSettings(), emit=False)

    # --- fields -----------------------------------------------------------------------------
    def _normalise(self, name: str, value):
        if name == "mesh":
            if value == BUILTIN_MESH:
                return BUILTIN_MESH
            return _abspath(value)
        if name in ("video",):
            return None if value is None else _abspath(value)
        if name == "landmarks":
            if value is None:
                return None
            if isinstance(value, Mapping):
                return {str(k): int(v) for k, v in value.items()}
            return _abspath(value)
        if name == "muscles":
            if isinstance(value, Mapping):
                if not isinstance(value.get("format"), str):
                    raise NurbsfaceError("muscle set dict needs a 'format' string")
                return MuscleSet.from_dict(dict(value), self.path or "project")
            if value is not None and not isinstance(value, MuscleSet):
                raise NurbsfaceError("muscles must be None, a MuscleSet or its dict")
            return value
        if name == "timeline":
            if not isinstance(value, Timeline):
                raise NurbsfaceError("timeline must be a Timeline")
            return value
        if name == "gains":
            if not isinstance(value, Gains):
                raise NurbsfaceError("gains must be a lipsync.Gains")
            return value
        if name == "render":
            if not isinstance(value, RenderSettings):
                raise NurbsfaceError("render must be RenderSettings")
            return value
        raise AttributeError(name)

    def _set(self, name: str, value, emit: bool = True) -> None:
        value = self._normalise(name, value)
        if name == "muscles":
            self._watch_muscles(value)
        if name == "timeline":
            if self._timeline is not None:
                self._timeline.changed.disconnect(self._on_timeline_changed)
            self._timeline = value
            value.changed.connect(self._on_timeline_changed)
        self._values[name] = value
        if emit:
            self.field_changed.emit(name)
            self.changed.emit()

    def _watch_muscles(self, value) -> None:
        old = self._values.get("muscles")
        if old is not None:
            old.changed.disconnect(self._on_muscles_changed)
        if value is not None:
            value.changed.connect(self._on_muscles_changed)

    def _on_muscles_changed(self, *_args) -> None:
        self.field_changed.emit("muscles")
        self.changed.emit()

    def _on_timeline_changed(self) -> None:
        self.field_changed.emit("timeline")
        self.changed.emit()

    @property
    def folder(self) -> Path | None:
        return None if self.path is None else self.path.parent

    def mesh_path(self) -> Path | None:
        """The mesh file, or None for the built-in head."""
        return None if self.mesh == BUILTIN_MESH else self.mesh

    def muscle_set(self) -> MuscleSet | None:
        """The project's MuscleSet (``muscles``), or None when it has none."""
        return self._values["muscles"]

    # --- serialisation ----------------------------------------------------------------------
    def to_dict(self, folder=None) -> dict:
        """The JSON-ready dict, paths relative to ``folder`` (default: the project's folder)."""
        folder = _abspath(folder) if folder is not None else (self.folder or _abspath("."))

        def rel(p: Path) -> str:
            try:
                return Path(os.path.relpath(p, folder)).as_posix()
            except ValueError:  # another drive (Windows): keep it absolute
                return p.as_posix()

        v = self._values
        lm = v["landmarks"]
        landmarks: dict[str, object] | None
        if lm is None:
            landmarks = None
        elif isinstance(lm, dict):
            landmarks = {
                "embedded": {"format": LANDMARKS_FORMAT, "version": 1, "landmarks": dict(lm)}
            }
        else:
            landmarks = {"path": rel(lm)}
        muscles = None if v["muscles"] is None else v["muscles"].to_dict()
        return {
            "format": PROJECT_FORMAT,
            "version": PROJECT_VERSION,
            "mesh": BUILTIN_MESH if v["mesh"] == BUILTIN_MESH else rel(v["mesh"]),
            "landmarks": landmarks,
            "muscles": muscles,
            "timeline": v["timeline"].to_dict(relpath=rel),
            "video": None if v["video"] is None else rel(v["video"]),
            "gains": v["gains"].to_dict(),
            "render": v["render"].to_dict(),
        }

    def save(self, path=None) -> Path:
        """Write the project atomically to ``path`` (default: ``self.path``) and delete its
        autosave. Paths inside are made relative to the new location. Returns the path."""
        target = _abspath(path) if path is not None else self.path
        if target is None:
            raise NurbsfaceError("this project has no file yet: give a path to save it")
        data = self.to_dict(folder=target.parent)
        try:
            _write_json_atomic(target, data)
        except OSError as exc:
            raise NurbsfaceError(f"{target}: cannot save: {exc.strerror or exc}") from None
        self.path = target
        with contextlib.suppress(OSError):
            autosave_path(target).unlink()
        self.saved.emit(target)
        return target

    @classmethod
    def load(cls, path, *, check_files: bool = True) -> Project:
        """Read and validate a project file; never writes anything. Relative paths inside are
        resolved against the file's folder; with ``check_files`` each referenced file must exist.
        Raises :class:`FileFormatError` naming the file and the field."""
        path = _abspath(path)
        check_regular_file(path, MAX_PROJECT_BYTES, "project file")
        data = _read_json(path)
        return cls.from_dict(data, path, check_files=check_files)

    @classmethod
    def from_dict(cls, data, path, *, check_files: bool = True) -> Project:
        path = _abspath(path)
        folder = path.parent
        r = Reader(path)
        obj = r.obj(data, "", required=_TOP_FIELDS)
        if obj["format"] != PROJECT_FORMAT:
            r.fail("format", f"expected {PROJECT_FORMAT!r}, got {obj['format']!r:.40}")
        version = obj["version"]
        if isinstance(version, bool) or not isinstance(version, int):
            r.fail("version", f"must be an integer, got {version!r:.40}")
        if version != PROJECT_VERSION:
            r.fail("version", f"unsupported version {version} (this build reads {PROJECT_VERSION})")

        def resolve(stored: str, field: str) -> Path:
            if "\x00" in stored:
                r.fail(field, "path contains a NUL character")
            p = _abspath(folder / stored)
            if check_files and not p.is_file():
                if p.exists():  # a folder, device or pipe: never read as data
                    r.fail(
                        field,
                        f"referenced file {stored!r:.80} not found: it is a folder, "
                        "device or pipe, not a regular file",
                    )
                r.fail(field, f"referenced file {stored!r:.80} not found ({p})")
            return p

        mesh_s = r.string(obj["mesh"], "mesh")
        mesh = BUILTIN_MESH if mesh_s == BUILTIN_MESH else resolve(mesh_s, "mesh")

        landmarks: Path | dict[str, int] | None = None
        if obj["landmarks"] is not None:
            lobj = r.obj(obj["landmarks"], "landmarks", optional=("path", "embedded"))
            if len(lobj) != 1:
                r.fail("landmarks", "give exactly one of 'path' or 'embedded'")
            if "path" in lobj:
                landmarks = resolve(r.string(lobj["path"], "landmarks.path"), "landmarks.path")
            else:
                landmarks = _embedded_landmarks(r, lobj["embedded"], "landmarks.embedded")

        muscles = None
        if obj["muscles"] is not None:
            r.obj(obj["muscles"], "muscles", required=("format",), opaque=True)
            r.string(obj["muscles"]["format"], "muscles.format")
            muscles = _read_muscles(path, obj["muscles"])

        timeline = Timeline.from_dict(obj["timeline"], path, "timeline", resolve=resolve)

        video = None
        if obj["video"] is not None:
            video = resolve(r.string(obj["video"], "video"), "video")

        gains = Gains.from_dict(obj["gains"], path, "gains", complete=True)

        robj = r.obj(obj["render"], "render", required=RenderSettings.FIELDS)
        size = r.array(robj["size"], "render.size")
        if len(size) != 2:
            r.fail("render.size", f"must be [width, height], got {len(size)} numbers")
        size_t = (
            r.integer(size[0], "render.size[0]", lo=16, hi=8192),
            r.integer(size[1], "render.size[1]", lo=16, hi=8192),
        )
        bg = r.array(robj["background"], "render.background")
        if len(bg) != 3:
            r.fail("render.background", f"must be [r, g, b], got {len(bg)} numbers")
        bg_t = (
            r.integer(bg[0], "render.background[0]", lo=0, hi=255),
            r.integer(bg[1], "render.background[1]", lo=0, hi=255),
            r.integer(bg[2], "render.background[2]", lo=0, hi=255),
        )
        render = RenderSettings(
            size_t,
            r.choice(robj["view"], "render.view", RENDER_VIEWS),
            bg_t,
            r.number(robj["fps"], "render.fps", lo=0.0, lo_open=True, hi=1000.0),
        )

        project = cls(
            mesh=mesh,
            landmarks=landmarks,
            muscles=muscles,
            timeline=timeline,
            video=video,
            gains=gains,
            render=render,
            path=path,
        )
        check_references(project, path, check_files=check_files)
        return project


def _embedded_landmarks(r: Reader, data, field: str) -> dict[str, int]:
    from .mesh import landmarks_from_dict

    r.obj(data, field, required=("format", "version", "landmarks"))
    try:
        return landmarks_from_dict(data, r.source, required=())
    except FileFormatError as exc:
        raise FileFormatError(
            r.source, exc.problem, f"{field}.{exc.field}" if exc.field else field
        ) from None


def _read_muscles(path: Path, muscles: dict) -> MuscleSet:
    """The embedded muscle set, validated by core/muscles.py (fields named under ``muscles``)."""
    try:
        return MuscleSet.from_dict(muscles, path)
    except FileFormatError as exc:
        field = "muscles" + (f".{exc.field}" if exc.field else "")
        raise FileFormatError(path, exc.problem, field) from None
    except (NurbsfaceError, ValueError, TypeError, KeyError, IndexError, ArithmeticError) as exc:
        # the muscle module raises FileFormatError itself; never let anything else out
        raise FileFormatError(path, str(exc) or type(exc).__name__, "muscles") from None


def _read_json(path: Path):
    return read_json(path, "project file")


def _write_json_atomic(target: Path, data) -> None:
    """Stream the canonical JSON into a temp file beside ``target``, fsync, rename."""
    with atomic_path(target) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        for chunk in _iterencode(data):
            fh.write(chunk)
        fh.flush()


# --- autosave -------------------------------------------------------------------------------
def autosave_path(project_path) -> Path:
    """``<folder>/.<stem>.autosave.json`` beside the project file."""
    p = _abspath(project_path)
    return p.parent / f".{p.stem}.autosave.json"


def write_autosave(project: Project, project_path=None) -> Path:
    """Write the project to its autosave file (atomically); ``project.path`` is not changed."""
    target = _abspath(project_path) if project_path is not None else project.path
    if target is None:
        raise NurbsfaceError("autosave needs the project's path")
    auto = autosave_path(target)
    try:
        _write_json_atomic(auto, project.to_dict(folder=target.parent))
    except OSError as exc:
        raise NurbsfaceError(f"{auto}: cannot autosave: {exc.strerror or exc}") from None
    return auto


def find_recovery(project_path) -> Path | None:
    """The autosave of ``project_path`` when it exists and is newer than the project (or the
    project file is gone), else None. Offer it to the user on open."""
    auto = autosave_path(project_path)
    try:
        a = auto.stat().st_mtime_ns
    except OSError:
        return None
    try:
        p = _abspath(project_path).stat().st_mtime_ns
    except OSError:
        return auto
    return auto if a > p else None


def load_recovery(project_path, *, check_files: bool = True) -> Project:
    """Load the autosave of ``project_path`` as that project (``path`` is the project file, so
    the next save goes there and removes the autosave)."""
    p = Project.load(autosave_path(project_path), check_files=check_files)
    p.path = _abspath(project_path)
    return p


# --- cross-reference validation (issue 13) ---------------------------------------------------
# A project that loads must never crash later code: the parts it names must fit together.

#: the largest project file read (bytes)
MAX_PROJECT_BYTES = 256 * 1024 * 1024
#: the largest lip-track file read (bytes)
MAX_TRACK_BYTES = 256 * 1024 * 1024
#: most frames a timeline may have (duration x fps): 2.8 h at 25 fps
MAX_FRAMES = 250_000
#: most keyframes and events a timeline may hold
MAX_KEYS = 1_000_000


def check_regular_file(path, limit: int, what: str) -> None:
    """Refuse a device, FIFO or socket (reading one blocks or never ends) and a file larger
    than ``limit`` bytes, before reading it. Missing files are left to the reader's message."""
    import stat

    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        return
    if stat.S_ISDIR(st.st_mode):
        raise FileFormatError(p, f"is a folder, not a {what}")
    if not stat.S_ISREG(st.st_mode):
        raise FileFormatError(p, f"is not a regular file (a device or pipe), not a {what}")
    if st.st_size > limit:
        raise FileFormatError(
            p, f"is {st.st_size / 1e6:.0f} MB, more than a {what} may be ({limit / 1e6:.0f} MB)"
        )


def check_references(project: Project, path, *, check_files: bool = True) -> None:
    """The parts of a loaded project agree: the timeline's length and key count are bounded,
    every AU a key or event names is in the FACS table, the lip track (embedded or a file)
    is valid and has lips where the gains' ``neutral_frame`` points. FileFormatError naming
    the project file (or the track file) and the field."""
    tl = project.timeline
    n_frames = float(tl.duration) * float(tl.fps)
    if n_frames > MAX_FRAMES:
        raise FileFormatError(
            path,
            f"{tl.duration:g} s at {tl.fps:g} fps is {n_frames:.0f} "
            f"frames, more than {MAX_FRAMES} (shorten it or lower the rate)",
            "timeline",
        )
    n_keys = sum(len(tr) for tr in tl.tracks) + len(tl.events)
    if n_keys > MAX_KEYS:
        raise FileFormatError(path, f"{n_keys} keys and events, more than {MAX_KEYS}", "timeline")
    aus = None
    for i, tr in enumerate(tl.tracks):
        if tr.target_kind == "au":
            aus = aus if aus is not None else _known_aus()
            if aus is not None and str(tr.target) not in aus:
                raise FileFormatError(
                    path,
                    f"unknown action unit {str(tr.target)[:40]!r} "
                    f"(known: {', '.join(sorted(aus, key=_au_key))})",
                    f"timeline.tracks[{i}].target",
                )
    for j, ev in enumerate(tl.events):
        aus = aus if aus is not None else _known_aus()
        if aus is not None and str(ev.au) not in aus:
            raise FileFormatError(
                path,
                f"unknown action unit {str(ev.au)[:40]!r} "
                f"(known: {', '.join(sorted(aus, key=_au_key))})",
                f"timeline.events[{j}].au",
            )
    track, field = _lip_track_of(tl.lip_source, path, check_files)
    if (
        track is not None
        and check_files
        and project.video is not None
        and Path(project.video).is_file()
    ):
        src = getattr(tl.lip_source, "path", None)
        check_track_matches_video(
            track, project.video, src if src is not None else path, skip_unreadable=True
        )
    if track is None or not getattr(tl.lip_source, "enabled", True):
        return
    from .lipsync import track_arrays

    try:
        _, found = track_arrays(track)
    except (ValueError, TypeError, KeyError, ArithmeticError) as exc:
        raise FileFormatError(path, f"the lip track cannot be used: {exc}", field) from None
    nf = project.gains.neutral_frame
    if any(f.found for f in track.frames) and not found.any():
        raise FileFormatError(
            path,
            "the lip track's frames with lips all have zero size (mouth width 0): no usable lips",
            field,
        )
    if nf is not None:
        if not 0 <= nf < len(found):
            raise FileFormatError(
                path,
                f"frame {nf} is out of range (the lip track has {len(found)} frames)",
                "gains.neutral_frame",
            )
        if not found[nf]:
            raise FileFormatError(
                path,
                f"frame {nf} of the lip track has no lips (pick a frame where the mouth was found)",
                "gains.neutral_frame",
            )


#: frames a lip track's length may differ from the reader's frame count, which is an
#: estimate made before decoding: OpenCV's CAP_PROP_FRAME_COUNT (the header's duration x rate)
#: for a constant-rate file; for a variable-rate one, the stream's duration x the rate and the
#: packets' timestamps (these two differ by up to 3 frames on ../shared's no_face.mp4, e.g.
#: trailing packets the decoder never outputs). A track holds the frames really decoded.
FRAME_COUNT_SLACK = 2


def track_video_mismatch(track, video) -> str | None:
    """Why the lip ``track`` was not made from ``video`` (one phrase), or None when they agree.

    The rule, against what :func:`nurbsface.core.video.open_video` reports (nothing is
    decoded beyond the first frame): the frame size ``(width, height)`` must be equal; the rate
    equal to 0.1 %; the track's frame count within :data:`FRAME_COUNT_SLACK` frames of the
    reader's ``frame_count`` or, for a variable-rate file, of its count from the packet
    timestamps; an unknown count (0) is not compared."""
    from .video import _resampled_count, open_video

    with open_video(video) as r:
        size, fps = tuple(int(x) for x in r.size), float(r.fps)
        counts = [int(r.frame_count)]
        if getattr(r, "variable_rate", False):
            counts.append(int(_resampled_count(r.path, fps)))
    counts = [c for c in counts if c > 0]
    t_size = tuple(int(x) for x in track.frame_size)
    n = len(track.frames)
    if t_size != size:
        return f"frame size {t_size[0]}x{t_size[1]}, the video's is {size[0]}x{size[1]}"
    if abs(float(track.fps) - fps) > 1e-3 * fps:
        return f"{float(track.fps):g} fps, the video has {fps:g} fps"
    if counts and min(abs(n - c) for c in counts) > FRAME_COUNT_SLACK:
        return (
            f"{n} frames, the video has {' or '.join(str(c) for c in sorted(set(counts)))} "
            f"(±{FRAME_COUNT_SLACK} allowed)"
        )
    return None


def video_timing(track) -> tuple[float, float]:
    """``(fps, duration)`` of the timeline that is the lip ``track``'s video: frame ``k`` of the
    timeline at ``k / fps`` s is the video's frame ``k`` (``duration = frames / fps``). Used by
    ``nurbsface new --video`` and by the editor's video import."""
    fps = float(track.fps)
    return fps, len(track.frames) / fps


def timeline_is_the_videos(project, tol_frames: float = 0.5) -> bool:
    """True when ``project`` has a video and a lip track whose :func:`video_timing` the
    timeline has (same fps to 0.1 %, duration within ``tol_frames`` frames): its frames are
    the video's, so a render of it can carry the video's audio."""
    tl = project.timeline
    video = getattr(project, "video", None)
    src = tl.lip_source
    if video is None or src is None or not Path(video).is_file():
        return False
    try:
        track = src.track
    except (NurbsfaceError, OSError):
        return False
    if track is None or abs(float(getattr(src, "offset", 0.0) or 0.0)) > 1e-9:
        return False
    fps, dur = video_timing(track)
    return (
        abs(float(tl.fps) - fps) <= 1e-3 * fps and abs(float(tl.duration) - dur) * fps <= tol_frames
    )


def check_track_matches_video(
    track, video, track_file=None, *, skip_unreadable: bool = False
) -> None:
    """Refuse a lip track made from another video: FileFormatError naming the track's file
    (``track_file``; an embedded track: the project file) and the video, with the one thing
    that differs (:func:`track_video_mismatch`). Used by project loading (``skip_unreadable``:
    a video that cannot be opened is not compared here; it fails with its own message where
    it is used) and ``lipsync --track``."""
    try:
        why = track_video_mismatch(track, video)
    except FileFormatError as exc:
        if skip_unreadable and exc.path is not None and Path(exc.path) == Path(video):
            return
        raise
    if why is not None:
        raise FileFormatError(
            track_file, f"the lip track does not match the video {Path(video).name}: it has {why}"
        )


def _au_key(a: str):
    return (0, int(a)) if a.isdigit() else (1, a)


def _known_aus() -> set[str] | None:
    try:
        from .facs import load_facs

        return {str(a) for a in load_facs().aus}
    except Exception:  # noqa: BLE001 - no table, nothing to check against
        return None


def _lip_track_of(lip, path, check_files: bool):
    """The lip track of the lip source (or None) and the field that names it."""
    from .lips.track import LipTrack

    if lip is None:
        return None, None
    if lip.data is not None:
        field = "timeline.lip_source.track.embedded"
        if isinstance(lip.data, LipTrack):  # parsed (and checked) by the timeline already
            return lip.data, field
        try:
            return LipTrack.from_dict(lip.data, path), field
        except FileFormatError as exc:
            sub = f"{field}.{exc.field}" if exc.field else field
            raise FileFormatError(path, exc.problem, sub) from None
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            raise FileFormatError(path, f"invalid lip track: {exc}", field) from None
    if lip.path is not None and check_files:
        check_regular_file(lip.path, MAX_TRACK_BYTES, "lip track file")
        track = getattr(lip, "track", None)  # read once and kept by the lip source
        return (
            track if isinstance(track, LipTrack) else LipTrack.load(lip.path)
        ), "timeline.lip_source.track.path"
    return None, None
