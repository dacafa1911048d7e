"""Lip-sync review: import a video (analysis in the background), the lip track as a timeline
source, per-frame video image + contour, fidelity of the 3D head, bake to keyframes.

State lives in the project (``project.video`` and ``timeline.lip_source`` with the track
embedded); this controller caches what is derived from it (the LipTrack, the lip-sync result
with its per-frame 3D measurement, decoded video frames).
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from pathlib import Path

import numpy as np
from PySide6.QtCore import QObject, Signal

from nurbsface.core.errors import NurbsfaceError

from .workers import Worker, pool, start

log = logging.getLogger(__name__)

PANEL_VIEW = "lower-face"
PANEL_SIZE = (480, 480)  # the size the fidelity is measured at (pixels; only ratios matter)


class FrameSource:
    """Decoded frames of a video by index, with a small LRU cache (GUI thread only)."""

    def __init__(self, path, cache: int = 48):
        import cv2

        self.path = Path(path)
        self.cap = cv2.VideoCapture(str(self.path))
        if not self.cap.isOpened():
            raise NurbsfaceError(f"{self.path}: cannot open the video")
        self.n = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.fps = float(self.cap.get(cv2.CAP_PROP_FPS) or 25.0)
        self._next = 0
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._size = cache

    def get(self, i: int) -> np.ndarray | None:
        """BGR frame ``i`` (h, w, 3) uint8, or None past the end."""
        import cv2

        i = int(i)
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        if i < 0 or (self.n and i >= self.n):
            return None
        if i != self._next:
            if self._next >= 0 and 0 < i - self._next <= 8:
                for _ in range(i - self._next):  # playback skips a frame: decode on, no seek
                    self.cap.grab()
            else:
                self.cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, img = self.cap.read()
        self._next = i + 1 if ok else -1
        if not ok:
            return None
        self._cache[i] = img
        while len(self._cache) > self._size:
            self._cache.popitem(last=False)
        return img

    def close(self) -> None:
        self.cap.release()


def analyse(path, mesh, muscle_data: dict, gains, progress):
    """Worker body (pure numpy/OpenCV, no VTK): lip track, lip-sync result and its 3D
    measurement on a private copy of the muscle set. Returns (track, result, gains)."""
    from nurbsface.core import lipsync as L
    from nurbsface.core.lips.track import analyze_video
    from nurbsface.core.muscles import MuscleSet

    def sub(done, total, label=""):
        progress(done, 2 * max(total, 1), label or "analysing lips")

    track = analyze_video(path, progress=sub)
    if not any(f.found for f in track.frames):
        raise NurbsfaceError(f"{Path(path).name}: no lips found in any frame")
    ms = MuscleSet.from_dict(muscle_data).bind(mesh)
    if not gains.rows:
        gains = L.default_gains() if mesh.name == "default_head" else L.derive_default_gains(
            mesh, ms.deform, ms.names)
    result = L.drive(track, gains)
    n = len(result.found)

    def sub2(done, total, label=""):
        progress(n + done, 2 * n, "measuring the 3D lips")

    camera = L.view_camera(mesh, PANEL_VIEW)
    known = set(ms.names)
    result.activations = {m: a for m, a in result.activations.items() if m in known}
    L.measure_result(result, mesh, ms.deform, camera, PANEL_SIZE, progress=sub2)
    return track, result, gains


class LipReview(QObject):
    """The lip-sync side of the editor (owned by the EditorController)."""

    changed = Signal()                  # track / result replaced
    progress = Signal(int, int, str)
    busyChanged = Signal(bool)

    def __init__(self, ctl):
        super().__init__(ctl)
        self.ctl = ctl
        self.track = None
        self.result = None
        self.frames: FrameSource | None = None
        self.worker: Worker | None = None
        self._cache: dict[int, tuple] = {}
        self._neutral3d = None
        self.last_error = ""

    # ------------------------------------------------------------------ import
    @property
    def busy(self) -> bool:
        return self.worker is not None

    def import_video(self, path) -> bool:
        """Start the background analysis of ``path``; False (and an error) if it cannot start."""
        from nurbsface.core.video import open_video

        if self.busy:
            self.ctl.error.emit("a video is being analysed already: cancel it first")
            return False
        try:
            with open_video(path):
                pass  # a bad file fails here, at once, with a clear message
        except (NurbsfaceError, OSError) as exc:
            self.ctl.error.emit(str(exc))
            return False
        if self.ctl.muscles is None:
            self.ctl.error.emit("lip-sync needs muscles")
            return False
        mesh, data, gains = self.ctl.mesh, self.ctl.muscles.data(), self.ctl.project.gains
        w = Worker(lambda progress: analyse(path, mesh, data, gains, progress), name="lip analysis")
        w.signals.progress.connect(self.progress)
        w.signals.finished.connect(lambda res, p=path: self._finished(p, res))
        w.signals.failed.connect(self._failed)
        w.signals.cancelled.connect(self._cancelled)
        w.signals.done.connect(self._done)
        self.worker = w
        self.busyChanged.emit(True)
        self.progress.emit(0, 1, "analysing lips")
        start(w)
        return True

    def cancel(self) -> None:
        if self.worker is not None:
            self.worker.cancel()

    def _done(self) -> None:
        self.worker = None
        self.busyChanged.emit(False)

    def _failed(self, msg: str) -> None:
        self.last_error = msg
        self.ctl.error.emit(msg)

    def _cancelled(self) -> None:
        self.ctl.status.emit("video analysis cancelled")

    def _finished(self, path, res) -> None:
        try:
            track, result, gains = res
            from nurbsface.core.commands import MacroCommand, SetLipSource, SetValue
            from nurbsface.core.timeline import LipSource

            data = track.to_dict()
            self._cache[id(data)] = (data, track, result)
            proj, tl = self.ctl.project, self.ctl.timeline
            cmds = [SetLipSource(tl, LipSource(data=data)),
                    SetValue(proj, "video", None, Path(path).resolve(), text="Set video")]
            if not proj.gains.rows:
                cmds.append(SetValue(proj, "gains", None, gains, text="Set gains"))
            dur = len(track.frames) / float(track.fps)
            if tl.duration < dur or (not tl.tracks and not tl.events):
                cmds.append(SetValue(tl, "duration", lambda t, v: t.set_duration(v), dur, text="Set duration"))
            self.ctl.push(MacroCommand(cmds, text=f"Import video {Path(path).name}"))
            self.sync()
            found = sum(f.found for f in track.frames)
            self.ctl.status.emit(f"{Path(path).name}: lips found in {found} of {len(track.frames)} frames")
        except Exception as exc:  # noqa: BLE001 - a slot never raises
            log.exception("import failed")
            self.ctl.error.emit(f"cannot use the analysis: {exc}")

    # ------------------------------------------------------------------ state from the project
    def sync(self) -> None:
        """Re-derive the track/result/frames from the project (after import, undo, open)."""
        from nurbsface.core import lipsync as L
        from nurbsface.core.lips.track import LipTrack

        proj = self.ctl.project
        src = None if proj is None else proj.timeline.lip_source
        data = None if src is None else src.data
        if data is None and src is not None and src.path is not None:
            try:
                data = LipTrack.load(src.path).to_dict()
            except (NurbsfaceError, OSError) as exc:
                self.ctl.error.emit(str(exc))
        if data is None:
            new = (None, None)
        elif id(data) in self._cache and self._cache[id(data)][0] is data:
            new = self._cache[id(data)][1:]
        else:
            track = LipTrack.from_dict(data)
            gains = proj.gains if proj.gains.rows else L.default_gains()
            result = L.drive(track, gains)
            known = set(self.ctl.muscles.names) if self.ctl.muscles is not None else set()
            result.activations = {m: a for m, a in result.activations.items() if m in known}
            new = (track, result)
            self._cache[id(data)] = (data, track, result)
        video = None if proj is None else proj.video
        if self.frames is not None and (video is None or self.frames.path != Path(video)):
            self.frames.close()
            self.frames = None
        if video is not None and self.frames is None and Path(video).exists():
            try:
                self.frames = FrameSource(video)
            except NurbsfaceError as exc:
                self.ctl.error.emit(str(exc))
        if new != (self.track, self.result):
            self.track, self.result = new
            self._neutral3d = None
            self.changed.emit()

    @property
    def enabled(self) -> bool:
        tl = self.ctl.timeline
        return tl is not None and tl.lip_source is not None and tl.lip_source.enabled

    def lip_fn(self):
        """Per-frame muscle activations of the lip track as a timeline source (or None)."""
        if self.result is None or not self.enabled:
            return None
        from nurbsface.core.timeline import sampled_fn

        times = np.arange(len(self.result.found)) / float(self.track.fps)
        return sampled_fn(times, self.result.activations)

    def set_enabled(self, on: bool) -> bool:
        from nurbsface.core.commands import SetLipSource

        tl = self.ctl.timeline
        if tl is None or tl.lip_source is None:
            return False
        return self.ctl.push(SetLipSource(tl, tl.lip_source.replace(enabled=bool(on))))

    # ------------------------------------------------------------------ per frame
    def frame_index(self, t: float) -> int | None:
        if self.track is None:
            return None
        off = self.ctl.timeline.lip_source.offset if self.ctl.timeline.lip_source else 0.0
        i = int(round((t + off) * float(self.track.fps)))
        return i if 0 <= i < len(self.track.frames) else None

    def frame_image(self, i: int) -> np.ndarray | None:
        """The video frame ``i`` with its extracted lip contour drawn (BGR), or None."""
        from nurbsface.core.lips.track import draw_lip_overlay

        if self.frames is None or self.track is None:
            return None
        img = self.frames.get(i)
        if img is None:
            return None
        return draw_lip_overlay(img, self.track.frames[i])

    def fidelity(self, i: int, vertices: np.ndarray) -> dict[str, float] | None:
        """|q_3d - q_video| of frame ``i`` for the head as it is now (``vertices``), or None when
        the frame has no lips (MATH.md 7: w relative, heights and gap in mouth widths)."""
        from nurbsface.core import lipsync as L

        if self.result is None or not self.result.found[i]:
            return None
        mesh = self.ctl.mesh
        cam = L.view_camera(mesh, PANEL_VIEW)
        if self._neutral3d is None:
            n = L.measure_3d(mesh, mesh.vertices, cam, PANEL_SIZE)
            self._neutral3d = {k: float(n[k]) for k in ("w", "h1", "h2", "gap")} | {"x_off": 0.0, "delta": 0.0}
        m = L.measure_3d(mesh, vertices, cam, PANEL_SIZE)
        m.update(x_off=0.0, delta=0.0)
        q3 = L.normalise(m, self._neutral3d)
        return {k: abs(float(q3[k]) - float(self.result.q_video[k][i])) for k in L.FIDELITY_PARAMS}

    # ------------------------------------------------------------------ bake
    def bake(self) -> bool:
        """The lip track's activations as muscle keyframes (one undo step; lip source disabled)."""
        from nurbsface.core.commands import BakeLipTrack
        from nurbsface.core.timeline import bake_tracks

        if self.result is None:
            self.ctl.error.emit("no lip track to bake: import a video first")
            return False
        off = self.ctl.timeline.lip_source.offset if self.ctl.timeline.lip_source else 0.0
        times = np.arange(len(self.result.found)) / float(self.track.fps) - off
        keep = times >= 0
        values = {m: np.asarray(a)[keep] for m, a in self.result.activations.items() if np.any(a > 1e-4)}
        tracks = bake_tracks(times[keep], values, "muscle", tolerance=0.01)
        ok = self.ctl.push(BakeLipTrack(self.ctl.timeline, tracks))
        if ok:
            n = sum(len(t) for t in tracks)
            self.ctl.status.emit(f"baked the lip track: {n} keyframes on {len(tracks)} muscle tracks")
        return ok

    def shutdown(self) -> None:
        if self.worker is not None:
            self.worker.cancel()
        pool().waitForDone(5000)
        if self.frames is not None:
            self.frames.close()
            self.frames = None
