"""The lip-sync review panel: the video frame with its lip contour next to the 3D head at the same
frame, the fidelity of that frame, and a plot of the lip parameters (video vs 3D) over time.

Import runs in the background: :meth:`LipReviewPanel.set_progress` shows it, the Cancel button
asks to stop. The 3D side is its own :class:`~nurbsface.widgets.viewport.Viewport` (lower-face
view) fed with the same vertices as the main viewport.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QEvent, QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QColor, QImage, QPainter, QPen, QPolygonF
from PySide6.QtWidgets import (
    QCheckBox,
    QHBoxLayout,
    QLabel,
    QProgressBar,
    QPushButton,
    QSizePolicy,
    QSplitter,
    QVBoxLayout,
    QWidget,
)

PARAM_COLORS = {
    "w": QColor(90, 200, 255),
    "h1": QColor(255, 190, 70),
    "h2": QColor(120, 230, 120),
    "gap": QColor(240, 110, 200),
}


def bgr_to_qimage(img: np.ndarray) -> QImage:
    rgb = np.ascontiguousarray(img[:, :, ::-1])
    h, w = rgb.shape[:2]
    return QImage(rgb.data, w, h, 3 * w, QImage.Format_RGB888).copy()


class ImageView(QWidget):
    """Shows a QImage scaled to fit, aspect kept (never cv2.imshow).

    ``focus`` (a QRectF in image pixels, or None) shows only that part, enlarged: the lip review
    zooms to the mouth. ``caption`` is drawn over the picture in the widget's own (readable) font.
    """

    def __init__(self, placeholder: str = "", parent=None):
        super().__init__(parent)
        self.image: QImage | None = None
        self.placeholder = placeholder
        self.default_placeholder = placeholder
        self.focus: QRectF | None = None
        self.caption = ""
        self.setMinimumSize(160, 120)
        self.setSizePolicy(QSizePolicy.Expanding, QSizePolicy.Expanding)

    def set_image(self, img: QImage | None, focus: QRectF | None = None, caption: str = "") -> None:
        self.image = img
        self.focus = focus
        self.caption = caption
        self.update()

    def source_rect(self) -> QRectF:
        """The part of the image shown: ``focus`` grown to the widget's aspect, inside the image."""
        iw, ih = self.image.width(), self.image.height()
        if self.focus is None or self.focus.isEmpty():
            return QRectF(0, 0, iw, ih)
        f = QRectF(self.focus)
        aspect = self.width() / max(self.height(), 1)
        w, h = f.width(), f.height()
        if w / max(h, 1e-6) < aspect:
            w = h * aspect
        else:
            h = w / aspect
        w, h = min(w, iw), min(h, ih)
        x = min(max(f.center().x() - w / 2, 0.0), iw - w)
        y = min(max(f.center().y() - h / 2, 0.0), ih - h)
        return QRectF(x, y, w, h)

    def paintEvent(self, _ev) -> None:  # noqa: N802
        p = QPainter(self)
        try:
            p.fillRect(self.rect(), QColor(20, 21, 25))
            if self.image is None or self.image.isNull():
                p.setPen(QColor(150, 150, 160))
                p.drawText(
                    self.rect().adjusted(8, 8, -8, -8),
                    Qt.AlignCenter | Qt.TextWordWrap,
                    self.placeholder,
                )
                return
            src = self.source_rect()
            s = min(self.width() / src.width(), self.height() / src.height())
            w, h = src.width() * s, src.height() * s
            p.setRenderHint(QPainter.SmoothPixmapTransform)
            p.drawImage(
                QRectF((self.width() - w) / 2, (self.height() - h) / 2, w, h), self.image, src
            )
            if self.caption:
                # wrapped to the view's width (a narrow panel cut a one-line caption at both
                # ends: "35.2 h1 6.9 h2 22.5 gap 11.9 |")
                fm = p.fontMetrics()
                room = max(self.width() - 20, 40)
                text = fm.boundingRect(0, 0, room, 10 * fm.height(), Qt.TextWordWrap, self.caption)
                box = QRectF(4, 4, text.width() + 12, text.height() + 6)
                p.fillRect(box, QColor(0, 0, 0, 170))
                p.setPen(QColor(235, 235, 235))
                p.drawText(box.adjusted(6, 3, -6, -3), Qt.AlignLeft | Qt.TextWordWrap, self.caption)
        finally:
            p.end()


