"""Sliders for FACS action units and muscles, and buttons for the basic expressions.

The panel holds no model: it shows values it is given (:meth:`AUPanel.set_values`, which does not
emit) and reports what the user does:

- ``valueEdited(kind, target, value)`` while a slider moves (kind ``"au"`` or ``"muscle"``);
- ``dragStarted()`` when a slider is pressed; ``editFinished()`` when it is released (ends one
  undo step);
- ``keyRequested(kind, target)`` from a row's key button (keyframe at the playhead);
- ``expressionClicked(name)``; ``resetClicked()``; ``keyAllClicked()``.
"""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QScrollArea,
    QSlider,
    QToolButton,
    QVBoxLayout,
    QWidget,
)

STEPS = 1000  # slider resolution


class SliderRow(QWidget):
    """label | slider | value | key button."""

    def __init__(
        self,
        panel: AUPanel,
        kind: str,
        target: str,
        label: str,
        tip: str = "",
        lo: float = 0.0,
        hi: float = 1.0,
    ):
        super().__init__()
        self.panel, self.kind, self.target = panel, kind, target
        self.lo, self.hi = lo, hi
        lay = QHBoxLayout(self)
        lay.setContentsMargins(2, 0, 2, 0)
        lay.setSpacing(6)
        self.label = QLabel(label)
        self.label.setMinimumWidth(118)
        self.label.setToolTip(tip or target)
        lay.addWidget(self.label)
        self.slider = QSlider(Qt.Horizontal)
        self.slider.setRange(0, STEPS)
        self.slider.setToolTip(tip or target)
        lay.addWidget(self.slider, 1)
        self.value_label = QLabel("0.00")
        self.value_label.setMinimumWidth(34)
        self.value_label.setAlignment(Qt.AlignRight | Qt.AlignVCenter)
        lay.addWidget(self.value_label)
        self.key = QToolButton()
        self.key.setText("\u25c6")
        self.key.setToolTip("Keyframe this value at the playhead")
        self.key.setAutoRaise(True)
        lay.addWidget(self.key)
        self.slider.valueChanged.connect(self._moved)
        self.slider.sliderReleased.connect(panel.editFinished)
        self.slider.sliderPressed.connect(panel.dragStarted)
        self.key.clicked.connect(lambda: panel.keyRequested.emit(self.kind, self.target))

    def value(self) -> float:
        return self.lo + (self.hi - self.lo) * self.slider.value() / STEPS

    def set_value(self, v: float) -> None:
        pos = round((float(v) - self.lo) / (self.hi - self.lo) * STEPS)
        self.slider.blockSignals(True)
        self.slider.setValue(max(0, min(STEPS, pos)))
        self.slider.blockSignals(False)
        self.value_label.setText(f"{float(v):.2f}")

    def set_keyed(self, keyed: bool) -> None:
        self.key.setStyleSheet("color: #f0b030;" if keyed else "")

    def _moved(self, _pos: int) -> None:
        v = self.value()
        self.value_label.setText(f"{v:.2f}")
        self.panel.valueEdited.emit(self.kind, self.target, v)
        if not self.slider.isSliderDown():  # keyboard/page steps: each is its own undo step
            self.panel.editFinished.emit()


