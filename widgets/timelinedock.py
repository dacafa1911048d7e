"""The timeline dock: transport bar (play/pause, step, time, key, AU events, lip offset, duration)
+ TimelineView.

``lipOffsetChanged(seconds)`` asks for a new lip-track offset (``LipSource.offset``: seconds added
to timeline time to get track time, the sync nudge); ``lipOffsetFinished()`` ends one run of spin
steps (one undo step). :meth:`TimelinePanel.set_lip_offset` shows the model's value.
"""

from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QComboBox,
    QDoubleSpinBox,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QToolButton,
    QVBoxLayout,
    QWidget,
)

from .timeline import TimelineView


class TimelinePanel(QWidget):
    playToggled = Signal()
    stepRequested = Signal(int)
    keyPoseRequested = Signal()
    addEventRequested = Signal(str)
    durationChanged = Signal(float)
    lipOffsetChanged = Signal(float)
    lipOffsetFinished = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 2, 4, 4)
        lay.setSpacing(2)
        bar = QHBoxLayout()
        self.btn_start = QToolButton()
        self.btn_start.setText("|\u25c0")
        self.btn_start.setToolTip("To the start (Home)")
        self.btn_prev = QToolButton()
        self.btn_prev.setText("\u25c0")
        self.btn_prev.setToolTip("Previous frame (Left)")
        self.btn_play = QPushButton("\u25b6 Play")
        self.btn_play.setToolTip("Play / pause (Space)")
        self.btn_play.setCheckable(True)
        self.btn_next = QToolButton()
        self.btn_next.setText("\u25b6")
        self.btn_next.setToolTip("Next frame (Right)")
        for b in (self.btn_start, self.btn_prev, self.btn_play, self.btn_next):
            bar.addWidget(b)
        self.time_label = QLabel("0.00 s")
        # a fixed size: a label whose size can change asks its window to lay out again at each
        # new text (every playback frame relaid and repainted the whole main window)
        fm = self.time_label.fontMetrics()
        self.time_label.setFixedSize(
            fm.horizontalAdvance("000.00 / 000.00 s  (f00000)") + 6,
            self.time_label.sizeHint().height(),
        )
        bar.addWidget(self.time_label)
        bar.addSpacing(12)
        self.btn_key = QPushButton("\u25c6 Key pose")
        self.btn_key.setToolTip("Keyframe the sliders you set, at the playhead (K)")
        bar.addWidget(self.btn_key)
        bar.addSpacing(12)
        bar.addWidget(QLabel("AU event:"))
        self.event_au = QComboBox()
        self.event_au.setSizeAdjustPolicy(QComboBox.AdjustToMinimumContentsLengthWithIcon)
        self.event_au.setMinimumContentsLength(14)
        bar.addWidget(self.event_au)
        self.btn_event = QPushButton("Add")
        self.btn_event.setToolTip(
            "An onset / apex / offset event of this AU starting at the playhead"
        )
        bar.addWidget(self.btn_event)
        bar.addStretch(1)
        self.lip_offset_label = QLabel("Lip offset")
        bar.addWidget(self.lip_offset_label)
        self.lip_offset = QDoubleSpinBox()
        self.lip_offset.setRange(-600.0, 600.0)
        self.lip_offset.setDecimals(3)
        self.lip_offset.setSuffix(" s")
        self.lip_offset.setKeyboardTracking(False)
        self.lip_offset.setToolTip(
            "Lip-track sync nudge: seconds added to the timeline time to get the "
            "video's time (positive: the video plays earlier). Steps are one frame."
        )
        self.lip_offset.setEnabled(False)
        bar.addWidget(self.lip_offset)
        bar.addSpacing(12)
        bar.addWidget(QLabel("Duration"))
        self.duration = QDoubleSpinBox()
        self.duration.setRange(0.1, 3600.0)
        self.duration.setSuffix(" s")
        self.duration.setKeyboardTracking(False)
        bar.addWidget(self.duration)
        self.btn_fit = QToolButton()
        self.btn_fit.setText("Fit")
        self.btn_fit.setToolTip(
            "Zoom the time axis to the whole animation (Ctrl+wheel zooms, wheel scrolls)"
        )
        bar.addWidget(self.btn_fit)
        lay.addLayout(bar)
        self.view = TimelineView()
        lay.addWidget(self.view, 1)
        self.btn_play.clicked.connect(lambda _c: self.playToggled.emit())
        self.btn_prev.clicked.connect(lambda: self.stepRequested.emit(-1))
        self.btn_next.clicked.connect(lambda: self.stepRequested.emit(1))
        self.btn_start.clicked.connect(lambda: self.stepRequested.emit(-(10**9)))
        self.btn_key.clicked.connect(self.keyPoseRequested)
        self.btn_event.clicked.connect(
            lambda: self.addEventRequested.emit(self.event_au.currentData() or "")
        )
        self.duration.valueChanged.connect(self.durationChanged)
        self.btn_fit.clicked.connect(self.view.fit)
        self.lip_offset.valueChanged.connect(self.lipOffsetChanged)
        self.lip_offset.editingFinished.connect(self.lipOffsetFinished)

    def set_aus(self, rows: list[tuple[str, str, str]]) -> None:
        self.event_au.clear()
        for au, label, _desc in rows:
            self.event_au.addItem(label, au)

    def set_playing(self, playing: bool) -> None:
        self.btn_play.blockSignals(True)
        self.btn_play.setChecked(playing)
        self.btn_play.setText("\u275a\u275a Pause" if playing else "\u25b6 Play")
        self.btn_play.blockSignals(False)

    def set_time(self, t: float, fps: float, duration: float) -> None:
        self.time_label.setText(f"{t:.2f} / {duration:.2f} s  (f{round(t * fps)})")
        self.view.set_time(t)

    def set_duration(self, d: float) -> None:
        self.duration.blockSignals(True)
        self.duration.setValue(d)
        self.duration.blockSignals(False)

    def set_lip_offset(self, offset: float | None, fps: float) -> None:
        """Show the lip source's offset (s; None: no lip track, the box is disabled); the step is
        one frame at ``fps``."""
        box = self.lip_offset
        box.blockSignals(True)
        box.setSingleStep(1.0 / fps if fps > 0 else 0.04)
        box.setEnabled(offset is not None)
        box.setValue(0.0 if offset is None else float(offset))
        frames = "" if offset is None else f" ({float(offset) * fps:+.1f} frames)"
        box.setToolTip(box.toolTip().split("\n")[0] + (f"\nnow{frames}" if frames else ""))
        box.blockSignals(False)
