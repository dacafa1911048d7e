"""An in-window message strip for errors and notices (never a modal dialog: the editor stays usable)."""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QFrame, QHBoxLayout, QLabel, QToolButton

_STYLES = {
    "error": "QFrame#MessageBar { background: #5a1f22; border: 1px solid #a33; border-radius: 4px; }"
    "QLabel { color: #ffd9d9; }",
    "info": "QFrame#MessageBar { background: #1f3a5a; border: 1px solid #3a6ea5; border-radius: 4px; }"
    "QLabel { color: #dde9ff; }",
}


class MessageBar(QFrame):
    """Shows one message (``show_message(text, kind)``); hidden until then; the x button hides it."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setObjectName("MessageBar")
        lay = QHBoxLayout(self)
        lay.setContentsMargins(10, 4, 4, 4)
        self.label = QLabel(self)
        self.label.setWordWrap(True)
        self.label.setTextInteractionFlags(Qt.TextSelectableByMouse)
        lay.addWidget(self.label, 1)
        close = QToolButton(self)
        close.setText("\u2715")
        close.setAutoRaise(True)
        close.clicked.connect(self.hide)
        lay.addWidget(close)
        self.kind = ""
        self.hide()

    def show_message(self, text: str, kind: str = "error") -> None:
        self.kind = kind
        self.setStyleSheet(_STYLES.get(kind, _STYLES["info"]))
        self.label.setText(text)
        self.show()

    @property
    def text(self) -> str:
        return self.label.text() if self.isVisible() else ""
