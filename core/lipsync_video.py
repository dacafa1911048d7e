"""The headless side-by-side lip-sync render: the video with its extracted lip contour on the
left, the 3D head driven by it on the right, the per-frame fidelity, written as an MP4.

A pure function of its inputs (:func:`render_lipsync`), reporting progress through a
``ProgressFn``; the CLI (``nurbsface lipsync``) and the editor's worker both call it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import lipsync as L
from .errors import NurbsfaceError
from .mesh import FaceMesh
from .progress import ProgressFn, report

HEAD_VIEW = "lower-face"


@dataclass
class LipSyncRun:
    """What :func:`render_lipsync` did: the lip-sync result, the gains used, timings (s)."""

    result: L.LipSyncResult
    gains: L.Gains
    frames: int
    fps: float
    seconds: dict[str, float] = field(default_factory=dict)

    def report(self) -> dict:
        rep = self.result.report()
        rep["gains"] = self.gains.to_dict()
        rep["video_fps"] = self.fps
        rep["timing_s"] = {k: round(v, 4) for k, v in self.seconds.items()}
        if self.seconds.get("render_loop"):
            rep["render_fps"] = round(self.frames / self.seconds["render_loop"], 2)
        return rep


def _label(img: np.ndarray, text: str, y: int, scale: float = 0.5) -> None:
    """White text with a dark outline at pixel row ``y`` (scaled with the image height)."""
    import cv2

    s = max(1, int(round(img.shape[0] / 360)))
    cv2.putText(
        img, text, (8, y), cv2.FONT_HERSHEY_SIMPLEX, scale * s, (0, 0, 0), 3 * s, cv2.LINE_AA
    )
    cv2.putText(
        img, text, (8, y), cv2.FONT_HERSHEY_SIMPLEX, scale * s, (255, 255, 255), s, cv2.LINE_AA
    )


def default_rig(mesh: FaceMesh | None = None, muscle_set=None):
    """The head and its muscle set: the built-in head unless ``mesh`` is given, the muscle set
    of :func:`nurbsface.core.placement.muscles_for` unless ``muscle_set`` is given (bound)."""
    from .head import load_default_head
    from .placement import muscles_for

    if mesh is None:
        mesh = load_default_head()
    muscle_set = muscles_for(mesh) if muscle_set is None else muscle_set.bind(mesh)
    return mesh, muscle_set


def render_lipsync(
    video_path,
    out_path,
    *,
    track=None,
    mesh: FaceMesh | None = None,
    muscle_set=None,
    gains: L.Gains | None = None,
    calibrate: bool = False,
    progress: ProgressFn | None = None,
    force: bool = True,
    head_size: int | None = None,
    antialias: bool = False,
) -> LipSyncRun:
    """Analyse ``video_path`` (or use ``track``), drive the head and write the side-by-side MP4.

    The output has the input's frame count and frame rate; audio passes through when the input
    has it. ``head_size``: side of the square 3D panel in pixels (default: the video's height).
    Returns the :class:`LipSyncRun` (its ``report()`` is the JSON report).
    """
    from .lips.track import analyze_video, draw_lip_overlay
    from .render import OffscreenRenderer
    from .video import VideoWriter, open_video

    t0 = time.perf_counter()
    seconds: dict[str, float] = {}
    reader = open_video(video_path)
    if track is None:

        def sub(done, total, label=""):
            report(progress, done, 2 * max(total, 1), label or "analysing lips")

        track = analyze_video(video_path, progress=sub)
    seconds["lip_analysis"] = time.perf_counter() - t0
    frames = list(track.frames)
    if not any(f.found for f in frames):
        raise NurbsfaceError(f"{video_path}: no lips found in any frame: nothing to lip-sync")
    mesh, muscle_set = default_rig(mesh, muscle_set)
    gains = gains if gains is not None else L.gains_for(None, mesh, muscle_set)
    result = L.drive(track, gains)
    side = int(head_size or reader.size[1])
    side += side & 1
    size = (side, side)
    camera = L.view_camera(mesh, HEAD_VIEW)
    if calibrate:
        t1 = time.perf_counter()
        gains = L.calibrate(
            result, mesh, muscle_set.deform, muscle_set.names, camera, size, base=gains
        )
        result = L.drive(track, gains)
        seconds["calibration"] = time.perf_counter() - t1

    meas = L.LipMeasurer(mesh, camera, size)
    idx = meas.idx
    n = len(frames)
    pts = np.repeat(meas.neutral_points[None], n, axis=0)
    out_w = reader.size[0] + side
    out_h = max(reader.size[1], side)
    t_loop = time.perf_counter()
    t_deform = t_render = 0.0
    written = 0
    with (
        OffscreenRenderer(mesh, size, HEAD_VIEW, antialias=antialias, cull=True) as rend,
        VideoWriter(
            out_path, reader.fps, (out_w, out_h), audio_from=video_path, force=force
        ) as writer,
    ):
        for i, frame in enumerate(reader):
            rec = frames[i] if i < n else None
            ta = time.perf_counter()
            if i < n:  # frames without lips: held, then eased to neutral (lipsync.drive)
                v = muscle_set.deform(result.activation_at(i))
                pts[i] = v[idx]
            else:
                v = mesh.vertices
            tb = time.perf_counter()
            head = rend.render(v)[:, :, ::-1]  # RGB -> BGR
            t_render += time.perf_counter() - tb
            t_deform += tb - ta
            left = draw_lip_overlay(frame, rec) if rec is not None else frame.copy()
            canvas = np.zeros((out_h, out_w, 3), np.uint8)
            canvas[: left.shape[0], : left.shape[1]] = left
            canvas[:side, reader.size[0] :] = head
            right = canvas[:, reader.size[0] :]
            _label(right, f"3D head  frame {i}", 20 * max(1, out_h // 360))
            if rec is not None and rec.found:
                q3 = meas.q_points(pts[i])
                err = {
                    k: abs(float(q3[k]) - float(result.q_video[k][i])) for k in L.FIDELITY_PARAMS
                }
                _label(
                    right,
                    "fidelity  w {w:.0%}  h1 {h1:.0%}  h2 {h2:.0%}  gap {gap:.0%}".format(**err),
                    out_h - 12,
                    0.45,
                )
            else:
                _label(right, "no lips: held, easing to neutral", out_h - 12, 0.45)
            writer.write(canvas)
            written += 1
            report(progress, n + i + 1, 2 * n, "rendering")
    seconds["render_loop"] = time.perf_counter() - t_loop
    seconds["deform"] = t_deform
    seconds["render_3d"] = t_render
    # fidelity over all frames from the stored lip landmark positions
    result.q_3d = meas.q_points(pts)
    result.errors = meas.errors(result.q_video, result.q_3d, result.found)
    seconds["total"] = time.perf_counter() - t0
    return LipSyncRun(result, gains, written, reader.fps, seconds)


def write_report(path, run: LipSyncRun, *, force: bool = True) -> Path:
    from .atomic import atomic_write_json

    atomic_write_json(path, run.report(), force=force)
    return Path(path)
