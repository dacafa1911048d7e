"""Small layout helpers that keep a dock usable on a laptop screen (issue 15 item 5).

- :class:`VScrollArea`: the one scroll area of a dock. It scrolls vertically only, its content is
  as wide as the dock (``setWidgetResizable``), and its minimum width follows what the content
  needs, so the dock can never be made narrower than its fields (they were cut at the right edge).
- :class:`ElideLabel`: one line of text that shrinks with "…" instead of widening its parent
  (a long muscle name in a group box title made the parameter form wider than the dock).
"""

from __future__ import annotations

from PySide6.QtCore import QEvent, QSize, Qt
from PySide6.QtGui import QPainter
from PySide6.QtWidgets import QFrame, QScrollArea, QSizePolicy, QWidget


class VScrollArea(QScrollArea):
    """Vertical-only scroll area whose content follows its width."""

    def __init__(self, widget: QWidget | None = None, parent=None):
        super().__init__(parent)
        self.setWidgetResizable(True)
        self.setFrameShape(QFrame.NoFrame)
        self.setHorizontalScrollBarPolicy(Qt.ScrollBarAlwaysOff)
        self.setVerticalScrollBarPolicy(Qt.ScrollBarAsNeeded)
        self.setSizePolicy(QSizePolicy.Preferred, QSizePolicy.Expanding)
        if widget is not None:
            self.setWidget(widget)

    def setWidget(self, widget: QWidget) -> None:  # noqa: N802 - Qt API
        super().setWidget(widget)
        widget.installEventFilter(self)
        self.updateGeometry()

    def eventFilter(self, obj, ev):  # noqa: N802 - Qt API
        # the content's layout changed (a new parameter form, a box shown): a new minimum width
        if obj is self.widget() and ev.type() in (QEvent.LayoutRequest, QEvent.Show, QEvent.Hide):
            self.updateGeometry()
        return super().eventFilter(obj, ev)

    def _content_width(self) -> int:
        w = self.widget()
        if w is None:
            return 0
        m = self.contentsMargins()
        return (
            max(w.minimumSizeHint().width(), w.minimumWidth())
            + self.verticalScrollBar().sizeHint().width()
            + m.left()
            + m.right()
        )

    def minimumSizeHint(self) -> QSize:  # noqa: N802 - Qt API
        return QSize(self._content_width(), 80)

    def sizeHint(self) -> QSize:  # noqa: N802 - Qt API
        w = self.widget()
        h = w.sizeHint().height() if w is not None else 200
        return QSize(self._content_width(), min(h, 600))


class ElideLabel(QWidget):
    """A one-line label elided at ``mode`` when narrow; the full text is its tooltip."""

    def __init__(self, text: str = "", mode=Qt.ElideMiddle, parent=None):
        super().__init__(parent)
        self._text = ""
        self.mode = mode
        self.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Fixed)
        self.setText(text)

    def text(self) -> str:
        return self._text

    def setText(self, text: str) -> None:  # noqa: N802 - Qt API style
        self._text = text or ""
        self.setToolTip(self._text)
        self.updateGeometry()
        self.update()

    def elided(self) -> str:
        """The text as shown at the current width."""
        return self.fontMetrics().elidedText(self._text, self.mode, max(self.width(), 0))

    def sizeHint(self) -> QSize:  # noqa: N802 - Qt API
        fm = self.fontMetrics()
        return QSize(fm.horizontalAdvance(self._text) + 2, fm.height() + 2)

    def minimumSizeHint(self) -> QSize:  # noqa: N802 - Qt API
        fm = self.fontMetrics()
        return QSize(fm.horizontalAdvance("…") * 4, fm.height() + 2)

    def paintEvent(self, _ev) -> None:  # noqa: N802 - Qt API
        p = QPainter(self)
        try:
            p.setPen(self.palette().windowText().color())
            p.drawText(self.rect(), Qt.AlignVCenter | Qt.AlignLeft, self.elided())
        finally:
            p.end()
