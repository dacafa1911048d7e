"""The muscle list (select, rename, duplicate, mirror, delete, add) and the parameter editor.

Like every widget here it holds no model: :meth:`MusclePanel.set_muscles` and
:meth:`MusclePanel.show_params` fill it, and its signals ask the controller for edits.
"""

from __future__ import annotations

from PySide6.QtCore import QEvent, Qt, QTimer, Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QSpinBox,
    QVBoxLayout,
    QWidget,
)

from .fit import ElideLabel

PARAM_LABELS = {
    "degree": "Degree",
    "reference": "Reference point (A)",
    "current": "Current point",
    "K": "Contraction K",
    "zone_angle": "Zone angle Ω (°)",
    "rs": "Fall start Rs (model units)",
    "rf": "Fall finish Rf (model units)",
    "gain": "Weight gain",
    "samples": "Curve samples",
    "zone_axis": "Zone axis",
    "lip": "Lip side",
    "ra": "Radius Ra (model units)",
    "rb": "Radius Rb (model units)",
    "max_angle": "Max angle (°)",
}
#: spin-box steps for float parameters
STEPS = {"K": 0.05, "zone_angle": 1.0, "gain": 0.1}


def parse_fat(text: str) -> list[dict]:
    """'1:0.5, 2:0.3' -> [{'index': 1, 'coupling': 0.5}, ...] (ValueError on bad text)."""
    out = []
    for part in text.replace(";", ",").split(","):
        part = part.strip()
        if not part:
            continue
        i, _, c = part.partition(":")
        out.append({"index": int(i), "coupling": float(c) if c.strip() else 0.5})
    return out


def format_fat(fat) -> str:
    return ", ".join(f"{f['index']}:{f['coupling']:g}" for f in fat or [])


def parse_driven(text: str) -> list[dict]:
    """'0:1, 4:0.8' -> [{'index': 0, 'gain': 1.0}, ...] (a sphincter's driven control points;
    a missing gain is 1; ValueError on bad text)."""
    out = []
    for part in text.replace(";", ",").split(","):
        part = part.strip()
        if not part:
            continue
        i, _, g = part.partition(":")
        out.append({"index": int(i), "gain": float(g) if g.strip() else 1.0})
    return out


def format_driven(driven) -> str:
    return ", ".join(f"{d['index']}:{d['gain']:g}" for d in driven or [])


class _MuscleList(QListWidget):
    """The muscle list: prefers the height of its rows, 3 to 8 (the default 192 px for every
    list pushed the parameter form of the dock's one scroll area out of sight)."""

    def sizeHint(self):  # noqa: N802 - Qt API
        s = super().sizeHint()
        rows = min(max(self.count(), 3), 8)
        row_h = self.sizeHintForRow(0) if self.count() else self.fontMetrics().lineSpacing() + 2
        s.setHeight(rows * max(row_h, 1) + 2 * self.frameWidth() + 4)
        return s

    def resizeEvent(self, ev) -> None:  # noqa: N802 - Qt API
        super().resizeEvent(ev)
        # the highlighted row stays in sight when the dock's layout changes the list's height
        it = self.currentItem()
        if it is not None and it.isSelected():
            self.scrollToItem(it)


