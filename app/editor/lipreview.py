"""Lip-sync review: import a video (analysis in the background), the lip track as a timeline
source, per-frame video image + contour, fidelity of the 3D head, bake to keyframes.

State lives in the project (``project.video`` and ``timeline.lip_source`` holding the LipTrack);
this controller keeps what is derived from it (the lip-sync result with its per-frame 3D
measurement, decoded video frames).
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from pathlib import Path

import numpy as np
from PySide6.QtCore import QObject, Signal

from nurbsface.core.errors import NurbsfaceError

from ..workers import Worker, pool, start

log = logging.getLogger(__name__)

PANEL_VIEW = "lower-face"
PANEL_SIZE = (480, 480)  # the size the fidelity is measured at (pixels; only ratios matter)


class FrameSource:
    """Decoded frames of a video by index, for the review panel (scrubbing and playback).

    A background thread decodes the video in order (no seek per frame) into memory around the
    playhead: the frames from :meth:`hint` on first, then those before it, up to
    ``budget_bytes`` (the whole of a short clip; a window around the playhead of a long one).
    :meth:`get` returns a decoded frame at once; a frame the thread has not reached yet is read
    on the GUI thread (core :class:`~nurbsface.core.video.FrameReader`, which seeks), kept in a
    small LRU cache. OpenCV decodes without the GIL, so the thread does not slow the editor
    down. ``prefetch=False``: no thread (tests, a camera)."""

    BUDGET_BYTES = 384 * 2**20

    def __init__(self, path, cache: int = 48, *, prefetch: bool = True, budget_bytes=None):
        import threading

        from nurbsface.core.video import open_frames

        self.path = Path(path)
        self.reader = open_frames(self.path)
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._size = cache
        self.n = int(self.reader.frame_count or 0)
        self.budget = int(budget_bytes or self.BUDGET_BYTES)
        self._pre: dict[int, np.ndarray] = {}  # decoded by the thread
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._hint = 0
        self._stop = False
        self.seeks = 0  # GUI-thread reads that were not prefetched (tests, read-outs)
        self._thread = None
        if prefetch and self.n > 0:
            self._thread = threading.Thread(
                target=self._run, name=f"frames {self.path.name}", daemon=True
            )
            self._thread.start()

    # -- the decoding thread
    def _window(self, per_frame: int) -> tuple[int, int]:
        keep = max(8, self.budget // max(per_frame, 1))
        if keep >= self.n:
            return 0, self.n
        lo = max(0, self._hint - keep // 4)
        return lo, min(self.n, lo + keep)

    def _next_missing(self, per_frame: int) -> int | None:
        lo, hi = self._window(per_frame)
        for i in range(max(self._hint, lo), hi):
            if i not in self._pre:
                return i
        for i in range(max(self._hint, lo) - 1, lo - 1, -1):
            if i not in self._pre:
                return i
        return None

    def _run(self) -> None:
        from nurbsface.core.video import open_frames

        try:
            rd = open_frames(self.path)
        except Exception:  # noqa: BLE001 - no prefetch: the GUI thread reads on demand
            log.warning("cannot prefetch the frames of %s", self.path.name)
            return
        per_frame = 0
        try:
            while True:
                with self._lock:
                    while not self._stop:
                        i = self._next_missing(per_frame) if per_frame else self._hint
                        if i is not None:
                            break
                        self._wake.wait(0.5)
                    if self._stop:
                        return
                if rd._next != i:
                    rd.seek(i)
                img = rd.read() if rd._next == i else None
                if img is None:
                    with self._lock:
                        self.n = min(self.n, i)  # the container's count was too high
                    continue
                per_frame = per_frame or img.nbytes
                with self._lock:
                    self._pre[i] = img
                    lo, hi = self._window(per_frame)
                    if len(self._pre) * per_frame > self.budget:
                        for k in [k for k in self._pre if not lo <= k < hi]:
                            del self._pre[k]
        except Exception:  # noqa: BLE001 - a worker thread never raises
            log.exception("frame prefetch failed")
        finally:
            rd.close()

    def hint(self, i: int) -> None:
        """The playhead is at frame ``i``: decode from there on."""
        i = min(max(int(i), 0), max(self.n - 1, 0))
        with self._lock:
            if i != self._hint:
                self._hint = i
                self._wake.notify()

    def prefetched(self, i: int) -> bool:
        with self._lock:
            return int(i) in self._pre

    def wait_prefetched(self, i: int, timeout: float = 5.0) -> bool:
        """Block until frame ``i`` is decoded by the thread (tests, the benchmark)."""
        import time

        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if self.prefetched(i) or self._thread is None or not self._thread.is_alive():
                return self.prefetched(i)
            time.sleep(0.01)
        return False

    # -- the GUI thread
    def get(self, i: int) -> np.ndarray | None:
        """BGR frame ``i`` (h, w, 3) uint8, or None past the end."""
        i = int(i)
        self.hint(i)
        with self._lock:
            img = self._pre.get(i)
        if img is not None:
            return img
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        nxt = getattr(self.reader, "_next", None)
        if isinstance(nxt, int) and 0 < i - nxt <= 8:
            for _ in range(i - nxt):  # playback skipped a frame or two: decode on, no seek
                if not self.reader.grab():
                    break
        self.seeks += 1
        img = self.reader.get(i)
        if img is None:
            return None
        self._cache[i] = img
        while len(self._cache) > self._size:
            self._cache.popitem(last=False)
        return img

    def close(self) -> None:
        with self._lock:
            self._stop = True
            self._wake.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.reader.close()


def analyse(path, mesh, muscle_data: dict, project, progress):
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
    gains = L.gains_for(project, mesh, ms)
    result = L.drive_for(project, track, ms.names, gains)
    n = len(result.found)

    def sub2(done, total, label=""):
        progress(n + done, 2 * n, "measuring the 3D lips")

    measure(result, mesh, ms, sub2)
    return track, result, gains


def measure(result, mesh, muscle_set, progress) -> None:
    """Fill ``result``'s 3D side (``q_3d``, ``errors``): the head's lips at every frame, seen
    through the review panel's camera."""
    from nurbsface.core import lipsync as L

    cam = L.view_camera(mesh, PANEL_VIEW)
    L.measure_result(result, mesh, muscle_set.deform, cam, PANEL_SIZE, progress=progress)


