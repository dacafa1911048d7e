"""The timeline: a ruler with the playhead, one row per track (AUs, muscles, the lip track),
keyframes as diamonds, AU onset/apex/offset events as bars; scrub, zoom and scroll.

The widget paints a read-only snapshot (:meth:`TimelineView.set_model`) and reports intentions:

- ``scrubbed(t)``: the user clicked/dragged on the ruler (or empty track space);
- ``keySelected(kind, target, t)``; ``keyDragged(kind, target, t0, new_t, new_value)`` per mouse
  move (the controller merges one drag into one undo step) and ``dragFinished()``;
- ``keyDeleteRequested(kind, target, t)`` (Delete key); ``interpRequested(kind, target, t, interp)``
  (context menu); ``addKeyRequested()``.

Mouse: click the ruler to move the playhead; drag a key horizontally (time) and, with Shift,
vertically (value: the key's height in its row is the value); wheel scrolls, Ctrl+wheel zooms.
Keyboard focus is kept by the main window's shortcuts (space, arrows).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QColor, QFont, QPainter, QPen, QPolygonF
from PySide6.QtWidgets import QMenu, QSizePolicy, QWidget

RULER_H = 24
ROW_H = 26
LABEL_W = 190
PAD = 10  # px between the labels and time 0
KEY_R = 6
INTERP_COLORS = {"constant": QColor(230, 120, 80), "linear": QColor(240, 200, 80), "smooth": QColor(120, 200, 250)}


@dataclass
class RowData:
    kind: str                 # "au" | "muscle" | "lip"
    target: str
    label: str
    keys: list[tuple[float, float, str]] = field(default_factory=list)   # (t, value, interp)
    events: list[tuple] = field(default_factory=list)  # (start, apex_start, apex_end, end, intensity, id)
    curve: list[tuple[float, float]] | None = None  # (t, value) samples, drawn as a line


class TimelineView(QWidget):
    scrubbed = Signal(float)
    keySelected = Signal(str, str, float)
    keyDragged = Signal(str, str, float, float, float)
    dragFinished = Signal()
    keyDeleteRequested = Signal(str, str, float)
    interpRequested = Signal(str, str, float, str)
    eventDragged = Signal(int, float)       # event id, new start (s)
    eventDeleteRequested = Signal(int)      # event id

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setMinimumHeight(RULER_H + 3 * ROW_H)
        self.setSizePolicy(QSizePolicy.Expanding, QSizePolicy.Expanding)
        self.setFocusPolicy(Qt.ClickFocus)
        self.setMouseTracking(False)
        self.rows: list[RowData] = []
        self.duration = 5.0
        self.fps = 25.0
        self.time = 0.0
        self.t0 = 0.0            # left edge of the view (s)
        self.px_per_s = 120.0    # zoom
        self.row_offset = 0      # first visible row (vertical scroll)
        self.selected: tuple[str, str, float] | None = None
        self._drag: dict | None = None
        self._scrubbing = False
        self.auto_fit = True     # fit the time axis to the widget until the user zooms/scrolls

    def resizeEvent(self, ev) -> None:  # noqa: N802
        super().resizeEvent(ev)
        if self.auto_fit:
            self.fit()

    # ------------------------------------------------------------------ model
    def set_model(self, rows: list[RowData], duration: float, fps: float) -> None:
        self.rows = rows
        self.duration, self.fps = float(duration), float(fps)
        if self.selected and not any(r.kind == self.selected[0] and r.target == self.selected[1]
                                     and any(abs(k[0] - self.selected[2]) < 1e-9 for k in r.keys)
                                     for r in self.rows):
            self.selected = None
        self.row_offset = min(self.row_offset, max(0, len(rows) - 1))
        self.update()

    def set_time(self, t: float) -> None:
        self.time = float(t)
        x = self.t_to_x(t)
        if not self.auto_fit and (x < LABEL_W or x > self.width() - 10):  # keep the playhead in view
            self.t0 = max(0.0, t - 0.25 * (self.width() - LABEL_W) / self.px_per_s)
        self.update()

    def fit(self) -> None:
        self.auto_fit = True
        self.t0 = 0.0
        self.px_per_s = max(10.0, (self.width() - LABEL_W - PAD - 20) / max(self.duration, 1e-3))
        self.update()

    # ------------------------------------------------------------------ geometry
    def t_to_x(self, t: float) -> float:
        return LABEL_W + PAD + (t - self.t0) * self.px_per_s

    def x_to_t(self, x: float) -> float:
        return self.t0 + (x - LABEL_W - PAD) / self.px_per_s

    def row_rect(self, i: int) -> QRectF:
        return QRectF(0, RULER_H + (i - self.row_offset) * ROW_H, self.width(), ROW_H)

    def key_pos(self, i: int, t: float, v: float) -> QPointF:
        r = self.row_rect(i)
        return QPointF(self.t_to_x(t), r.bottom() - 4 - max(0.0, min(1.0, v)) * (ROW_H - 8))

    def row_at(self, y: float) -> int | None:
        if y < RULER_H:
            return None
        i = int((y - RULER_H) // ROW_H) + self.row_offset
        return i if 0 <= i < len(self.rows) else None

    def event_at(self, pos):
        """(row, event tuple) of the event bar under ``pos``, or None."""
        i = self.row_at(pos.y())
        if i is None:
            return None
        t = self.x_to_t(pos.x())
        for ev in self.rows[i].events:
            if ev[0] <= t <= ev[3] and len(ev) > 5:
                return i, ev
        return None

    def key_at(self, pos) -> tuple[int, float, float] | None:
        i = self.row_at(pos.y())
        if i is None:
            return None
        best = None
        for t, v, _interp in self.rows[i].keys:
            p = self.key_pos(i, t, v)
            d = abs(p.x() - pos.x()) + 0.5 * abs(p.y() - pos.y())
            if d <= KEY_R + 3 and (best is None or d < best[0]):
                best = (d, t, v)
        return None if best is None else (i, best[1], best[2])

    # ------------------------------------------------------------------ painting
    def paintEvent(self, _ev) -> None:  # noqa: N802
        p = QPainter(self)
        try:
            self._paint(p)
        finally:
            p.end()

    def _paint(self, p: QPainter) -> None:
        w, h = self.width(), self.height()
        p.fillRect(0, 0, w, h, QColor(34, 36, 42))
        small = QFont(self.font())
        small.setPointSizeF(max(7.0, small.pointSizeF() - 1))
        p.setFont(small)
        # rows
        for i, row in enumerate(self.rows):
            r = self.row_rect(i)
            if r.bottom() < RULER_H or r.top() > h:
                continue
            p.fillRect(r, QColor(40, 43, 50) if i % 2 else QColor(46, 49, 57))
            p.setPen(QColor(210, 210, 215))
            label = p.fontMetrics().elidedText(row.label, Qt.ElideRight, LABEL_W - 12)
            p.drawText(QRectF(6, r.top(), LABEL_W - 10, ROW_H), Qt.AlignVCenter | Qt.AlignLeft, label)
            p.save()
            p.setClipRect(QRectF(LABEL_W, r.top(), w - LABEL_W, ROW_H))
            p.fillRect(QRectF(LABEL_W - 1, r.top(), 1, ROW_H), QColor(70, 72, 80))
            for (s, a0, a1, e, inten, *_id) in row.events:
                top = r.bottom() - 4 - inten * (ROW_H - 8)
                poly = QPolygonF([QPointF(self.t_to_x(s), r.bottom() - 3), QPointF(self.t_to_x(a0), top),
                                  QPointF(self.t_to_x(a1), top), QPointF(self.t_to_x(e), r.bottom() - 3)])
                p.setPen(QPen(QColor(150, 220, 150), 1))
                p.setBrush(QColor(90, 170, 90, 120))
                p.drawPolygon(poly)
            if row.curve:  # the evaluated curve (interpolation visible), or the lip track
                color = QColor(200, 160, 255) if row.kind == "lip" else QColor(135, 140, 158)
                p.setPen(QPen(color, 1.5))
                pts = [self.key_pos(i, t, v) for t, v in row.curve]
                p.drawPolyline(QPolygonF(pts))
            for t, v, interp in row.keys:
                c = self.key_pos(i, t, v)
                sel = self.selected == (row.kind, row.target, t)
                diamond = QPolygonF([QPointF(c.x(), c.y() - KEY_R), QPointF(c.x() + KEY_R, c.y()),
                                     QPointF(c.x(), c.y() + KEY_R), QPointF(c.x() - KEY_R, c.y())])
                p.setPen(QPen(QColor(255, 255, 255) if sel else QColor(20, 20, 20), 2 if sel else 1))
                p.setBrush(INTERP_COLORS.get(interp, QColor(200, 200, 200)))
                p.drawPolygon(diamond)
            p.restore()
        if not self.rows:
            p.setPen(QColor(150, 150, 160))
            p.drawText(QRectF(LABEL_W, RULER_H, w - LABEL_W, h - RULER_H), Qt.AlignCenter,
                       "No tracks yet: set a slider and press K (or the \u25c6 button) to keyframe it")
        # ruler
        p.fillRect(0, 0, w, RULER_H, QColor(28, 30, 35))
        p.fillRect(QRectF(self.t_to_x(self.duration), RULER_H, max(0.0, w - self.t_to_x(self.duration)), h),
                   QColor(0, 0, 0, 70))
        step = self._tick_step()
        t = (int(self.t0 / step)) * step
        p.setPen(QColor(170, 170, 180))
        while self.t_to_x(t) < w:
            x = self.t_to_x(t)
            if x >= LABEL_W:
                p.drawLine(QPointF(x, RULER_H - 8), QPointF(x, RULER_H))
                p.drawText(QPointF(x + 2, RULER_H - 10), f"{t:g}s")
            t += step
        # frame ticks when zoomed in
        if self.px_per_s / self.fps >= 6:
            p.setPen(QColor(90, 90, 100))
            f0 = int(self.t0 * self.fps)
            while self.t_to_x(f0 / self.fps) < w:
                x = self.t_to_x(f0 / self.fps)
                if x >= LABEL_W:
                    p.drawLine(QPointF(x, RULER_H - 4), QPointF(x, RULER_H))
                f0 += 1
        p.setPen(QColor(200, 200, 210))
        frame = round(self.time * self.fps)
        p.drawText(QRectF(6, 0, LABEL_W - 10, RULER_H), Qt.AlignVCenter | Qt.AlignLeft,
                   f"{self.time:6.2f} s  · f{frame}")
        # playhead
        x = self.t_to_x(self.time)
        if x >= LABEL_W:
            p.setPen(QPen(QColor(255, 80, 70), 2))
            p.drawLine(QPointF(x, 0), QPointF(x, h))

    def _tick_step(self) -> float:
        for s in (0.1, 0.2, 0.5, 1, 2, 5, 10, 30, 60):
            if s * self.px_per_s >= 60:
                return s
        return 120.0

    # ------------------------------------------------------------------ mouse / keys
    def mousePressEvent(self, ev) -> None:  # noqa: N802
        pos = ev.position()
        if ev.button() == Qt.RightButton:
            self._context_menu(ev)
            return
        if ev.button() != Qt.LeftButton or pos.x() < LABEL_W:
            return
        hit = self.key_at(pos)
        if hit is not None:
            i, t, v = hit
            row = self.rows[i]
            self.selected = (row.kind, row.target, t)
            self._drag = {"row": i, "t": t, "v": v, "x0": pos.x(), "y0": pos.y(), "moved": False}
            self.keySelected.emit(row.kind, row.target, t)
            self.update()
            return
        ev_hit = self.event_at(pos)
        if ev_hit is not None:
            self._drag = {"event": ev_hit[1][5], "start": ev_hit[1][0], "x0": pos.x(), "moved": False,
                          "len": ev_hit[1][3] - ev_hit[1][0]}
            return
        self.selected = None
        self._scrubbing = True
        self.scrubbed.emit(max(0.0, self.x_to_t(pos.x())))

    def mouseMoveEvent(self, ev) -> None:  # noqa: N802
        pos = ev.position()
        if self._scrubbing:
            self.scrubbed.emit(max(0.0, self.x_to_t(pos.x())))
            return
        d = self._drag
        if d is None:
            return
        if "event" in d:
            new = d["start"] + (pos.x() - d["x0"]) / self.px_per_s
            new = round(max(0.0, min(self.duration - d["len"], new)) * self.fps) / self.fps
            if new != d.get("cur", d["start"]):
                d["cur"] = new
                d["moved"] = True
                self.eventDragged.emit(d["event"], new)
            return
        row = self.rows[d["row"]]
        if row.kind == "lip":
            return
        new_t = max(0.0, min(self.duration, d["t"] + (pos.x() - d["x0"]) / self.px_per_s))
        new_t = round(new_t * self.fps) / self.fps  # snap to frames
        new_v = d["v"]
        if ev.modifiers() & Qt.ShiftModifier:
            new_v = max(0.0, min(1.0, d["v"] - (pos.y() - d["y0"]) / (ROW_H - 8)))
        cur_t = self.selected[2] if self.selected else d["t"]
        if new_t != cur_t or new_v != d.get("cur_v", d["v"]):
            self.keyDragged.emit(row.kind, row.target, cur_t, new_t, new_v)
            self.selected = (row.kind, row.target, new_t)
            d["cur_v"] = new_v
            d["moved"] = True

    def mouseReleaseEvent(self, ev) -> None:  # noqa: N802
        if self._drag is not None and self._drag.get("moved"):
            self.dragFinished.emit()
        self._drag = None
        self._scrubbing = False

    def wheelEvent(self, ev) -> None:  # noqa: N802
        dy = ev.angleDelta().y()
        if ev.modifiers() & (Qt.ControlModifier | Qt.ShiftModifier):
            self.auto_fit = False
        if ev.modifiers() & Qt.ControlModifier:
            t_mouse = self.x_to_t(ev.position().x())
            self.px_per_s = max(5.0, min(4000.0, self.px_per_s * (1.25 if dy > 0 else 0.8)))
            self.t0 = max(0.0, t_mouse - (ev.position().x() - LABEL_W) / self.px_per_s)
        elif ev.modifiers() & Qt.ShiftModifier or abs(ev.angleDelta().x()) > abs(dy):
            self.t0 = max(0.0, self.t0 - (dy or ev.angleDelta().x()) / 120 * 60 / self.px_per_s)
        else:
            self.row_offset = max(0, min(len(self.rows) - 1, self.row_offset - (1 if dy > 0 else -1)))
        self.update()

    def keyPressEvent(self, ev) -> None:  # noqa: N802
        if ev.key() in (Qt.Key_Delete, Qt.Key_Backspace) and self.selected and self.selected[0] != "lip":
            self.keyDeleteRequested.emit(*self.selected)
            self.selected = None
            return
        ev.ignore()

    def _context_menu(self, ev) -> None:
        hit = self.key_at(ev.position())
        if hit is None:
            e = self.event_at(ev.position())
            if e is not None:
                menu = QMenu(self)
                a = menu.addAction("Delete AU event")
                a.triggered.connect(lambda: self.eventDeleteRequested.emit(e[1][5]))
                menu.popup(ev.globalPosition().toPoint())
            return
        i, t, _v = hit
        row = self.rows[i]
        if row.kind == "lip":
            return
        self.selected = (row.kind, row.target, t)
        menu = QMenu(self)
        for name in ("constant", "linear", "smooth"):
            a = menu.addAction(f"Interpolation: {name}")
            a.triggered.connect(lambda _=False, n=name: self.interpRequested.emit(row.kind, row.target, t, n))
        menu.addSeparator()
        d = menu.addAction("Delete keyframe")
        d.triggered.connect(lambda: self.keyDeleteRequested.emit(row.kind, row.target, t))
        menu.popup(ev.globalPosition().toPoint())