class MusclePanel(QWidget):
    selected = Signal(str)  # "" for none
    addRequested = Signal(str)  # "linear" | "sphincter"
    finishAddRequested = Signal(str)  # name of the new muscle ("" = automatic)
    cancelAddRequested = Signal()
    renameRequested = Signal(str, str)
    duplicateRequested = Signal(str)
    mirrorRequested = Signal(str)
    deleteRequested = Signal(str)
    paramEdited = Signal(str, str, object)  # muscle, param, value
    paramEditFinished = Signal()
    fatEdited = Signal(str, object)  # muscle, list of {"index", "coupling"}
    drivenEdited = Signal(str, object)  # sphincter, list of {"index", "gain"}
    highlightToggled = Signal(bool)
    landmarkTargetChosen = Signal(str)  # "" = stop picking landmarks
    placeTemplateRequested = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        self.list = _MuscleList()
        # the dock scrolls as a whole (one scroll area): the list asks for up to 8 rows (an
        # empty one, on an imported head, for 3: the landmark box below it is what matters
        # then) and grows when the dock has room; a long name is shortened in the middle
        # ("levator_lab…nasi_l", side suffix kept) rather than giving it a horizontal scrollbar
        self.list.setMinimumHeight(3 * self.list.fontMetrics().lineSpacing() + 8)
        self.list.setHorizontalScrollBarPolicy(Qt.ScrollBarAlwaysOff)
        self.list.setTextElideMode(Qt.ElideMiddle)
        # the selection, not the current row, says which muscle is selected: Qt makes a row
        # current without selecting it when the list gets the keyboard focus with none
        self.list.itemSelectionChanged.connect(self._on_selection)
        self.list.itemChanged.connect(self._on_item_renamed)
        lay.addWidget(self.list, 2)
        row = QHBoxLayout()
        self.btn_dup = QPushButton("Duplicate")
        self.btn_mirror = QPushButton("Mirror")
        self.btn_mirror.setToolTip("Copy to the other side of the face (across the midline)")
        self.btn_del = QPushButton("Delete")
        for b in (self.btn_dup, self.btn_mirror, self.btn_del):
            row.addWidget(b)
        lay.addLayout(row)
        self.btn_dup.clicked.connect(lambda: self._emit_sel(self.duplicateRequested))
        self.btn_mirror.clicked.connect(lambda: self._emit_sel(self.mirrorRequested))
        self.btn_del.clicked.connect(lambda: self._emit_sel(self.deleteRequested))
        # Delete / Backspace in the list delete the highlighted muscle (the same as the button);
        # plain letters go to the list's type-ahead search, not to the window's one-key shortcuts
        self.list.installEventFilter(self)

        self.add_box = QGroupBox("Add a muscle")
        al = QVBoxLayout(self.add_box)
        r1 = QHBoxLayout()
        self.btn_add_linear = QPushButton("Linear…")
        self.btn_add_sphincter = QPushButton("Sphincter…")
        r1.addWidget(self.btn_add_linear)
        r1.addWidget(self.btn_add_sphincter)
        al.addLayout(r1)
        self.add_hint = QLabel("Pick its points on the skin in order: attachment (bone) first.")
        self.add_hint.setWordWrap(True)
        al.addWidget(self.add_hint)
        r2 = QHBoxLayout()
        self.new_name = QLineEdit()
        self.new_name.setPlaceholderText("name (optional)")
        self.btn_finish = QPushButton("Finish")
        self.btn_cancel = QPushButton("Cancel")
        r2.addWidget(self.new_name, 1)
        r2.addWidget(self.btn_finish)
        r2.addWidget(self.btn_cancel)
        al.addLayout(r2)
        lay.addWidget(self.add_box)
        self.btn_add_linear.clicked.connect(lambda: self.addRequested.emit("linear"))
        self.btn_add_sphincter.clicked.connect(lambda: self.addRequested.emit("sphincter"))
        self.btn_finish.clicked.connect(
            lambda: self.finishAddRequested.emit(self.new_name.text().strip())
        )
        self.btn_cancel.clicked.connect(self.cancelAddRequested)

        self.lm_box = QGroupBox("Landmarks (for an imported mesh)")
        lv = QVBoxLayout(self.lm_box)
        # the landmark box on a row of its own, its buttons on the next: one row of the three
        # cut "Place template" and the landmark's name on a 1366x768 screen
        ll = QHBoxLayout()
        lv.addLayout(ll)
        lb = QHBoxLayout()
        lv.addLayout(lb)
        # where the landmark being picked lies on the built-in head (core.landmark_ref)
        self.lm_ref = QLabel()
        self.lm_ref.setAlignment(Qt.AlignCenter)
        self.lm_ref.hide()
        lv.addWidget(self.lm_ref)
        self.lm_combo = QComboBox()
        self.lm_combo.setSizeAdjustPolicy(QComboBox.AdjustToMinimumContentsLengthWithIcon)
        self.lm_combo.setMinimumContentsLength(14)
        self.lm_combo.setToolTip("Landmark to set with the next pick on the skin")
        self.btn_lm_pick = QPushButton("Pick")
        self.btn_lm_pick.setCheckable(True)
        self.btn_place = QPushButton("Place template")
        self.btn_place.setToolTip(
            "Place the built-in muscle template on this head from its landmarks"
        )
        ll.addWidget(self.lm_combo, 1)
        lb.addWidget(self.btn_lm_pick)
        lb.addWidget(self.btn_place)
        lb.addStretch(1)
        lay.addWidget(self.lm_box)
        self.btn_lm_pick.toggled.connect(
            lambda on: self.landmarkTargetChosen.emit(
                self.lm_combo.currentData() or "" if on else ""
            )
        )
        self.lm_combo.currentIndexChanged.connect(
            lambda _i: (
                self.btn_lm_pick.isChecked()
                and self.landmarkTargetChosen.emit(self.lm_combo.currentData() or "")
            )
        )
        self.btn_place.clicked.connect(self.placeTemplateRequested)

        self.param_box = QGroupBox("Parameters")
        self.form = QFormLayout(self.param_box)
        # the muscle's name on its own elided line (show_params): in the box's title a long
        # name made the form wider than the dock
        self.param_name: ElideLabel | None = None
        self.form.setFieldGrowthPolicy(QFormLayout.AllNonFixedFieldsGrow)
        # a long label ("Fall finish Rf (model units)") goes above its field when the dock is
        # narrow: the form fits the dock's width instead of being cut at its right edge
        self.form.setRowWrapPolicy(QFormLayout.WrapLongRows)
        # the form of a muscle is taller than a laptop screen allows: the whole panel scrolls
        # in its dock (app/mainwindow.py puts it in one VScrollArea; a second scroll area here
        # gave two nested scrollbars)
        lay.addWidget(self.param_box)
        self.highlight = QCheckBox("Highlight the influence region")
        self.highlight.setChecked(True)
        self.highlight.toggled.connect(self.highlightToggled)
        lay.addWidget(self.highlight)
        self.editors: dict[str, QWidget] = {}
        self._current = ""
        self._filling = False
        self.set_adding(None, 0)

    # ------------------------------------------------------------------ list
    def eventFilter(self, obj, ev):  # noqa: N802 - Qt API
        if obj is self.list and self.list.state() != QListWidget.EditingState:
            t = ev.type()
            if (
                t == QEvent.ShortcutOverride
                and ev.text()
                and ev.text().isprintable()
                and not ev.modifiers() & (Qt.ControlModifier | Qt.AltModifier | Qt.MetaModifier)
            ):
                ev.accept()  # the list's type-ahead search gets the letter, not a window shortcut
                return True
            if (
                t == QEvent.KeyPress
                and ev.key() in (Qt.Key_Delete, Qt.Key_Backspace)
                and not ev.modifiers() & (Qt.ControlModifier | Qt.AltModifier)
            ):
                self._emit_sel(self.deleteRequested)
                return True
        return super().eventFilter(obj, ev)

    def set_muscles(self, names: list[tuple[str, str]], selected: str | None) -> None:
        """``names``: (name, kind) pairs. Updates the list in place: rows that stay keep their
        item (and the scroll position); the row of ``selected`` becomes current and is scrolled
        into view. Never emits :attr:`selected` (the caller already knows)."""
        self._filling = True
        try:
            lw = self.list
            for i, (name, kind) in enumerate(names):
                it = lw.item(i)
                if it is None or it.data(Qt.UserRole) != name:
                    j = next(
                        (
                            k
                            for k in range(i + 1, lw.count())
                            if lw.item(k).data(Qt.UserRole) == name
                        ),
                        None,
                    )
                    if j is not None:
                        it = lw.takeItem(j)
                    else:
                        it = QListWidgetItem()
                        it.setData(Qt.UserRole, name)
                        it.setFlags(it.flags() | Qt.ItemIsEditable)
                    lw.insertItem(i, it)
                if it.text() != name:
                    it.setText(name)
                tip = f"{name} ({kind}) — double-click to rename"
                if it.toolTip() != tip:
                    it.setToolTip(tip)
            while lw.count() > len(names):
                lw.takeItem(lw.count() - 1)
            lw.updateGeometry()  # its preferred height follows the number of rows
            self._select_row(selected)
        finally:
            self._filling = False

    def select(self, name: str | None) -> None:
        """Make ``name``'s row current and visible (no signal)."""
        self._filling = True
        try:
            self._select_row(name)
        finally:
            self._filling = False

    def _select_row(self, selected: str | None) -> None:
        lw = self.list
        row = (
            next((k for k in range(lw.count()) if lw.item(k).data(Qt.UserRole) == selected), -1)
            if selected
            else -1
        )
        if row >= 0:
            it = lw.item(row)
            if lw.currentItem() is not it:
                lw.setCurrentItem(it)
            it.setSelected(True)
            lw.scrollToItem(it)
            # again once Qt has laid out rows inserted in this turn (its delayed layout moves them)
            QTimer.singleShot(0, self, self._scroll_to_current)
        elif lw.currentItem() is not None or lw.selectedItems():
            lw.setCurrentItem(None)
            lw.clearSelection()
        self._current = selected if row >= 0 else ""
        for b in (self.btn_dup, self.btn_mirror, self.btn_del):
            b.setEnabled(row >= 0)

    def _scroll_to_current(self) -> None:
        it = self.list.currentItem()
        if it is not None:
            self.list.scrollToItem(it)

    def current_name(self) -> str:
        """The muscle of the highlighted row ("" for none): the one every action uses."""
        it = self.list.currentItem()
        return it.data(Qt.UserRole) if it is not None and it.isSelected() else ""

    def _on_selection(self) -> None:
        """A click, an arrow key or a Ctrl+click changed the highlighted row (a row made current
        by the keyboard focus alone highlights nothing and selects no muscle)."""
        if self._filling:
            return
        items = self.list.selectedItems()
        name = items[0].data(Qt.UserRole) if items else ""
        self._current = name
        for b in (self.btn_dup, self.btn_mirror, self.btn_del):
            b.setEnabled(bool(name))
        self.selected.emit(name)

    def _on_item_renamed(self, item) -> None:
        if self._filling:
            return
        old = item.data(Qt.UserRole)
        new = item.text().strip()
        if new and new != old:
            self.renameRequested.emit(old, new)

    def _emit_sel(self, signal) -> None:
        name = self.current_name() or self._current
        if name:
            signal.emit(name)

    def set_adding(self, kind: str | None, n_points: int) -> None:
        adding = kind is not None
        self.btn_finish.setVisible(adding)
        self.btn_cancel.setVisible(adding)
        self.new_name.setVisible(adding)
        self.btn_add_linear.setEnabled(not adding)
        self.btn_add_sphincter.setEnabled(not adding)
        if adding:
            need = "3 to 5" if kind == "linear" else "at least 4, around the mouth"
            self.add_hint.setText(
                f"Adding a {kind} muscle: click its points on the skin ({need}); {n_points} picked."
            )
        else:
            self.add_hint.setText(
                "Pick its points on the skin in order: the bony attachment first."
            )

    def set_landmark_reference(self, path, name: str | None = None) -> None:
        """Show the reference picture ``path`` (a PNG) of landmark ``name``; None hides it."""
        if path is None:
            self.lm_ref.clear()
            self.lm_ref.hide()
            self.lm_ref_name = None
            return
        from PySide6.QtGui import QPixmap

        pm = QPixmap(str(path))
        self.lm_ref.setPixmap(pm)
        self.lm_ref.setToolTip(
            f"{name}: the red dot on the built-in head — click the same place on this head"
        )
        self.lm_ref.show()
        self.lm_ref_name = name

    def set_landmarks(self, names: list[str], have: set, target: str | None) -> None:
        """The landmark list (✓ = set) and the one the next pick sets."""
        self.lm_combo.blockSignals(True)
        self.lm_combo.clear()
        for n in names:
            self.lm_combo.addItem(("\u2713 " if n in have else "\u2022 ") + n, n)
        if target:
            self.lm_combo.setCurrentIndex(max(0, names.index(target) if target in names else 0))
        self.lm_combo.blockSignals(False)
        self.btn_lm_pick.blockSignals(True)
        self.btn_lm_pick.setChecked(bool(target))
        self.btn_lm_pick.blockSignals(False)
        self.btn_place.setEnabled(all(n in have for n in names))

    # ------------------------------------------------------------------ parameters
    def show_params(
        self,
        name: str | None,
        params: dict[str, tuple],
        values: dict,
        n_points: int = 0,
        fat=None,
        driven=None,
    ) -> None:
        """Build the editor for muscle ``name``: ``params`` is the core PARAMS spec; ``fat``
        (linear) / ``driven`` (sphincter: [{"index", "gain"}]) add their point lists."""
        self._filling = True
        try:
            while self.form.rowCount():
                self.form.removeRow(0)
            self.editors = {}
            self.param_name = None  # removeRow deleted the previous form's name label
            if not name:
                hint = QLabel("Select a muscle in the list, or add one.")
                hint.setWordWrap(True)
                self.form.addRow(hint)
                return
            self.param_name = ElideLabel(name, parent=self.param_box)
            self.param_name.setObjectName("param_name")
            bold = self.param_name.font()
            bold.setBold(True)
            self.param_name.setFont(bold)
            self.form.addRow(self.param_name)
            for p, spec in params.items():
                kind = spec[0]
                lo, hi = spec[1], spec[2] if len(spec) > 2 else None
                v = values.get(p)
                if kind == "int":
                    w = QSpinBox()
                    top = hi if hi is not None else 10_000
                    if p in ("reference", "current") and n_points:
                        top = n_points - 1
                    w.setRange(int(lo or 0), int(top))
                    w.setValue(int(v))
                    w.valueChanged.connect(lambda val, p=p: self._edited(p, int(val)))
                elif kind == "float":
                    w = QDoubleSpinBox()
                    w.setDecimals(3)
                    w.setRange(float(lo or 0.0), float(hi) if hi is not None else 1e6)
                    w.setSingleStep(STEPS.get(p, max(abs(float(v)) * 0.05, 1e-3)))
                    w.setValue(float(v))
                    w.setKeyboardTracking(False)
                    w.valueChanged.connect(lambda val, p=p: self._edited(p, float(val)))
                elif kind == "str" and isinstance(lo, (tuple, list)):
                    w = QComboBox()
                    w.addItems(list(lo))
                    w.setCurrentText(str(v))
                    w.currentTextChanged.connect(lambda val, p=p: self._edited(p, val))
                elif kind == "bool":
                    w = QCheckBox()
                    w.setChecked(bool(v))
                    w.toggled.connect(lambda val, p=p: self._edited(p, bool(val)))
                else:
                    w = QLabel(str(v))
                self.editors[p] = w
                self.form.addRow(PARAM_LABELS.get(p, p), w)
            if fat is not None:
                w = QLineEdit(format_fat(fat))
                w.setPlaceholderText("fatty-tissue points, e.g. 1:0.5, 2:0.3")
                w.setToolTip("Control points whose weights follow the muscle (index:coupling)")
                w.editingFinished.connect(lambda w=w: self._fat_edited(w.text()))
                self.editors["fat"] = w
                self.form.addRow("Fatty tissue", w)
            if driven is not None:
                w = QLineEdit(format_driven(driven))
                w.setPlaceholderText("driven control points, e.g. 0:1, 4:1")
                w.setToolTip(
                    "The sphincter's driven control points (index:gain): their weights grow "
                    "with the activation and pull the ring; Ctrl+drag a point to move it"
                )
                w.editingFinished.connect(lambda w=w: self._driven_edited(w.text()))
                self.editors["driven"] = w
                self.form.addRow("Driven points", w)
            hint = QLabel(
                f"<i>{n_points} control points — Ctrl+drag one on the skin to move it</i>"
            )
            hint.setWordWrap(True)  # one line of it was wider than the dock: the form was cut
            self.form.addRow(hint)
        finally:
            self._filling = False

    def current_params_for(self, name: str) -> None:
        """The form (same shape) now edits muscle ``name``."""
        if self.param_name is not None:
            self.param_name.setText(name or "")

    def update_values(self, values: dict, fat=None, driven=None) -> None:
        """Show new values in the existing editors (no signals, focus kept)."""
        self._filling = True
        try:
            for p, w in self.editors.items():
                if p == "fat":
                    if not w.hasFocus():
                        w.setText(format_fat(fat))
                    continue
                if p == "driven":
                    if not w.hasFocus():
                        w.setText(format_driven(driven))
                    continue
                v = values.get(p)
                if v is None:
                    continue
                w.blockSignals(True)
                if isinstance(w, QSpinBox):
                    w.setValue(int(v))
                elif isinstance(w, QDoubleSpinBox):
                    w.setValue(float(v))
                elif isinstance(w, QComboBox):
                    w.setCurrentText(str(v))
                elif isinstance(w, QCheckBox):
                    w.setChecked(bool(v))
                w.blockSignals(False)
        finally:
            self._filling = False

    def _edited(self, p: str, value) -> None:
        if not self._filling and self._current:
            self.paramEdited.emit(self._current, p, value)
            self.paramEditFinished.emit()

    def _fat_edited(self, text: str) -> None:
        if self._filling or not self._current:
            return
        try:
            fat = parse_fat(text)
        except ValueError:
            return
        self.fatEdited.emit(self._current, fat)

    def _driven_edited(self, text: str) -> None:
        if self._filling or not self._current:
            return
        try:
            driven = parse_driven(text)
        except ValueError:
            return
        self.drivenEdited.emit(self._current, driven)