class ParamPlot(QWidget):
    """Normalised lip parameters over frames: video (solid) and 3D head (dashed), playhead line.
    A click or drag scrubs (``scrubbed(frame)``); ``dragging(True)`` at the first move with the
    button held, ``dragging(False)`` at its release (a click alone emits neither)."""

    scrubbed = Signal(int)
    dragging = Signal(bool)
    _drag = False

    def __init__(self, parent=None):
        super().__init__(parent)
        self.video: dict[str, np.ndarray] = {}
        self.head: dict[str, np.ndarray] = {}
        self.found: np.ndarray | None = None
        self.frame = 0
        self.setMinimumHeight(110)
        # a click takes the keyboard focus (as the timeline does): Space then plays and the
        # arrows step, whatever had the focus before (a muscle list keeps Space for itself)
        self.setFocusPolicy(Qt.ClickFocus)

    def set_data(self, video, head, found) -> None:
        self.video = {
            k: np.asarray(v, float) for k, v in (video or {}).items() if k in PARAM_COLORS
        }
        self.head = {k: np.asarray(v, float) for k, v in (head or {}).items() if k in PARAM_COLORS}
        self.found = None if found is None else np.asarray(found, bool)
        self._curves = None
        self.update()

    def set_frame(self, i: int) -> None:
        if int(i) == self.frame:
            return
        self.frame = int(i)
        self.update()

    def resizeEvent(self, ev) -> None:  # noqa: N802
        self._curves = None
        super().resizeEvent(ev)

    def _n(self) -> int:
        return len(self.found) if self.found is not None else 0

    def _x(self, i: float) -> float:
        return 30 + (self.width() - 40) * i / max(self._n() - 1, 1)

    _curves = None  # the plot without its playhead (a QPixmap), redrawn on new data or size

    def paintEvent(self, _ev) -> None:  # noqa: N802
        """The curves come from a cached picture; only the playhead is drawn per frame (the
        curves were redrawn on every playback frame)."""
        from PySide6.QtGui import QPixmap

        dpr = self.devicePixelRatioF() or 1.0
        if self._curves is None or self._curves.size() != self.size() * dpr:
            pm = QPixmap(self.size() * dpr)
            pm.setDevicePixelRatio(dpr)
            pp = QPainter(pm)
            try:
                pp.setFont(self.font())
                self._paint_curves(pp)
            finally:
                pp.end()
            self._curves = pm
        p = QPainter(self)
        try:
            p.drawPixmap(0, 0, self._curves)
            if self._n():
                px = self._x(self.frame)
                p.setPen(QPen(QColor(255, 80, 70), 2))
                p.drawLine(QPointF(px, 0), QPointF(px, self.height()))
        finally:
            p.end()

    def _paint_curves(self, p: QPainter) -> None:
        p.fillRect(self.rect(), QColor(30, 32, 38))
        n = self._n()
        if n == 0:
            p.setPen(QColor(150, 150, 160))
            p.drawText(self.rect(), Qt.AlignCenter, "lip parameters over time appear here")
            return
        vals = [
            v[self.found]
            for v in list(self.video.values()) + list(self.head.values())
            if len(v) == n
        ]
        allv = np.concatenate(vals) if vals else np.zeros(1)
        allv = allv[np.isfinite(allv)]
        lo, hi = (float(allv.min()), float(allv.max())) if len(allv) else (-1.0, 1.0)
        if hi - lo < 1e-6:
            lo, hi = lo - 0.5, hi + 0.5
        top, bottom = 8.0, self.height() - 18.0

        def y(v):
            return bottom - (v - lo) / (hi - lo) * (bottom - top)

        p.setPen(QColor(70, 72, 80))
        p.drawLine(QPointF(30, y(0.0)), QPointF(self.width() - 10, y(0.0)))
        for src, dash in ((self.video, Qt.SolidLine), (self.head, Qt.DashLine)):
            for k, v in src.items():
                if len(v) != n:
                    continue
                pen = QPen(PARAM_COLORS[k], 1.6)
                pen.setStyle(dash)
                p.setPen(pen)
                run: list[QPointF] = []
                for i in range(n):
                    if self.found[i] and np.isfinite(v[i]):
                        run.append(QPointF(self._x(i), y(v[i])))
                    elif run:
                        p.drawPolyline(QPolygonF(run))
                        run = []
                if run:
                    p.drawPolyline(QPolygonF(run))
        x = 36
        for k, c in PARAM_COLORS.items():
            p.setPen(c)
            p.drawText(QPointF(x, self.height() - 4), k)
            x += 34
        p.setPen(QColor(180, 180, 190))
        p.drawText(QPointF(x + 6, self.height() - 4), "solid: video   dashed: 3D head")

    def _scrub(self, ev) -> None:
        n = self._n()
        if n:
            i = round((ev.position().x() - 30) / max(self.width() - 40, 1) * (n - 1))
            self.scrubbed.emit(int(min(max(i, 0), n - 1)))

    def mousePressEvent(self, ev) -> None:  # noqa: N802
        self._scrub(ev)

    def mouseMoveEvent(self, ev) -> None:  # noqa: N802
        self._scrub(ev)  # first: the switch to a drag renders with the new frame, once
        if ev.buttons() & Qt.LeftButton and not self._drag:
            self._drag = True
            self.dragging.emit(True)

    def mouseReleaseEvent(self, ev) -> None:  # noqa: N802
        if self._drag:
            self._drag = False
            self.dragging.emit(False)