class AUPanel(QWidget):
    valueEdited = Signal(str, str, float)
    editFinished = Signal()
    dragStarted = Signal()
    keyRequested = Signal(str, str)
    expressionClicked = Signal(str)
    resetClicked = Signal()
    keyAllClicked = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        self.expr_box = QGroupBox("Expressions")
        self.expr_grid = QGridLayout(self.expr_box)
        self.expr_grid.setSpacing(4)
        lay.addWidget(self.expr_box)
        tools = QHBoxLayout()
        self.filter = QLineEdit()
        self.filter.setPlaceholderText("Filter sliders…")
        self.filter.textChanged.connect(self._apply_filter)
        tools.addWidget(self.filter, 1)
        self.btn_key_all = QPushButton("Key pose")
        self.btn_key_all.setToolTip("Keyframe every non-zero AU slider at the playhead")
        self.btn_key_all.clicked.connect(self.keyAllClicked)
        tools.addWidget(self.btn_key_all)
        self.btn_reset = QPushButton("Neutral")
        self.btn_reset.setToolTip("Back to the timeline's values (drop the slider pose)")
        self.btn_reset.clicked.connect(self.resetClicked)
        tools.addWidget(self.btn_reset)
        lay.addLayout(tools)
        self.hint = QLabel("")
        self.hint.setWordWrap(True)
        self.hint.setStyleSheet("color: #e0a040;")
        self.hint.hide()
        lay.addWidget(self.hint)
        self.scroll = QScrollArea()
        self.scroll.setWidgetResizable(True)
        self.inner = QWidget()
        self.inner_lay = QVBoxLayout(self.inner)
        self.inner_lay.setContentsMargins(0, 0, 0, 0)
        self.inner_lay.setSpacing(1)
        self.scroll.setWidget(self.inner)
        lay.addWidget(self.scroll, 1)
        self.rows: dict[tuple[str, str], SliderRow] = {}
        self.expression_buttons: dict[str, QPushButton] = {}
        self._headers: list[QLabel] = []

    def set_expressions(self, names: list[str]) -> None:
        while self.expr_grid.count():
            w = self.expr_grid.takeAt(0).widget()
            if w is not None:
                w.deleteLater()
        self.expression_buttons = {}
        for i, name in enumerate(names):
            b = QPushButton(name.replace("_", " ").capitalize())
            b.clicked.connect(lambda _=False, n=name: self.expressionClicked.emit(n))
            self.expr_grid.addWidget(b, i // 3, i % 3)
            self.expression_buttons[name] = b
        self.expr_box.setVisible(bool(names))

    def set_targets(
        self,
        aus: list[tuple[str, str, str]],
        muscles: list[tuple[str, str]],
        muscle_range: tuple[float, float] = (0.0, 1.0),
    ) -> None:
        """``aus``: (id, label, description); ``muscles``: (name, label). Rebuilds the rows."""
        # hide, never setParent(None): an unparented row is a top-level window, and rows that
        # outlived their deleteLater showed as stray windows over the editor after Import Mesh
        for r in self.rows.values():
            r.hide()
            r.deleteLater()
        for h in self._headers:
            h.hide()
            h.deleteLater()
        self.rows, self._headers = {}, []
        while self.inner_lay.count():
            self.inner_lay.takeAt(0)

        def header(text):
            h = QLabel(f"<b>{text}</b>")
            h.setContentsMargins(2, 8, 2, 2)
            self._headers.append(h)
            self.inner_lay.addWidget(h)

        if aus:
            header("Action units")
        for au, label, desc in aus:
            row = SliderRow(self, "au", au, label, desc)
            self.rows[("au", au)] = row
            self.inner_lay.addWidget(row)
        if muscles:
            header("Muscles")
        for name, label in muscles:
            row = SliderRow(self, "muscle", name, label, name, *muscle_range)
            self.rows[("muscle", name)] = row
            self.inner_lay.addWidget(row)
        self.inner_lay.addStretch(1)
        self._align_labels()
        self._apply_filter(self.filter.text())

    LABEL_MAX_PX = 150

    def _align_labels(self) -> None:
        """One label width per panel, so every slider track starts in the same column; long
        muscle names are elided (the tooltip has the whole name)."""
        if not self.rows:
            return
        fm = next(iter(self.rows.values())).label.fontMetrics()
        full = {k: r.label.text() for k, r in self.rows.items()}
        w = min(max(fm.horizontalAdvance(t) for t in full.values()) + 6, self.LABEL_MAX_PX)
        for k, r in self.rows.items():
            r.label.setFixedWidth(w)
            if fm.horizontalAdvance(full[k]) + 6 > w:
                r.label.setText(fm.elidedText(full[k], Qt.ElideMiddle, w - 6))
                r.label.setToolTip(
                    f"{full[k]}: {r.label.toolTip()}" if r.label.toolTip() != full[k] else full[k]
                )
            r.full_label = full[k]

    def set_hint(self, text: str) -> None:
        """A note above the sliders ("" hides it), e.g. that AU sliders need muscles."""
        self.hint.setText(text)
        self.hint.setVisible(bool(text))

    def set_values(self, values: dict[tuple[str, str], float], keyed: set | None = None) -> None:
        """Show values (no signals). Rows not in ``values`` show 0."""
        for key, row in self.rows.items():
            if row.slider.isSliderDown():
                continue  # do not fight the user's drag
            row.set_value(values.get(key, 0.0))
            if keyed is not None:
                row.set_keyed(key in keyed)

    def _apply_filter(self, text: str) -> None:
        t = text.strip().lower()
        for (_kind, target), row in self.rows.items():
            row.setVisible(
                not t
                or t in target.lower()
                or t in getattr(row, "full_label", row.label.text()).lower()
                or t in row.label.toolTip().lower()
            )
