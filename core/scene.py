"""A project made ready to evaluate: its head, its bound muscle set, the FACS table, and the
lip track as a timeline source. Shared by the CLI (``animate``, ``lipsync``), the exporters and
the editor, so "the head at time t" means the same thing everywhere.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from . import lipsync as L
from .errors import FileFormatError, NurbsfaceError
from .mesh import FaceMesh, load_landmarks, load_mesh

if TYPE_CHECKING:
    from .facs import FacsTable
    from .lips.track import LipTrack
    from .muscles import MuscleSet
    from .project import Project


def load_project_head(project) -> FaceMesh:
    """The project's FaceMesh: the built-in head or its mesh file, with the project's landmarks."""
    path = project.mesh_path()
    if path is None:
        from .head import load_default_head

        mesh = load_default_head()
    else:
        mesh = load_mesh(path)
    lm = project.landmarks
    if isinstance(lm, dict):
        marks = lm
    elif lm is not None:
        marks = load_landmarks(lm, n_vertices=mesh.n_vertices)
    else:
        marks = {}
    for k, v in marks.items():
        if not 0 <= int(v) < mesh.n_vertices:
            raise FileFormatError(
                project.path, f"vertex {v} out of range for {mesh.name}", f"landmarks.{k}"
            )
        mesh.landmarks[k] = int(v)
    return mesh


def head_activations(
    timeline, times, au_to_muscles=None, lip_fn=None, known=None, *, overrides=None, live=None
) -> dict[str, dict[str, np.ndarray]]:
    """The one "head at time t": the timeline's AU tracks and events through FACS
    (``au_to_muscles``, e.g. :meth:`FacsTable.au_map`), the lip source (``lip_fn``, e.g.
    :func:`lipsync.lip_timeline_fn`) and the muscle tracks, with the editor's slider pose
    (``overrides`` ``{(kind, target): value}``) and live mode's activations (``live``, in place of
    the lip source) -> ``{"au": {au: (n,)}, "muscle": {m: (n,)}}``, muscles clipped to [0, 1]
    and restricted to the names ``known`` (the muscle set's). The CLI, the exporters, the editor
    and live mode all pose the head through this (:class:`Scene`); vertices are then
    ``MuscleSet.deform`` of one frame's activations."""
    res = timeline.evaluate_many(
        np.atleast_1d(np.asarray(times, float)),
        au_to_muscles,
        lip_fn,
        overrides=overrides,
        live=live,
    )
    if known is not None:
        known = set(known)
        res["muscle"] = {m: v for m, v in res["muscle"].items() if m in known}
    return res


def frame_activations(res: dict, i: int) -> dict[str, float]:
    """Frame ``i`` of :func:`head_activations`' muscle arrays as ``{muscle: float}``."""
    return {m: float(v[i]) for m, v in res["muscle"].items()}


@dataclass
class Scene:
    """Everything needed to pose the head of a project at any time.

    ``from_project`` builds it for the CLI and the exporters; the editor builds one over its own
    document (``Scene(project, mesh, muscles, facs)`` and :meth:`set_lip`).
    """

    project: Project
    mesh: FaceMesh
    muscles: MuscleSet  # bound to ``mesh``
    facs: FacsTable
    lip_track: LipTrack | None = None
    lip_result: L.LipSyncResult | None = None
    # FACS bound to the set's names (rebound when the names change)
    _au_map: Callable[[dict], dict] | None = field(
        default=None, init=False, repr=False, compare=False
    )
    _au_map_names: tuple = field(default=(), init=False, repr=False, compare=False)

    @classmethod
    def from_project(cls, project) -> Scene:
        from .facs import load_facs
        from .placement import muscles_for

        mesh = load_project_head(project)
        scene = cls(project, mesh, muscles_for(mesh, project), load_facs())
        src = project.timeline.lip_source
        track = src.track if src is not None and src.enabled else None
        scene.set_lip(track, L.drive_for(project, track))
        return scene

    def set_lip(self, track, result: L.LipSyncResult | None) -> None:
        """The lip track and its lip-sync result (None: no lip source)."""
        self.lip_track = track if result is not None else None
        self.lip_result = result

    # -- evaluation
    def au_to_muscles(self, au_values: dict) -> dict:
        """FACS: {au: (n,)} -> {muscle: (n,)} for the muscles of this set."""
        names = tuple(self.muscles.names)
        au_map = self._au_map
        if au_map is None or self._au_map_names != names:
            au_map = self.facs.au_map(names)
            self._au_map, self._au_map_names = au_map, names
        return au_map(au_values)

    def lip_fn(self):
        """The lip track's per-frame activations as a timeline source (None without a track)."""
        if self.lip_result is None:
            return None
        return L.lip_timeline_fn(self.lip_track, self.lip_result)

    def pose(self, times, *, overrides=None, live=None) -> dict[str, dict[str, np.ndarray]]:
        """:func:`head_activations` of this project at ``times`` (seconds)."""
        return head_activations(
            self.project.timeline,
            times,
            self.au_to_muscles,
            self.lip_fn(),
            self.muscles.names,
            overrides=overrides,
            live=live,
        )

    def activations_many(self, times, *, overrides=None, live=None) -> list[dict[str, float]]:
        """Muscle activations at each time (seconds), clipped to [0, 1]."""
        res = self.pose(times, overrides=overrides, live=live)
        return [frame_activations(res, i) for i in range(len(np.atleast_1d(times)))]

    def activations_at(self, t: float, *, overrides=None, live=None) -> tuple[dict, dict]:
        """(AU values, muscle activations) at one time, as floats."""
        res = self.pose([float(t)], overrides=overrides, live=live)
        return {k: float(v[0]) for k, v in res["au"].items()}, frame_activations(res, 0)

    def au_values_many(self, times) -> dict[str, np.ndarray]:
        tl = self.project.timeline
        return tl.evaluate_many(np.asarray(times, float), None, None)["au"]

    def lip_bake_tracks(self, tolerance: float = 0.01, interp: str = "linear"):
        """The lip-driven muscle activations as editable keyframe tracks (for
        ``commands.BakeLipTrack``). Raises NurbsfaceError when the project has no lip track."""
        if self.lip_result is None:
            raise NurbsfaceError("the project has no lip track with lips in it to bake")
        src = self.project.timeline.lip_source
        return L.bake_lip_tracks(
            self.lip_track, self.lip_result, src.offset if src else 0.0, tolerance, interp
        )

    def vertices_at(self, t: float, *, overrides=None, live=None) -> np.ndarray:
        """The head at time ``t`` (s): :meth:`activations_at` deformed."""
        return self.muscles.deform(self.activations_at(t, overrides=overrides, live=live)[1])

    def frame_times(self, fps: float | None = None) -> np.ndarray:
        """Times of every output frame: the timeline's duration at ``fps`` (default: the
        timeline's own frame rate, the animator's frame grid), or the lip track's length when the
        timeline has no duration."""
        tl = self.project.timeline
        fps = float(fps or tl.fps)
        duration = float(tl.duration)
        if duration <= 0 and self.lip_track is not None:
            duration = len(self.lip_track.frames) / float(self.lip_track.fps)
        n = max(1, int(round(duration * fps)))
        return np.arange(n) / fps


def animation_audio(project):
    """The file whose audio a render of ``project``'s timeline carries: the project's video when
    the timeline is the video's (:func:`nurbsface.core.project.timeline_is_the_videos`: its fps
    and duration are the lip track's, no lip offset), else None. As ``lipsync`` does, the sound
    then plays in step with the frames."""
    from .project import timeline_is_the_videos

    return project.video if timeline_is_the_videos(project) else None


def render_animation(
    scene: Scene,
    out_path,
    *,
    fps: float | None = None,
    size=None,
    view=None,
    progress=None,
    force: bool = True,
    antialias: bool = False,
    audio_from="auto",
) -> int:
    """Render the project's timeline to an MP4 (one frame per 1/fps s). Returns the frame count.

    ``audio_from``: a file whose first audio stream is copied in, None for none, or "auto"
    (default): :func:`animation_audio` (the video's sound when the timeline is the video's)."""
    from .progress import report
    from .render import OffscreenRenderer
    from .video import VideoWriter

    if isinstance(audio_from, str) and audio_from == "auto":
        audio_from = animation_audio(scene.project)

    rs = scene.project.render
    fps = float(fps or scene.project.timeline.fps)
    size = tuple(size or rs.size)
    view = view or rs.view
    times = scene.frame_times(fps)
    acts = scene.activations_many(times)
    with (
        OffscreenRenderer(
            scene.mesh, size, view, background=rs.background, antialias=antialias
        ) as r,
        VideoWriter(out_path, fps, size, audio_from=audio_from, force=force) as w,
    ):
        for i, a in enumerate(acts):
            img = r.render(scene.muscles.deform(a))
            w.write(np.ascontiguousarray(img[:, :, ::-1]))
            report(progress, i + 1, len(acts), "rendering")
    return len(acts)