class LipReview(QObject):
    """The lip-sync side of the editor (owned by the EditorController)."""

    changed = Signal()  # track / result replaced
    progress = Signal(int, int, str)
    busyChanged = Signal(bool)

    def __init__(self, ctl):
        super().__init__(ctl)
        self.ctl = ctl
        self.track = None
        self.result = None
        self.frames: FrameSource | None = None
        self.worker: Worker | None = None
        self._gains = None  # the gains self.result was driven with
        self._analysed = None  # (track, result, gains) of a finished import, until synced
        self._measurer = None  # core LipMeasurer of the panel camera (built on first use)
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
        mesh, data, proj = self.ctl.mesh, self.ctl.muscles.data(), self.ctl.project
        w = Worker(lambda progress: analyse(path, mesh, data, proj, progress), name="lip analysis")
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
            from nurbsface.core.project import video_timing
            from nurbsface.core.timeline import LipSource

            proj, tl = self.ctl.project, self.ctl.timeline
            # the analysed (and 3D-measured) result goes with this very track object
            self._analysed = (track, result, gains)
            cmds = [
                SetLipSource(tl, LipSource(data=track)),
                SetValue(proj, "video", None, Path(path).resolve(), text="Set video"),
            ]
            if not proj.gains.rows:
                cmds.append(SetValue(proj, "gains", None, gains, text="Set gains"))
            # the timeline becomes the video's (frame k = video frame k), in the same undo step
            fps, dur = video_timing(track)
            before = (tl.fps, tl.duration)
            cmds.append(SetValue(tl, "fps", lambda t, v: t.set_fps(v), fps, text="Set frame rate"))
            cmds.append(
                SetValue(tl, "duration", lambda t, v: t.set_duration(v), dur, text="Set duration")
            )
            self.ctl.push(MacroCommand(cmds, text=f"Import video {Path(path).name}"))
            self.sync()
            found = sum(f.found for f in track.frames)
            timing = ""
            if abs(before[0] - fps) > 1e-9 or abs(before[1] - dur) > 1e-9:
                timing = (
                    f"; timeline set to the video's {fps:g} fps, {dur:.2f} s "
                    f"(was {before[0]:g} fps, {before[1]:.2f} s; undo to restore)"
                )
            msg = f"{Path(path).name}: lips found in {found} of {len(track.frames)} frames{timing}"
            self.ctl.status.emit(msg)
            if timing:
                self.ctl.info.emit(msg)
        except Exception as exc:  # noqa: BLE001 - a slot never raises
            log.exception("import failed")
            self.ctl.error.emit(f"cannot use the analysis: {exc}")

    # ------------------------------------------------------------------ state from the project
    def sync(self) -> None:
        """Re-derive the lip-sync result and the video frames from the project (after import,
        undo, open): the result is kept while the project's LipTrack and gains are the same
        objects."""
        from nurbsface.core import lipsync as L

        proj = self.ctl.project
        src = None if proj is None else proj.timeline.lip_source
        try:
            track = None if src is None else src.track
        except (NurbsfaceError, OSError) as exc:
            self.ctl.error.emit(str(exc))
            track = None
        analysed = self._analysed
        if track is None:
            new = (None, None)
        elif analysed is not None and track is analysed[0]:
            new = analysed[:2]
            self._gains = analysed[2]
            self._analysed = None
        elif track is self.track and self.result is not None and self._gains is proj.gains:
            new = (self.track, self.result)
        else:
            known = self.ctl.muscles.names if self.ctl.muscles is not None else ()
            new = (track, L.drive_for(proj, track, known))
            self._gains = proj.gains
            self._measure_later(new[1])
        video = None if proj is None else proj.video
        if self.frames is not None and (video is None or self.frames.path != Path(video)):
            self.frames.close()
            self.frames = None
        if video is not None and self.frames is None and Path(video).exists():
            try:
                self.frames = FrameSource(video)
            except NurbsfaceError as exc:
                self.ctl.error.emit(str(exc))
        if new[0] is not self.track or new[1] is not self.result:
            self.track, self.result = new
            self.changed.emit()

    # ------------------------------------------------------------------ the 3D side
    _measure_worker: Worker | None = None
    _shut = False

    def _measure_later(self, result) -> None:
        """Measure the head's lips at every frame of ``result`` (its ``q_3d`` and ``errors``:
        the plot's dashed curves) in the background, as an import's analysis does, for a result
        derived from the project itself (an opened project, an undo, new gains)."""
        self._cancel_measure()
        if result is None or self.ctl.muscles is None or self.ctl.mesh is None:
            return
        mesh, data = self.ctl.mesh, self.ctl.muscles.data()

        def body(progress):
            import copy

            from nurbsface.core.muscles import MuscleSet

            r = copy.copy(result)  # the GUI keeps reading the original meanwhile
            measure(r, mesh, MuscleSet.from_dict(data).bind(mesh), progress)
            return r.q_3d, r.errors

        w = Worker(body, name="3D lip measurement")
        w.signals.finished.connect(lambda res, r=result: self._measured(r, res))
        w.signals.failed.connect(lambda msg: log.warning("3D lip measurement failed: %s", msg))
        w.signals.done.connect(lambda w=w: self._measure_done(w))
        self._measure_worker = w
        start(w)

    def _measured(self, result, res) -> None:
        if self._shut or result is not self.result:
            return  # closed, or replaced meanwhile (its own measurement follows)
        result.q_3d, result.errors = res
        self.changed.emit()

    def _measure_done(self, w) -> None:
        if self._measure_worker is w:
            self._measure_worker = None

    def _cancel_measure(self) -> None:
        if self._measure_worker is not None:
            self._measure_worker.cancel()
            self._measure_worker = None

    @property
    def enabled(self) -> bool:
        tl = self.ctl.timeline
        return tl is not None and tl.lip_source is not None and tl.lip_source.enabled

    def lip_fn(self):
        """Per-frame muscle activations of the lip track as a timeline source (or None)."""
        if self.result is None:
            return None
        from nurbsface.core.lipsync import lip_timeline_fn

        return lip_timeline_fn(self.track, self.result)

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
        the frame has no lips (w relative, heights and gap in mouth widths)."""
        from nurbsface.core import lipsync as L

        if self.result is None or not self.result.found[i]:
            return None
        if self._measurer is None:
            mesh = self.ctl.mesh
            self._measurer = L.LipMeasurer(mesh, L.view_camera(mesh, PANEL_VIEW), PANEL_SIZE)
        q3 = self._measurer.q(vertices)
        return {k: abs(float(q3[k]) - float(self.result.q_video[k][i])) for k in L.FIDELITY_PARAMS}

    # ------------------------------------------------------------------ bake
    def bake(self) -> bool:
        """The lip track's activations as muscle keyframes (one undo step; lip source disabled)."""
        from nurbsface.core.commands import BakeLipTrack
        from nurbsface.core.lipsync import bake_lip_tracks

        if self.result is None:
            self.ctl.error.emit("no lip track to bake: import a video first")
            return False
        off = self.ctl.timeline.lip_source.offset if self.ctl.timeline.lip_source else 0.0
        tracks = bake_lip_tracks(self.track, self.result, off, tolerance=0.01)
        ok = self.ctl.push(BakeLipTrack(self.ctl.timeline, tracks))
        if ok:
            n = sum(len(t) for t in tracks)
            self.ctl.status.emit(
                f"baked the lip track: {n} keyframes on {len(tracks)} muscle tracks"
            )
        return ok

    def shutdown(self) -> None:
        self._shut = True
        if self.worker is not None:
            self.worker.cancel()
        self._cancel_measure()
        pool().waitForDone(5000)
        if self.frames is not None:
            self.frames.close()
            self.frames = None