class _LabelStrip(QWidget):
    """A fixed-height strip (two lines at least) holding one label outside any layout, so that
    a new text never asks the window for a new layout; shown and hidden with its label.

    It is as tall as its label's text needs at its width (a fixed two lines cut the live
    status's third line at 1280x720): it grows when a new text needs more room (rare: the
    window is laid out again then) and fits its text again only when its width changes."""

    def __init__(self, label: QLabel, lines: int = 2):
        super().__init__()
        self.label = label
        label.setParent(self)
        self.floor = lines * label.fontMetrics().lineSpacing() + 4
        self.setFixedHeight(self.floor)
        self.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Fixed)
        self._fit_width = -1
        label.installEventFilter(self)

    def needed_height(self) -> int:
        need = self.label.heightForWidth(self.width()) if self.label.text() else 0
        return max(self.floor, need)

    def refit(self, grow_only: bool = False) -> None:
        h = self.needed_height()
        if grow_only:
            h = max(h, self.height())
        if h != self.height():
            self.setFixedHeight(h)

    def event(self, ev) -> bool:
        # a new text of the label (QLabel.setText asks its parent, this strip, for a layout)
        if ev.type() == QEvent.LayoutRequest:
            self.refit(grow_only=True)
        return super().event(ev)

    def eventFilter(self, obj, ev):  # noqa: N802 - Qt API
        t = ev.type()
        if obj is self.label and t in (QEvent.ShowToParent, QEvent.HideToParent):
            self.setVisible(t == QEvent.ShowToParent)
            if t == QEvent.ShowToParent:
                self.refit(grow_only=True)
        return False

    def resizeEvent(self, ev) -> None:  # noqa: N802
        self.label.setGeometry(self.rect())
        super().resizeEvent(ev)
        if self.width() != self._fit_width:
            self._fit_width = self.width()
            self.refit()


