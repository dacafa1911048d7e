"""Live mode: a camera, or a video file played at its real speed, drives the head through the
per-frame lip analysis; the latency from frame capture to rendered head is measured.

Threads: a pool worker reads frames on the source's clock (a file is paced to its fps, frames
are never queued: when the analysis or the GUI falls behind, frames are dropped, as a camera
would) and runs :class:`~nurbsface.core.lips.track.LipAnalyzer` on each (OpenCV/numpy only). The
newest result is handed to the GUI thread through a one-slot mailbox; the GUI maps it to muscle
activations with the core streaming driver (:class:`nurbsface.core.lipsync.LipStream`: the
project's gains, a running neutral reference), poses the head through the core engine (the
activations take the lip source's place), renders synchronously and stamps the latency =
render done - frame captured (one ``perf_counter`` clock). Frames come through
:mod:`nurbsface.core.video` (:func:`open_frames`, :func:`open_camera`).
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
from PySide6.QtCore import QObject, Signal

from nurbsface.core.errors import Cancelled, NurbsfaceError

from ..workers import Worker, pool, start

log = logging.getLogger(__name__)


class _Mailbox(QObject):
    ready = Signal()


class LiveSession(QObject):
    """One live run. ``started``/``stopped(str)``, ``updated()`` after every rendered frame.

    After (or during) the run: ``latencies`` (s, per rendered frame) and the frame counters,
    which add up: of ``frames_total`` source frames, ``frames_skipped`` were passed over unread
    while the analysis was late (as a camera drops them) and ``frames_read`` were analysed; of
    those, ``frames_rendered`` reached the screen and ``frames_dropped`` were replaced by a newer
    one before the GUI took them (``frames_read == frames_rendered + frames_dropped`` once the
    run is over). ``stats()`` gives them all.
    """

    started = Signal()
    stopped = Signal(str)
    updated = Signal()

    def __init__(self, ctl, render_fn, parent=None):
        super().__init__(parent)
        self.ctl = ctl
        self.render_fn = render_fn  # () -> None: render the viewport(s) now (GUI thread)
        self.worker: Worker | None = None
        self._box = _Mailbox()
        self._box.ready.connect(self._on_ready)
        self._lock = threading.Lock()
        self._latest = None
        self.latencies: list[float] = []
        self.frames_read = 0
        self.frames_rendered = 0
        self.frames_dropped = 0
        self.frames_skipped = 0
        self.source = ""
        self.last_frame = None  # BGR with the contour drawn
        self.last_record = None
        self._stream = None  # core LipStream of the current run
        self.wall_s = 0.0
        self.video_s = 0.0

    @property
    def running(self) -> bool:
        return self.worker is not None

    # ------------------------------------------------------------------ control
    def start(self, source) -> bool:
        """``source``: a video path (played at its real speed) or an int camera index."""
        from nurbsface.core.lipsync import LipStream, gains_for
        from nurbsface.core.video import open_camera, open_frames

        if self.running:
            return False
        try:
            cap = open_camera(source) if isinstance(source, int) else open_frames(source)
        except (NurbsfaceError, OSError) as exc:
            self.ctl.error.emit(str(exc))
            return False
        fps = cap.fps  # 0 for a camera: not paced
        if self.ctl.muscles is None:
            self.ctl.error.emit("live mode needs muscles")
            cap.close()
            return False
        self.source = str(source)
        self.latencies.clear()
        self.frames_read = self.frames_rendered = self.frames_dropped = self.frames_skipped = 0
        self._stream = LipStream(gains_for(self.ctl.project), self.ctl.muscles.names)
        self.video_s = 0.0
        w = Worker(lambda progress: self._run(cap, fps, progress), name="live")
        w.signals.failed.connect(lambda m: self._finish(m, error=True))
        w.signals.finished.connect(lambda _r: self._finish("the video ended"))
        w.signals.cancelled.connect(lambda: self._finish("stopped"))
        self.worker = w
        self._t_start = time.perf_counter()
        start(w)
        self.started.emit()
        return True

    def stop(self) -> None:
        if self.worker is not None:
            self.worker.cancel()

    def wait(self, ms: int = 5000) -> None:
        pool().waitForDone(ms)

    @property
    def frames_total(self) -> int:
        """Source frames passed so far (analysed or skipped)."""
        return self.frames_read + self.frames_skipped

    def _finish(self, why: str, error: bool = False) -> None:
        self.worker = None
        with self._lock:  # a frame analysed but never shown: dropped
            if self._latest is not None:
                self._latest = None
                self.frames_dropped += 1
        self.wall_s = time.perf_counter() - self._t_start
        self.ctl.set_live_activations(None)
        if error:
            self.ctl.error.emit(why)
        self.stopped.emit(why)

    # ------------------------------------------------------------------ worker thread
    def _run(self, cap, fps: float, progress):
        """Pool thread: read at real speed, analyse, post the newest result."""
        from nurbsface.core.lips.track import LipAnalyzer

        an = LipAnalyzer(smooth=True)
        t0 = time.perf_counter()
        i = 0
        try:
            while True:
                progress(i, 0, "live")  # raises Cancelled on stop
                if fps > 0:  # a file: wait for frame i's time on the wall clock
                    due = t0 + i / fps
                    now = time.perf_counter()
                    if now < due:
                        time.sleep(due - now)
                    elif now - due > 1.0 / fps:  # we are late: skip frames like a camera would
                        for _ in range(int((now - due) * fps)):
                            if not cap.grab():
                                return None
                            self.frames_skipped += 1
                            i += 1
                frame = cap.read()
                captured = time.perf_counter()
                if frame is None:
                    self.video_s = i / fps if fps > 0 else captured - t0
                    return None
                self.frames_read += 1
                rec = an.process(frame, (i / fps) if fps > 0 else captured - t0)
                with self._lock:
                    if self._latest is not None:
                        self.frames_dropped += 1  # the GUI did not take the previous one
                    self._latest = (i, captured, frame, rec)
                self._box.ready.emit()
                i += 1
        except Cancelled:
            raise
        finally:
            cap.close()

    # ------------------------------------------------------------------ GUI thread
    def _on_ready(self) -> None:
        with self._lock:
            item, self._latest = self._latest, None
            if item is not None and self.worker is None:
                self.frames_dropped += 1  # arrived after the run ended: never shown
        if item is None or self.worker is None:
            return
        try:
            i, captured, frame, rec = item
            self.last_record = rec
            self.last_index = i
            acts = self.activations(rec)
            self.ctl.set_live_activations(acts)
            self.ctl.flush()
            from nurbsface.core.lips.track import draw_lip_overlay

            self.last_frame = draw_lip_overlay(frame, rec)
            self.render_fn()
            self.latencies.append(time.perf_counter() - captured)
            self.frames_rendered += 1
            self.updated.emit()
        except Exception as exc:  # noqa: BLE001 - a slot never raises
            log.exception("live frame failed")
            self.ctl.error.emit(f"live mode: {exc}")
            self.stop()

    def activations(self, rec) -> dict[str, float]:
        """Muscle activations of one LipFrame (the core streaming driver)."""
        return self._stream.push(rec)

    def stats(self) -> dict:
        lat = np.asarray(self.latencies) * 1e3
        return {
            "source": self.source,
            "frames_read": self.frames_read,
            "frames_rendered": self.frames_rendered,
            "frames_dropped": self.frames_dropped,
            "frames_skipped": self.frames_skipped,
            "frames_total": self.frames_total,
            "wall_s": round(self.wall_s, 3),
            "latency_ms_median": round(float(np.median(lat)), 1) if len(lat) else None,
            "latency_ms_p95": round(float(np.percentile(lat, 95)), 1) if len(lat) else None,
            "latency_ms_max": round(float(lat.max()), 1) if len(lat) else None,
            "rendered_fps": round(self.frames_rendered / self.wall_s, 1) if self.wall_s else None,
        }
