"""The timeline: a ruler with the playhead, one row per track (AUs, muscles, the lip track),
keyframes as diamonds, AU onset/apex/offset events as bars; scrub, zoom and scroll.

The widget paints a read-only snapshot (:meth:`TimelineView.set_model`) and reports intentions:

- ``scrubbed(t)``: the user clicked/dragged on the ruler (or empty track space);
- ``keySelected(kind, target, t)``; ``keyDragged(kind, target, t0, new_t, new_value)`` per mouse
  move (the controller merges one drag into one undo step) and ``dragFinished()``;
- ``keyDeleteRequested(kind, target, t)`` (Delete key); ``interpRequested(kind, target, t, interp)``
  (context menu); ``addKeyRequested()``;
- AU events: ``eventDragged(id, start)`` (the whole bar moved), ``eventEdited(id, changes)``
  (``changes`` a dict of :class:`~nurbsface.core.timeline.AUEvent` fields with their new absolute
  values: a handle or the intensity dragged, or the event dialog), ``eventDeleteRequested(id)``;
  one drag is closed by ``dragFinished()`` (the controller merges it into one undo step);
- ``statusMessage(text)``: the values of the event being dragged, for the status bar.

Mouse: click the ruler to move the playhead; drag a key horizontally (time) and, with Shift,
vertically (value: the key's height in its row is the value); wheel scrolls, Ctrl+wheel zooms.
An AU event bar (onset ramp, apex plateau at its intensity, offset ramp) is selected by a click;
its four corners (start, apex_start, apex_end, end) drag separately, clamped to
start <= apex_start <= apex_end <= end and snapped to frames; the plateau's top edge (or the bar
with Shift) drags the intensity; the bar's body drags the whole event; a double-click opens a
dialog with the five numbers. Keyboard focus is kept by the main window's shortcuts (space, arrows).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QColor, QFont, QPainter, QPen, QPolygonF
from PySide6.QtWidgets import (
    QDialog,
    QDialogButtonBox,
    QDoubleSpinBox,
    QFormLayout,
    QLabel,
    QMenu,
    QScrollBar,
    QSizePolicy,
    QToolTip,
    QWidget,
)

RULER_H = 24
ROW_H = 26
LABEL_W = 190
PAD = 10  # px between the labels and time 0
KEY_R = 6
HANDLE_R = 5  # px: pick radius / drawn half-size of an event's time handles
EDGE_TOL = 3  # px: pick tolerance of the plateau's top edge (intensity)
EVENT_TIMES = ("start", "apex_start", "apex_end", "end")
INTERP_COLORS = {
    "constant": QColor(230, 120, 80),
    "linear": QColor(240, 200, 80),
    "smooth": QColor(120, 200, 250),
}


@dataclass
class RowData:
    kind: str  # "au" | "muscle" | "lip"
    target: str
    label: str
    keys: list[tuple[float, float, str]] = field(default_factory=list)  # (t, value, interp)
    events: list[tuple] = field(
        default_factory=list
    )  # (start, apex_start, apex_end, end, intensity, id)
    curve: list[tuple[float, float]] | None = None  # (t, value) samples, drawn as a line


class TimelineView(QWidget):
    scrubbed = Signal(float)
    keySelected = Signal(str, str, float)
    keyDragged = Signal(str, str, float, float, float)
    dragFinished = Signal()
    keyDeleteRequested = Signal(str, str, float)
    interpRequested = Signal(str, str, float, str)
    eventDragged = Signal(int, float)  # event id, new start (s)
    eventEdited = Signal(int, object)  # event id, {field: new value} (AUEvent fields)
    eventDeleteRequested = Signal(int)  # event id
    statusMessage = Signal(str)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setMinimumHeight(RULER_H + 3 * ROW_H)
        self.setSizePolicy(QSizePolicy.Expanding, QSizePolicy.Expanding)
        self.setFocusPolicy(Qt.ClickFocus)
        self.setMouseTracking(True)  # cursor shapes over event handles
        self.rows: list[RowData] = []
        self.duration = 5.0
        self.fps = 25.0
        self.time = 0.0
        self.t0 = 0.0  # left edge of the view (s)
        self.px_per_s = 120.0  # zoom
        self.row_offset = 0  # first visible row (vertical scroll)
        self.selected: tuple[str, str, float] | None = None
        self.selected_event: int | None = (
            None  # id (index in timeline.events) of the selected event
        )
        self.event_dialog: EventDialog | None = None
        self._drag: dict | None = None
        self._scrubbing = False
        self.auto_fit = True  # fit the time axis to the widget until the user zooms/scrolls
        # rows that do not fit scroll with the wheel or this bar (never out of sight entirely)
        self.vbar = QScrollBar(Qt.Vertical, self)
        self.vbar.setToolTip("More tracks: scroll (wheel)")
        self.vbar.valueChanged.connect(self._on_vbar)
        self.vbar.hide()

    def resizeEvent(self, ev) -> None:  # noqa: N802
        super().resizeEvent(ev)
        if self.auto_fit:
            self.fit()
        self._sync_bar()

    def visible_rows(self) -> int:
        return max(1, int((self.height() - RULER_H) // ROW_H))

    def max_row_offset(self) -> int:
        return max(0, len(self.rows) - self.visible_rows())

    def _sync_bar(self) -> None:
        self.row_offset = max(0, min(self.row_offset, self.max_row_offset()))
        m = self.max_row_offset()
        bw = self.vbar.sizeHint().width()
        self.vbar.setGeometry(self.width() - bw, RULER_H, bw, max(0, self.height() - RULER_H))
        self.vbar.blockSignals(True)
        self.vbar.setRange(0, m)
        self.vbar.setPageStep(self.visible_rows())
        self.vbar.setValue(self.row_offset)
        self.vbar.blockSignals(False)
        self.vbar.setVisible(m > 0)

    def _on_vbar(self, v: int) -> None:
        self.row_offset = int(v)
        self.update()

    # ------------------------------------------------------------------ model
    def set_model(self, rows: list[RowData], duration: float, fps: float) -> None:
        self.rows = rows
        self.duration, self.fps = float(duration), float(fps)
        if self.selected and not any(
            r.kind == self.selected[0]
            and r.target == self.selected[1]
            and any(abs(k[0] - self.selected[2]) < 1e-9 for k in r.keys)
            for r in self.rows
        ):
            self.selected = None
        if self.selected_event is not None and self.find_event(self.selected_event) is None:
            self.selected_event = None
        self._sync_bar()
        self.update()

    def set_time(self, t: float) -> None:
        self.time = float(t)
        x = self.t_to_x(t)
        if not self.auto_fit and (
            x < LABEL_W or x > self.width() - 10
        ):  # keep the playhead in view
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

    def find_event(self, eid: int) -> tuple[int, tuple] | None:
        """(row, event tuple) of the event with id ``eid``, or None."""
        for i, row in enumerate(self.rows):
            for ev in row.events:
                if len(ev) > 5 and ev[5] == eid:
                    return i, ev
        return None

    def event_points(self, i: int, ev) -> dict[str, QPointF]:
        """Widget coordinates (px) of the handles of event tuple ``ev`` in row ``i``: the four
        corners ``start``/``apex_start``/``apex_end``/``end`` and ``intensity`` (the middle of
        the plateau's top edge)."""
        r = self.row_rect(i)
        base = r.bottom() - 3
        top = r.bottom() - 4 - max(0.0, min(1.0, ev[4])) * (ROW_H - 8)
        xs = [self.t_to_x(v) for v in ev[:4]]
        return {
            "start": QPointF(xs[0], base),
            "apex_start": QPointF(xs[1], top),
            "apex_end": QPointF(xs[2], top),
            "end": QPointF(xs[3], base),
            "intensity": QPointF(0.5 * (xs[1] + xs[2]), top),
        }

    def event_hit(self, pos) -> tuple[int, tuple, str] | None:
        """(row, event tuple, part) under ``pos``; part is a time handle (``start``,
        ``apex_start``, ``apex_end``, ``end``), ``intensity`` (the plateau's top edge) or
        ``move`` (the bar's body). The selected event's handles win over other events."""
        i = self.row_at(pos.y())
        if i is None:
            return None
        evs = sorted(
            (ev for ev in self.rows[i].events if len(ev) > 5),
            key=lambda ev: ev[5] != self.selected_event,
        )
        for ev in evs:
            pts = self.event_points(i, ev)
            d = {
                k: ((pts[k].x() - pos.x()) ** 2 + (pts[k].y() - pos.y()) ** 2) ** 0.5
                for k in EVENT_TIMES
            }
            best = min(d.values())
            if best <= HANDLE_R + 1:
                near = [k for k in EVENT_TIMES if d[k] <= best + 0.5]
                if len(near) > 1:  # coincident handles: the one on the side of the pointer
                    near = near[:1] if pos.x() < pts[near[0]].x() else near[-1:]
                return i, ev, near[0]
            top = pts["apex_start"].y()
            if (
                abs(pos.y() - top) <= EDGE_TOL
                and pts["apex_start"].x() < pos.x() < pts["apex_end"].x()
            ):
                return i, ev, "intensity"
        t = self.x_to_t(pos.x())
        for ev in evs:
            if ev[0] <= t <= ev[3]:
                return i, ev, "move"
        return None

    def event_at(self, pos):
        """(row, event tuple) of the event bar under ``pos``, or None."""
        hit = self.event_hit(pos)
        return None if hit is None else hit[:2]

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
            p.drawText(
                QRectF(6, r.top(), LABEL_W - 10, ROW_H), Qt.AlignVCenter | Qt.AlignLeft, label
            )
            p.save()
            p.setClipRect(QRectF(LABEL_W, r.top(), w - LABEL_W, ROW_H))
            p.fillRect(QRectF(LABEL_W - 1, r.top(), 1, ROW_H), QColor(70, 72, 80))
            for ev in row.events:
                pts = self.event_points(i, ev)
                poly = QPolygonF([pts[k] for k in EVENT_TIMES])
                sel = len(ev) > 5 and ev[5] == self.selected_event
                p.setPen(
                    QPen(QColor(235, 255, 235) if sel else QColor(150, 220, 150), 2 if sel else 1)
                )
                p.setBrush(QColor(110, 200, 110, 170) if sel else QColor(90, 170, 90, 120))
                p.drawPolygon(poly)
                if sel:
                    self._paint_handles(p, pts, row, ev, r)
            if row.curve:  # the evaluated curve (interpolation visible), or the lip track
                color = QColor(200, 160, 255) if row.kind == "lip" else QColor(135, 140, 158)
                p.setPen(QPen(color, 1.5))
                pts = [self.key_pos(i, t, v) for t, v in row.curve]
                p.drawPolyline(QPolygonF(pts))
            for t, v, interp in row.keys:
                c = self.key_pos(i, t, v)
                sel = self.selected == (row.kind, row.target, t)
                diamond = QPolygonF(
                    [
                        QPointF(c.x(), c.y() - KEY_R),
                        QPointF(c.x() + KEY_R, c.y()),
                        QPointF(c.x(), c.y() + KEY_R),
                        QPointF(c.x() - KEY_R, c.y()),
                    ]
                )
                p.setPen(
                    QPen(QColor(255, 255, 255) if sel else QColor(20, 20, 20), 2 if sel else 1)
                )
                p.setBrush(INTERP_COLORS.get(interp, QColor(200, 200, 200)))
                p.drawPolygon(diamond)
            p.restore()
        if not self.rows:
            p.setPen(QColor(150, 150, 160))
            p.drawText(
                QRectF(LABEL_W, RULER_H, w - LABEL_W, h - RULER_H),
                Qt.AlignCenter,
                "No tracks yet: set a slider and press K (or the \u25c6 button) to keyframe it",
            )
        # ruler
        p.fillRect(0, 0, w, RULER_H, QColor(28, 30, 35))
        p.fillRect(
            QRectF(
                self.t_to_x(self.duration), RULER_H, max(0.0, w - self.t_to_x(self.duration)), h
            ),
            QColor(0, 0, 0, 70),
        )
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
        p.drawText(
            QRectF(6, 0, LABEL_W - 10, RULER_H),
            Qt.AlignVCenter | Qt.AlignLeft,
            f"{self.time:6.2f} s  · f{frame}",
        )
        # playhead
        x = self.t_to_x(self.time)
        if x >= LABEL_W:
            p.setPen(QPen(QColor(255, 80, 70), 2))
            p.drawLine(QPointF(x, 0), QPointF(x, h))

    def _paint_handles(self, p: QPainter, pts: dict, row: RowData, ev, r: QRectF) -> None:
        """The selected event's handles (squares at the corners, a bar on the top edge) and its
        values beside it; the part being dragged is drawn bright."""
        part = self._drag.get("part") if self._drag and self._drag.get("id") == ev[5] else None
        x1, x2 = pts["apex_start"].x(), pts["apex_end"].x()
        p.setPen(QPen(QColor(255, 230, 120) if part == "intensity" else QColor(230, 240, 230), 3))
        p.drawLine(QPointF(x1, pts["intensity"].y()), QPointF(x2, pts["intensity"].y()))
        for k in EVENT_TIMES:
            c = pts[k]
            p.setPen(QPen(QColor(20, 20, 20), 1))
            p.setBrush(QColor(255, 230, 120) if k == part else QColor(240, 245, 240))
            p.drawRect(
                QRectF(
                    c.x() - HANDLE_R + 1, c.y() - HANDLE_R + 1, 2 * HANDLE_R - 2, 2 * HANDLE_R - 2
                )
            )
        p.setPen(QColor(235, 235, 200))
        text = self.event_text(row.target, ev)
        x = pts["end"].x() + HANDLE_R + 4
        if x + p.fontMetrics().horizontalAdvance(text) > self.width() - 4:  # no room right: left
            x = pts["start"].x() - HANDLE_R - 4 - p.fontMetrics().horizontalAdvance(text)
        p.drawText(QRectF(x, r.top(), self.width(), ROW_H), Qt.AlignVCenter | Qt.AlignLeft, text)

    @staticmethod
    def event_text(au: str, ev) -> str:
        s, a0, a1, e, inten = ev[:5]
        return (
            f"AU{au}  start {s:.2f}  apex {a0:.2f}\u2013{a1:.2f}  end {e:.2f} s  "
            f"intensity {inten:.2f}"
        )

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
            self.selected_event = None
            self._drag = {"row": i, "t": t, "v": v, "x0": pos.x(), "y0": pos.y(), "moved": False}
            self.keySelected.emit(row.kind, row.target, t)
            self.update()
            return
        bar_hit = self.event_hit(pos)
        if bar_hit is not None:
            _i, bar, part = bar_hit
            if ev.modifiers() & Qt.ShiftModifier:
                part = "intensity"
            self.selected = None
            self.selected_event = bar[5]
            self._drag = {
                "id": bar[5],
                "part": part,
                "orig": tuple(bar[:5]),
                "au": self.rows[_i].target,
                "x0": pos.x(),
                "y0": pos.y(),
                "moved": False,
            }
            self._set_cursor(part)
            self.update()
            return
        self.selected = None
        self.selected_event = None
        self._scrubbing = True
        self.scrubbed.emit(max(0.0, self.x_to_t(pos.x())))

    def mouseMoveEvent(self, ev) -> None:  # noqa: N802
        pos = ev.position()
        if self._scrubbing:
            self.scrubbed.emit(max(0.0, self.x_to_t(pos.x())))
            return
        d = self._drag
        if d is None:
            if not ev.buttons():
                hit = self.event_hit(pos) if pos.x() >= LABEL_W else None
                self._set_cursor(None if hit is None else hit[2])
            return
        if "id" in d:
            self._drag_event(d, pos, ev.globalPosition().toPoint())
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
        was_event = self._drag is not None and "id" in self._drag
        self._drag = None
        self._scrubbing = False
        if was_event:
            QToolTip.hideText()
            self.update()

    # -- AU events
    def _set_cursor(self, part: str | None) -> None:
        if part in EVENT_TIMES:
            self.setCursor(Qt.SizeHorCursor)
        elif part == "intensity":
            self.setCursor(Qt.SizeVerCursor)
        elif part == "move":
            self.setCursor(Qt.OpenHandCursor)
        else:
            self.unsetCursor()

    def event_drag_values(
        self, d: dict, dx: float, dy: float
    ) -> tuple[float, float, float, float, float]:
        """New (start, apex_start, apex_end, end, intensity) for a drag of ``d["part"]`` by
        (``dx``, ``dy``) px from the press: times snapped to frames and clamped so that
        0 <= start <= apex_start <= apex_end <= end (the other handles stay), intensity in [0, 1]
        (the plateau's height in its row, 0.01 steps)."""
        s, a0, a1, e, inten = d["orig"]
        part = d["part"]
        snap = (lambda t: round(t * self.fps) / self.fps) if self.fps > 0 else (lambda t: t)
        dt = dx / self.px_per_s
        if part == "intensity":
            if dy:
                inten = round(max(0.0, min(1.0, inten - dy / (ROW_H - 8))), 2)
        elif part == "move":
            n = snap(max(0.0, min(max(self.duration, e) - (e - s), s + dt)))
            s, a0, a1, e = n, a0 + n - s, a1 + n - s, e + n - s
        elif part == "start":
            s = max(0.0, min(a0, snap(s + dt)))
        elif part == "apex_start":
            a0 = max(s, min(a1, snap(a0 + dt)))
        elif part == "apex_end":
            a1 = max(a0, min(e, snap(a1 + dt)))
        elif part == "end":
            e = max(a1, min(max(self.duration, e), snap(e + dt)))
        return s, a0, a1, e, inten

    def _drag_event(self, d: dict, pos, global_pos) -> None:
        new = self.event_drag_values(d, pos.x() - d["x0"], pos.y() - d["y0"])
        if new == d.get("cur", d["orig"]):
            return
        d["cur"] = new
        d["moved"] = True
        if d["part"] == "move":
            self.eventDragged.emit(d["id"], new[0])
        else:
            names = ("intensity",) if d["part"] == "intensity" else (d["part"],)
            self.eventEdited.emit(
                d["id"], {k: new[(*EVENT_TIMES, "intensity").index(k)] for k in names}
            )
        text = self.event_text(d["au"], new)
        self.statusMessage.emit(text)
        QToolTip.showText(global_pos, text, self)
        self.update()

    def mouseDoubleClickEvent(self, ev) -> None:  # noqa: N802
        hit = self.event_hit(ev.position()) if ev.button() == Qt.LeftButton else None
        if hit is None:
            return
        self._drag = None
        self.open_event_dialog(hit[1][5])

    def open_event_dialog(self, eid: int) -> EventDialog | None:
        """The five numbers of event ``eid`` in a dialog (window-modal, not blocking); OK emits
        ``eventEdited`` with all five and ``dragFinished``."""
        found = self.find_event(eid)
        if found is None:
            return None
        i, bar = found
        self.selected_event = eid
        self.update()
        dlg = EventDialog(self.rows[i].target, bar[:5], max(self.duration, bar[3]), self.fps, self)

        def accepted():
            vals = dlg.values()
            if vals != tuple(bar[:5]):
                self.eventEdited.emit(eid, dict(zip((*EVENT_TIMES, "intensity"), vals)))
                self.dragFinished.emit()

        dlg.accepted.connect(accepted)
        dlg.finished.connect(dlg.deleteLater)
        self.event_dialog = dlg
        dlg.open()
        return dlg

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
            self.row_offset = max(
                0, min(self.max_row_offset(), self.row_offset - (1 if dy > 0 else -1))
            )
            self._sync_bar()
        self.update()

    def keyPressEvent(self, ev) -> None:  # noqa: N802
        if ev.key() in (Qt.Key_Delete, Qt.Key_Backspace) and self.selected_event is not None:
            self.eventDeleteRequested.emit(self.selected_event)
            self.selected_event = None
            return
        if (
            ev.key() in (Qt.Key_Delete, Qt.Key_Backspace)
            and self.selected
            and self.selected[0] != "lip"
        ):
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
                a.triggered.connect(
                    lambda: (
                        setattr(self, "selected_event", None),
                        self.eventDeleteRequested.emit(e[1][5]),
                    )
                )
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
            a.triggered.connect(
                lambda _=False, n=name: self.interpRequested.emit(row.kind, row.target, t, n)
            )
        menu.addSeparator()
        d = menu.addAction("Delete keyframe")
        d.triggered.connect(lambda: self.keyDeleteRequested.emit(row.kind, row.target, t))
        menu.popup(ev.globalPosition().toPoint())


class EventDialog(QDialog):
    """The five numbers of an AU event: start, apex start, apex end, end (s) and intensity.

    Each time box is bounded by its neighbours (start <= apex_start <= apex_end <= end), so the
    dialog cannot produce an invalid event; steps are one frame. :meth:`values` gives the tuple.
    """

    def __init__(self, au: str, values, t_max: float, fps: float, parent=None):
        super().__init__(parent)
        self.setWindowTitle(f"AU{au} event")
        self.t_max = max(float(t_max), float(values[3]))
        form = QFormLayout(self)
        form.addRow(
            QLabel(f"<b>AU{au}</b>: onset start\u2192apex start, apex, offset apex end\u2192end")
        )
        self.boxes: list[QDoubleSpinBox] = []
        labels = ("Start", "Apex start", "Apex end", "End", "Intensity")
        for k, (label, v) in enumerate(zip(labels, values)):
            box = QDoubleSpinBox()
            if k < 4:
                box.setDecimals(3)
                box.setSuffix(" s")
                box.setSingleStep(1.0 / fps if fps > 0 else 0.04)
                box.setRange(0.0, self.t_max)
            else:
                box.setDecimals(2)
                box.setSingleStep(0.05)
                box.setRange(0.0, 1.0)
            box.setValue(float(v))
            self.boxes.append(box)
            form.addRow(label, box)
        for k in range(4):
            self.boxes[k].valueChanged.connect(self._bound)
        self._bound()
        buttons = QDialogButtonBox(QDialogButtonBox.Ok | QDialogButtonBox.Cancel)
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        form.addRow(buttons)

    def _bound(self, *_args) -> None:
        """Each time box between its neighbours' current values (keeps the ordering)."""
        b = self.boxes
        for k in range(4):
            b[k].blockSignals(True)
            b[k].setRange(
                b[k - 1].value() if k > 0 else 0.0, b[k + 1].value() if k < 3 else self.t_max
            )
            b[k].blockSignals(False)

    def values(self) -> tuple[float, float, float, float, float]:
        return tuple(float(b.value()) for b in self.boxes)
