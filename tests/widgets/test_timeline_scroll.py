"""Timeline rows that do not fit scroll with a visible scrollbar and never all scroll away
(issue 15: tracks looked deleted after a wheel turn)."""

from __future__ import annotations

from PySide6.QtCore import QPoint, QPointF, Qt
from PySide6.QtGui import QWheelEvent
from PySide6.QtWidgets import QApplication


def _wheel(view, dy):
    pos = QPointF(view.width() / 2, view.height() / 2)
    ev = QWheelEvent(
        pos,
        view.mapToGlobal(pos.toPoint()),
        QPoint(0, 0),
        QPoint(0, dy),
        Qt.NoButton,
        Qt.NoModifier,
        Qt.NoScrollPhase,
        False,
    )
    QApplication.sendEvent(view, ev)


def test_rows_scroll_with_a_bar_and_stay_in_view(qtbot):
    from nurbsface.widgets.timeline import ROW_H, RULER_H, RowData, TimelineView

    view = TimelineView()
    qtbot.addWidget(view)
    view.resize(600, RULER_H + 3 * ROW_H + 5)
    view.show()
    qtbot.waitExposed(view)
    rows = [RowData("au", str(i), f"AU{i}", [(0.5, 0.5, "smooth")], [], None) for i in range(10)]
    view.set_model(rows, 5.0, 25.0)
    assert view.visible_rows() == 3 and view.vbar.isVisible() and view.vbar.maximum() == 7
    for _ in range(30):
        _wheel(view, -120)
    assert view.row_offset == 7, "the last rows must stay visible"
    assert view.vbar.value() == 7
    assert view.row_at(RULER_H + 2 * ROW_H + 3) == 9
    view.vbar.setValue(0)
    assert view.row_offset == 0 and view.row_at(RULER_H + 3) == 0
    # fewer rows than fit: no bar, nothing scrolls
    view.set_model(rows[:2], 5.0, 25.0)
    assert not view.vbar.isVisible() and view.row_offset == 0
    _wheel(view, -120)
    assert view.row_offset == 0
