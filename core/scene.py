"""A project made ready to evaluate: its head, its bound muscle set, the FACS table, and the
lip track as a timeline source. Shared by the CLI (``animate``, ``lipsync``), the exporters and
the editor, so "the head at time t" means the same thing everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import lipsync as L
from .errors import FileFormatError, NurbsfaceError
from .mesh import FaceMesh, load_landmarks, load_mesh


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
            raise FileFormatError(project.path, f"vertex {v} out of range for {mesh.name}", f"landmarks.{k}")
        mesh.landmarks[k] = int(v)
    return mesh


def _track_of(source, folder: Path | None):
    from .lips.track import LipTrack

    if source is None or not getattr(source, "enabled", True):
        return None
    data = getattr(source, "data", None)
    if data is not None:
        return LipTrack.from_dict(data)
    path = getattr(source, "path", None)
    if path is None:
        return None
    return LipTrack.load(path)


@dataclass
class Scene:
    """Everything needed to pose the head of a project at any time."""

    project: object
    mesh: FaceMesh
    muscles: object          # nurbsface.core.muscles.MuscleSet, bound to ``mesh``
    facs: object             # nurbsface.core.facs.FacsTable
    lip_track: object | None = None
    lip_result: L.LipSyncResult | None = None

    @classmethod
    def from_project(cls, project) -> Scene:
        from .facs import load_facs
        from .placement import place_muscles

        mesh = load_project_head(project)
        ms = project.muscle_set()
        if ms is None:
            if not {"mouth_corner_l", "mouth_corner_r", "eye_inner_l"} <= set(mesh.landmarks):
                raise NurbsfaceError(f"{mesh.source or mesh.name}: no muscles and no landmarks to "
                                     "place the muscle template with (give a landmarks file)")
            ms = place_muscles(mesh)
        else:
            ms.bind(mesh)
        facs = load_facs()
        scene = cls(project, mesh, ms, facs)
        scene.lip_track = _track_of(project.timeline.lip_source, project.folder)
        if scene.lip_track is not None and any(f.found for f in scene.lip_track.frames):
            scene.lip_result = L.drive(scene.lip_track, project.gains)
        return scene

    # -- evaluation
    def au_to_muscles(self, au_values: dict) -> dict:
        """FACS: {au: (n,)} -> {muscle: (n,)} for the muscles of this set."""
        from .timeline import per_frame

        known = set(self.muscles.names)
        return per_frame(lambda aus: self.facs.activations(aus, known=known))(au_values)

    def lip_fn(self):
        """The lip track's per-frame activations as a timeline source (None without a track)."""
        if self.lip_result is None:
            return None
        from .timeline import sampled_fn

        fps = float(self.lip_track.fps)
        times = np.arange(len(self.lip_result.found)) / fps
        return sampled_fn(times, self.lip_result.activations)

    def activations_many(self, times) -> list[dict[str, float]]:
        """Muscle activations at each time (seconds), clipped to [0, 1]."""
        tl = self.project.timeline
        res = tl.evaluate_many(np.asarray(times, float), self.au_to_muscles, self.lip_fn())
        known = set(self.muscles.names)
        mus = {m: v for m, v in res["muscle"].items() if m in known}
        n = len(np.atleast_1d(times))
        return [{m: float(v[i]) for m, v in mus.items()} for i in range(n)]

    def au_values_many(self, times) -> dict[str, np.ndarray]:
        tl = self.project.timeline
        return tl.evaluate_many(np.asarray(times, float), None, None)["au"]

    def lip_bake_tracks(self, tolerance: float = 0.01, interp: str = "linear"):
        """The lip-driven muscle activations as editable keyframe tracks (for
        ``commands.BakeLipTrack``): one muscle track per driven muscle, within ``tolerance`` of
        every frame. Raises NurbsfaceError when the project has no lip track."""
        from .timeline import bake_tracks

        if self.lip_result is None:
            raise NurbsfaceError("the project has no lip track with lips in it to bake")
        fps = float(self.lip_track.fps)
        offset = float(getattr(self.project.timeline.lip_source, "offset", 0.0) or 0.0)
        times = np.arange(len(self.lip_result.found)) / fps - offset
        keep = times >= 0
        acts = {m: a[keep] for m, a in self.lip_result.activations.items() if np.any(a > 1e-4)}
        return bake_tracks(times[keep], acts, "muscle", tolerance, interp)

    def vertices_at(self, t: float) -> np.ndarray:
        return self.muscles.deform(self.activations_many([t])[0])

    def frame_times(self, fps: float | None = None) -> np.ndarray:
        """Times of every output frame: the timeline's duration at ``fps`` (default: the
        timeline's own frame rate, the animator's frame grid), or the lip track's length when the
        timeline has no duration."""
        tl = self.project.timeline
        fps = float(fps or tl.fps)
        duration = float(getattr(tl, "duration", 0.0) or 0.0)
        if duration <= 0 and self.lip_track is not None:
            duration = len(self.lip_track.frames) / float(self.lip_track.fps)
        n = max(1, int(round(duration * fps)))
        return np.arange(n) / fps


def render_animation(scene: Scene, out_path, *, fps: float | None = None, size=None, view=None,
                     progress=None, force: bool = True, antialias: bool = False) -> int:
    """Render the project's timeline to an MP4 (one frame per 1/fps s). Returns the frame count."""
    from .progress import report
    from .render import OffscreenRenderer
    from .video import VideoWriter

    rs = scene.project.render
    fps = float(fps or scene.project.timeline.fps)
    size = tuple(size or rs.size)
    view = view or rs.view
    times = scene.frame_times(fps)
    acts = scene.activations_many(times)
    with OffscreenRenderer(scene.mesh, size, view, background=rs.background,
                           antialias=antialias) as r, \
            VideoWriter(out_path, fps, size, force=force) as w:
        for i, a in enumerate(acts):
            img = r.render(scene.muscles.deform(a))
            w.write(np.ascontiguousarray(img[:, :, ::-1]))
            report(progress, i + 1, len(acts), "rendering")
    return len(acts)