class LipReviewPanel(QWidget):
    importRequested = Signal()
    cancelRequested = Signal()
    bakeRequested = Signal()
    enableToggled = Signal(bool)
    zoomToggled = Signal(bool)
    liveRequested = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        from .viewport import Viewport

        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        bar = QHBoxLayout()
        self.btn_import = QPushButton("Import video…")
        self.btn_bake = QPushButton("Bake to keyframes")
        self.btn_bake.setToolTip(
            "Turn the lip track into muscle keyframes (and switch the live lip track off)"
        )
        self.chk_enabled = QCheckBox("Lip track drives the mouth")
        self.btn_live = QPushButton("Live…")
        self.btn_live.setToolTip(
            "Drive the head live from a video played at its real speed (or a camera)"
        )
        self.chk_zoom = QCheckBox("Zoom to the mouth")
        self.chk_zoom.setToolTip("Show the video around the lips, enlarged, to judge them")
        self.chk_zoom.setChecked(True)
        for w in (self.btn_import, self.btn_bake):
            bar.addWidget(w)
        bar.addStretch(1)
        bar.addWidget(self.btn_live)
        lay.addLayout(bar)
        # the checkboxes on their own row: one row of everything is wider than a laptop allows
        opts = QHBoxLayout()
        opts.addWidget(self.chk_enabled)
        opts.addWidget(self.chk_zoom)
        opts.addStretch(1)
        lay.addLayout(opts)
        prog = QHBoxLayout()
        self.progress = QProgressBar()
        self.progress.setTextVisible(True)
        self.btn_cancel = QPushButton("Cancel")
        prog.addWidget(self.progress, 1)
        prog.addWidget(self.btn_cancel)
        self.progress_row = QWidget()
        self.progress_row.setLayout(prog)
        self.progress_row.hide()
        lay.addWidget(self.progress_row)
        self.split = QSplitter(Qt.Horizontal)
        self.video_view = ImageView(
            "Import a video of a speaker: its frame and the extracted lip "
            "contour appear here, next to the 3D head."
        )
        self.split.addWidget(self.video_view)
        self.head_view = Viewport(view="lower-face", interactive=False, cull_to_view=True)
        self.split.addWidget(self.head_view)
        self.split.setSizes([560, 400])
        lay.addWidget(self.split, 3)
        # the per-frame texts must never lay the window out again: a width set by the text
        # grew the dock on every scrub (both 3D views were resized and rendered twice), and a
        # label in a layout asks the whole window for a new layout at each text (every
        # playback frame): each label lives in a fixed-height strip, outside any layout
        self.live_label = QLabel("")
        self.fidelity = QLabel("")
        for label in (self.live_label, self.fidelity):
            label.setTextFormat(Qt.RichText)
            label.setWordWrap(True)
            lay.addWidget(_LabelStrip(label))
        self.live_label.hide()
        self.plot = ParamPlot()
        lay.addWidget(self.plot, 1)
        self.btn_import.clicked.connect(self.importRequested)
        self.btn_cancel.clicked.connect(self.cancelRequested)
        self.btn_bake.clicked.connect(self.bakeRequested)
        self.chk_enabled.toggled.connect(self.enableToggled)
        self.btn_live.clicked.connect(self.liveRequested)
        self.chk_zoom.toggled.connect(self.zoomToggled)
        self.set_has_track(False, False)

    def set_busy(self, busy: bool) -> None:
        self.progress_row.setVisible(busy)
        self.btn_import.setEnabled(not busy)
        if busy:
            self.progress.setRange(0, 0)
            self.progress.setFormat("starting…")

    def set_progress(self, done: int, total: int, label: str) -> None:
        self.progress.setRange(0, max(total, 1))
        self.progress.setValue(min(done, total))
        self.progress.setFormat(f"{label} %p%")

    def set_has_track(self, has: bool, enabled: bool) -> None:
        self.btn_bake.setEnabled(has)
        self.chk_enabled.setEnabled(has)
        self.chk_enabled.blockSignals(True)
        self.chk_enabled.setChecked(enabled)
        self.chk_enabled.blockSignals(False)

    def set_fidelity(self, frame: int | None, fid: dict | None, found: bool) -> None:
        if frame is None:
            self.fidelity.setText("")
        elif not found:
            self.fidelity.setText(f"frame {frame}: <b>no lips in this frame</b> — neutral mouth")
        elif fid is not None:
            parts = "  ".join(f"{k} <b>{v:.1%}</b>" for k, v in fid.items())
            self.fidelity.setText(
                f"frame {frame} · fidelity error (|3D − video|, mouth widths): {parts}"
            )

    def set_live(self, running: bool) -> None:
        self.btn_live.setText("Stop live" if running else "Live…")
        self.btn_import.setEnabled(not running)
        self.live_label.setVisible(running or bool(self.live_label.text()))
        # the review's per-frame fidelity says nothing about the live frames: its room goes to
        # the live video
        self.fidelity.setVisible(not running)

    def shutdown(self) -> None:
        self.head_view.shutdown()
