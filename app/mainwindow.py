"""The main window: the 3D viewport in the middle, docks around it, menus, toolbar, status bar."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from PySide6.QtCore import QEvent, QObject, QSettings, Qt, QTimer
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (
    QAbstractSlider,
    QAbstractSpinBox,
    QDockWidget,
    QFileDialog,
    QLabel,
    QMainWindow,
    QMessageBox,
    QVBoxLayout,
    QWidget,
)

from nurbsface.widgets.aupanel import AUPanel
from nurbsface.widgets.lippanel import LipReviewPanel, bgr_to_qimage
from nurbsface.widgets.messagebar import MessageBar
from nurbsface.widgets.musclepanel import MusclePanel
from nurbsface.widgets.timeline import RowData
from nurbsface.widgets.timelinedock import TimelinePanel
from nurbsface.widgets.viewport import Viewport

from .editor import EditorController
from .editor.slots import guarded

log = logging.getLogger(__name__)

MESH_FILTER = "Meshes (*.obj *.ply *.stl *.gltf *.glb);;All files (*)"
PROJECT_FILTER = "nurbsface projects (*.nface *.json);;All files (*)"
VIDEO_FILTER = "Videos (*.mp4 *.mov *.avi *.mkv *.webm);;All files (*)"


class MainWindow(QMainWindow):
    """The editor window. ``ask_on_close`` False skips the unsaved-changes prompt (tests)."""

    def __init__(self, controller: EditorController | None = None, parent=None):
        super().__init__(parent)
        self.setWindowTitle("nurbsface")
        self.ask_on_close = True
        self.ctl = controller or EditorController(self)
        self.ctl.setParent(self)
        central = QWidget(self)
        lay = QVBoxLayout(central)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.setSpacing(4)
        self.messages = MessageBar(central)
        lay.addWidget(self.messages)
        self.viewport = Viewport(central)
        # the docks give way before the 3D view does (a 1280x720 screen keeps a usable view)
        self.viewport.setMinimumSize(360, 260)
        lay.addWidget(self.viewport, 1)
        self.setCentralWidget(central)
        self._closed = False
        self.au_panel = AUPanel()
        self.muscle_panel = MusclePanel()
        # the dock's one scroll area (vertical only, the panel as wide as the dock): with an
        # imported head the landmark box and its reference picture made the panel taller than a
        # 768 px screen allows (the window grew to 823 px). Its minimum width follows the
        # panel's, so no field is ever cut at the right edge
        from nurbsface.widgets.fit import VScrollArea

        self.muscle_scroll = VScrollArea(self.muscle_panel)
        self.dock_muscles = self._dock("Muscles", self.muscle_scroll, Qt.LeftDockWidgetArea)
        self.dock_aus = self._dock("Expressions && AUs", self.au_panel, Qt.RightDockWidgetArea)
        self.lip_panel = LipReviewPanel()
        self.dock_lips = self._dock("Lip-sync review", self.lip_panel, Qt.RightDockWidgetArea)
        self.tabifyDockWidget(self.dock_aus, self.dock_lips)
        self.dock_aus.raise_()
        self.timeline_panel = TimelinePanel()
        self.dock_timeline = self._dock("Timeline", self.timeline_panel, Qt.BottomDockWidgetArea)
        self.resizeDocks([self.dock_timeline], [200], Qt.Vertical)
        self.resizeDocks([self.dock_muscles, self.dock_aus], [330, 330], Qt.Horizontal)
        self.show_influence = True
        self._overlay_timer = QTimer(self)
        self._overlay_timer.setObjectName("overlay")
        self._overlay_timer.setSingleShot(True)
        self._overlay_timer.setInterval(0)
        self._overlay_timer.timeout.connect(self._guard(self._do_update_overlay))
        from .editor.live import LiveSession

        self.live = LiveSession(self.ctl, self._render_live, self)
        self._build_actions()
        self._build_menus()
        self._build_toolbar()
        self.perf_label = QLabel("")
        # fixed size: its text changes with every render (see TimelinePanel.time_label)
        fm = self.perf_label.fontMetrics()
        self.perf_label.setFixedSize(
            fm.horizontalAdvance("deform 0000.0 ms · render 0000.0 ms") + 8,
            fm.height() + 4,
        )
        self.perf_label.setAlignment(Qt.AlignRight | Qt.AlignVCenter)
        self.statusBar().addPermanentWidget(self.perf_label)
        self._connect()
        self.fit_to_screen()
        from PySide6.QtWidgets import QApplication

        self._keyguard = _WidgetKeysFirst(self)
        QApplication.instance().installEventFilter(self._keyguard)

    def fit_to_screen(self, available=None) -> None:
        """Never open larger than the screen (a 1366x768 laptop): the default size, shrunk to
        the available area (``available``: a QRect, for tests), and docks sized to match."""
        from PySide6.QtGui import QGuiApplication

        if available is None:
            scr = self.screen() or QGuiApplication.primaryScreen()
            if scr is None:
                return
            available = scr.availableGeometry()
        frame_w, frame_h = 16, 40  # window decorations, roughly
        w = min(1400, available.width() - frame_w)
        h = min(900, available.height() - frame_h)
        self.resize(max(w, self.minimumSizeHint().width()), max(h, self.minimumSizeHint().height()))
        side = 330 if w >= 1366 else 300
        self.resizeDocks([self.dock_muscles, self.dock_aus], [side, side], Qt.Horizontal)
        # the timeline shows 4 track rows on a 720 px screen, 5 on a 768 px laptop, 7 on a big
        # screen (160 px showed 3); its bar and title on top of that come from the widgets
        from nurbsface.widgets.timeline import ROW_H, RULER_H

        rows = 4 if h < 700 else 5 if h < 850 else 7
        view = self.timeline_panel.view
        extra = self.dock_timeline.minimumSizeHint().height() - view.minimumHeight()
        self.resizeDocks(
            [self.dock_timeline], [RULER_H + rows * ROW_H + 2 + max(extra, 0)], Qt.Vertical
        )

    def _dock(self, title: str, widget, area) -> QDockWidget:
        d = QDockWidget(title, self)
        d.setObjectName(title.replace(" ", "").replace("&", ""))
        d.setWidget(widget)
        d.setFeatures(
            QDockWidget.DockWidgetMovable
            | QDockWidget.DockWidgetFloatable
            | QDockWidget.DockWidgetClosable
        )
        self.addDockWidget(area, d)
        return d

    # ------------------------------------------------------------------ actions
    def _act(self, text, slot, shortcut=None, checkable=False, tip=None) -> QAction:
        a = QAction(text, self)
        if shortcut:
            a.setShortcut(QKeySequence(shortcut))
        a.setCheckable(checkable)
        if tip:
            a.setStatusTip(tip)
        a.triggered.connect(self._guard(slot))
        return a

    def _guard(self, fn):
        """``fn`` as a slot that never raises into Qt (errors go to the message bar); the
        signal's arguments are dropped (an action's ``checked``)."""
        return guarded(fn, self.show_error, args=False, what="action")

    def _build_actions(self) -> None:
        self.act_new = self._act("&New", self.file_new, QKeySequence.New)
        self.act_open = self._act("&Open…", self.file_open, QKeySequence.Open)
        self.act_save = self._act("&Save", self.file_save, QKeySequence.Save)
        self.act_save_as = self._act("Save &As…", self.file_save_as, QKeySequence.SaveAs)
        self.act_import_mesh = self._act("Import &Mesh…", self.file_import_mesh)
        self.act_import_video = self._act(
            "Import &Video…",
            self.file_import_video,
            "Ctrl+I",
            tip="Analyse the lips of a video in the background",
        )
        self.act_export_png = self._act(
            "Export &PNG…",
            self.export_png,
            "Ctrl+E",
            tip="The head as it is now, rendered to a PNG",
        )
        self.act_export_mp4 = self._act(
            "Export MP&4…", self.export_mp4, tip="Render the timeline to an MP4 video"
        )
        self.act_export_glb = self._act(
            "Export &glTF…",
            self.export_glb,
            tip="glTF 2.0 binary: the head, one morph target per AU, the animation",
        )
        self.act_quit = self._act("&Quit", self.close, QKeySequence.Quit)
        self.act_undo = self.ctl.undo_stack.createUndoAction(self, "&Undo")
        self.act_undo.setShortcut(QKeySequence.Undo)
        self.act_redo = self.ctl.undo_stack.createRedoAction(self, "&Redo")
        self.act_redo.setShortcuts([QKeySequence("Ctrl+Shift+Z"), QKeySequence("Ctrl+Y")])
        self.act_reset = self._act(
            "&Reset View", self.viewport.reset_view, "R", tip="Front view, framed on the face"
        )
        self.act_front = self._act("&Front", lambda: self.viewport.set_preset("front"), "1")
        self.act_threeq = self._act(
            "&Three-quarter", lambda: self.viewport.set_preset("three-quarter"), "2"
        )
        self.act_side = self._act("&Side", lambda: self.viewport.set_preset("side"), "3")
        self.act_mouth = self._act("&Mouth", lambda: self.viewport.set_preset("mouth"), "4")
        self.act_play = self._act("&Play / Pause", self.ctl.toggle_play, "Space")
        self.act_next = self._act("&Next Frame", lambda: self._step(1), "Right")
        self.act_prev = self._act("P&revious Frame", lambda: self._step(-1), "Left")
        self.act_home = self._act("To the &Start", lambda: self._step(-(10**9)), "Home")
        self.act_key = self._act(
            "&Key Pose", self.ctl.key_pose, "K", tip="Keyframe the sliders you set, at the playhead"
        )
        self.act_show_muscles = self._act(
            "Show &Muscles",
            self._update_overlay,
            "M",
            checkable=True,
            tip="Draw the muscle curves and control points over the skin",
        )
        self.act_show_muscles.setChecked(True)
        self.act_pick = self._act(
            "&Pick on Skin",
            self._toggle_pick,
            "P",
            checkable=True,
            tip="Clicks on the skin pick vertices (or hold Ctrl); drag control points",
        )

    def _build_menus(self) -> None:
        mb = self.menuBar()
        self.menu_file = m = mb.addMenu("&File")
        for a in (self.act_new, self.act_open):
            m.addAction(a)
        self.menu_recent = m.addMenu("Open &Recent")
        self.menu_recent.aboutToShow.connect(self._fill_recent)
        for a in (self.act_save, self.act_save_as):
            m.addAction(a)
        m.addSeparator()
        m.addAction(self.act_import_mesh)
        m.addAction(self.act_import_video)
        m.addSeparator()
        for a in (self.act_export_png, self.act_export_mp4, self.act_export_glb):
            m.addAction(a)
        self.menu_file_import_pos = m.addSeparator()
        m.addAction(self.act_quit)
        self.menu_edit = m = mb.addMenu("&Edit")
        m.addAction(self.act_undo)
        m.addAction(self.act_redo)
        self.menu_anim = m = mb.addMenu("&Animation")
        for a in (self.act_play, self.act_prev, self.act_next, self.act_home, self.act_key):
            m.addAction(a)
        self.menu_view = m = mb.addMenu("&View")
        for a in (self.act_reset, self.act_front, self.act_threeq, self.act_side, self.act_mouth):
            m.addAction(a)
        m.addSeparator()
        m.addAction(self.act_pick)
        m.addAction(self.act_show_muscles)
        m.addSeparator()
        for d in self.findChildren(QDockWidget):
            m.addAction(d.toggleViewAction())
        self.menu_help = mb.addMenu("&Help")
        self.menu_help.addAction(self._act("&Mouse and Keys", self.show_controls, "F1"))

    def _build_toolbar(self) -> None:
        tb = self.toolbar = self.addToolBar("Main")
        tb.setObjectName("MainToolbar")
        tb.setMovable(False)
        # Undo/Redo as fixed-size icons (their text, "Undo Set AU12", changes with every command
        # and would shift the buttons after them): the text is the tooltip
        from PySide6.QtWidgets import QStyle, QToolButton

        style = self.style()
        for a, icon in (
            (self.act_undo, QStyle.SP_ArrowBack),
            (self.act_redo, QStyle.SP_ArrowForward),
        ):
            a.setIcon(style.standardIcon(icon))
            tb.addAction(a)
            btn = tb.widgetForAction(a)
            if isinstance(btn, QToolButton):
                btn.setToolButtonStyle(Qt.ToolButtonIconOnly)
        tb.addSeparator()
        for a in (self.act_reset, self.act_front, self.act_threeq, self.act_side, self.act_mouth):
            tb.addAction(a)
        tb.addSeparator()
        tb.addAction(self.act_pick)
        tb.addSeparator()

    def _connect(self) -> None:
        from .editor.timeline import bind_timeline_panel

        c = self.ctl
        bind_timeline_panel(c, self.timeline_panel)  # event handles, lip offset
        c.meshReplaced.connect(self._on_mesh_replaced)
        c.deformed.connect(self._on_deformed)
        c.error.connect(self.show_error)
        c.status.connect(lambda s: self.statusBar().showMessage(s, 8000))
        c.info.connect(self.show_info)
        c.documentChanged.connect(self._update_title)
        c.undo_stack.indexChanged.connect(self._on_undo_index)
        c.status.connect(self._clear_old_error)
        # a new document: messages about the old one ("... undo to restore") no longer hold
        c.meshReplaced.connect(self.messages.hide)
        self.viewport.rendered.connect(self._on_rendered)
        self.viewport.refined.connect(self._guard(self._on_main_refined))
        c.musclesChanged.connect(self._on_muscles_changed)
        c.selectionChanged.connect(self._on_selection_changed)
        c.poseChanged.connect(self._refresh_sliders)
        c.meshReplaced.connect(self._fill_sliders)
        g = self._guard_args
        ap = self.au_panel
        ap.valueEdited.connect(g(c.set_slider))
        ap.editFinished.connect(g(c.end_drag))
        # a coarse head while a slider is dragged or the animation plays (latency, issue 15)
        ap.dragStarted.connect(g(lambda: self.viewport.set_lod(True)))
        ap.editFinished.connect(g(lambda: self.viewport.set_lod(self.ctl.playing)))
        c.playStateChanged.connect(g(self.viewport.set_lod))
        c.playStateChanged.connect(g(self.viewport.set_overlay_hidden))
        c.playStateChanged.connect(g(lambda playing: playing or self._refresh_sliders()))
        c.playStateChanged.connect(g(self.lip_panel.head_view.set_lod))
        ap.expressionClicked.connect(g(c.apply_expression))
        ap.resetClicked.connect(g(c.reset_pose))
        mp = self.muscle_panel
        mp.selected.connect(g(c.select_muscle))
        mp.addRequested.connect(g(self._start_add))
        mp.finishAddRequested.connect(g(self._finish_add))
        mp.cancelAddRequested.connect(g(self._cancel_add))
        mp.renameRequested.connect(g(c.rename_muscle))
        mp.duplicateRequested.connect(g(c.duplicate_muscle))
        mp.mirrorRequested.connect(g(c.mirror_muscle))
        mp.deleteRequested.connect(g(c.delete_muscle))
        mp.paramEdited.connect(g(c.set_muscle_param))
        mp.paramEditFinished.connect(g(c.end_drag))
        mp.fatEdited.connect(g(c.set_fat))
        mp.drivenEdited.connect(g(c.set_driven))
        mp.highlightToggled.connect(g(self._set_show_influence))
        mp.landmarkTargetChosen.connect(g(self._pick_landmarks))
        mp.placeTemplateRequested.connect(g(c.place_template))
        tp = self.timeline_panel
        tv = tp.view
        tp.playToggled.connect(g(c.toggle_play))
        tp.stepRequested.connect(g(self._step))
        tp.keyPoseRequested.connect(g(c.key_pose))
        tp.addEventRequested.connect(g(c.add_event))
        tp.durationChanged.connect(g(c.set_duration))
        tv.scrubbed.connect(g(self._scrub))
        tv.keyDragged.connect(g(c.move_key))
        tv.dragFinished.connect(g(c.end_drag))
        tv.keyDeleteRequested.connect(g(c.delete_key))
        tv.interpRequested.connect(g(c.set_interp))
        tv.eventDragged.connect(g(c.move_event))
        tv.eventDeleteRequested.connect(g(c.delete_event))
        ap.keyRequested.connect(g(c.add_key))
        ap.keyAllClicked.connect(g(c.key_pose))
        c.timeChanged.connect(self._on_time_changed)
        c.timelineChanged.connect(self._on_timeline_changed)
        c.playStateChanged.connect(tp.set_playing)
        lp = self.lip_panel
        lp.importRequested.connect(g(self.file_import_video))
        lp.cancelRequested.connect(g(c.lip.cancel))
        lp.bakeRequested.connect(g(c.lip.bake))
        lp.enableToggled.connect(g(c.lip.set_enabled))
        lp.plot.scrubbed.connect(g(self._scrub_frame))
        lp.plot.dragging.connect(g(self._scrub_dragging))
        lp.liveRequested.connect(g(self._live_clicked))
        lp.zoomToggled.connect(g(lambda _on: self._update_lip_frame()))
        self.live.started.connect(lambda: lp.set_live(True))
        self.live.stopped.connect(self._on_live_stopped)
        self.live.updated.connect(self._on_live_frame)
        c.lip.progress.connect(lp.set_progress)
        c.lip.busyChanged.connect(lp.set_busy)
        c.lipChanged.connect(self._on_lip_changed)
        self.dock_lips.visibilityChanged.connect(g(self._on_lip_visibility))
        vp = self.viewport
        vp.vertexPicked.connect(g(c.pick_vertex))
        vp.controlPointDragged.connect(g(c.move_control_point))
        vp.dragFinished.connect(g(c.end_drag))

    def _guard_args(self, fn):
        """Like _guard, for slots with arguments."""
        return guarded(fn, self.show_error)

    # ------------------------------------------------------------------ lip-sync review
    def file_import_video(self, path: str | None = None) -> bool:
        path = path or self._ask_path("Import video", VIDEO_FILTER)
        if not path:
            return False
        ok = self.ctl.lip.import_video(path)
        if ok:
            self.dock_lips.show()
            self.dock_lips.raise_()
        return ok

    # -- live mode
    def _live_clicked(self) -> None:
        if self.live.running:
            self.live.stop()
            return
        from PySide6.QtWidgets import QMenu

        menu = QMenu(self)
        a_file = menu.addAction("From a video file (played at its real speed)…")
        a_cam = menu.addAction("From camera 0")
        btn = self.lip_panel.btn_live
        chosen = menu.exec(btn.mapToGlobal(btn.rect().bottomLeft()))
        if chosen is a_file:
            self.start_live(None)
        elif chosen is a_cam:
            self.start_live(0)

    def start_live(self, source=None) -> bool:
        """Start live mode from a video path (None: ask) or a camera index."""
        if source is None:
            source = self._ask_path("Live from a video", VIDEO_FILTER)
            if not source:
                return False
        self.ctl.pause()
        self._live_zoom = None  # the previous run's mouth
        ok = self.live.start(source)
        if ok:
            self.dock_lips.show()
            self.dock_lips.raise_()
            self.lip_panel.live_label.setText("<b>LIVE</b> starting…")
            self.lip_panel.live_label.show()
        return ok

    LIVE_MAIN_VIEW_S = 0.25  # with the panel's head showing, the big view renders at most 4/s

    def _render_live(self) -> None:
        """Render the head of the live frame now (the latency is measured after this)."""
        import time as _time

        panel = self.lip_panel_shown()
        now = _time.perf_counter()
        if not panel or now - getattr(self, "_live_main_t", 0.0) >= self.LIVE_MAIN_VIEW_S:
            self.viewport.render_now()
            self._live_main_t = now
        if panel:
            self.lip_panel.head_view.set_vertices(self.ctl.vertices, render=False)
            self.lip_panel.head_view.render_now()
            if self.live.last_frame is not None:
                focus = self._live_focus(self.live.last_record)
                self.lip_panel.video_view.set_image(
                    bgr_to_qimage(self.live.last_frame), focus, f"live frame {self.live.last_index}"
                )
                self.lip_panel.video_view.repaint()

    def _live_focus(self, rec):
        """The live video zooms to the mouth like the review (when "Zoom to the mouth" is on);
        a frame without lips keeps the last zoom (no jump to the whole frame and back)."""
        if not self.lip_panel.chk_zoom.isChecked():
            self._live_zoom = None
            return None
        if rec is not None and getattr(rec, "found", False):
            d = rec.to_dict() if hasattr(rec, "to_dict") else rec
            self._live_zoom = self._mouth_rect(d)
        return getattr(self, "_live_zoom", None)

    def _on_live_frame(self) -> None:
        lat = self.live.latencies
        if not lat:
            return
        med = float(np.median(lat[-60:])) * 1e3
        rec = self.live.last_record
        state = "lips found" if rec is not None and rec.found else "no lips"
        lv = self.live
        self.lip_panel.live_label.setText(
            f"<b>LIVE</b> frame {lv.last_index} ({state}) · latency frame→head "
            f"<b>{lat[-1] * 1e3:.0f} ms</b> (median {med:.0f} ms) · shown "
            f"{lv.frames_rendered} of {lv.frames_total} frames ({lv.frames_dropped} analysed "
            f"but superseded, {lv.frames_skipped} skipped while behind)"
        )

    def _on_live_stopped(self, why: str) -> None:
        self.lip_panel.set_live(False)
        st = self.live.stats()
        if st["latency_ms_median"] is not None:
            self.lip_panel.live_label.setText(
                f"live ended ({why}): {st['frames_rendered']} of {st['frames_total']} frames "
                f"shown ({st['frames_dropped']} analysed but superseded, {st['frames_skipped']} "
                "skipped while behind), "
                f"latency median <b>{st['latency_ms_median']} ms</b>, p95 {st['latency_ms_p95']} ms, "
                f"{st['rendered_fps']} fps"
            )
        self.statusBar().showMessage(f"live mode: {why}", 8000)
        self.ctl.mark_dirty()

    def _mouth_focus(self, i: int, found: bool):
        """(QRectF around the lips of frame ``i`` or None, a readable caption)."""
        lip = self.ctl.lip
        rec = lip.track.frames[i]
        d = rec.to_dict() if hasattr(rec, "to_dict") else rec
        caption = f"frame {i}" + ("" if found else " · no lips found")
        if found:
            caption += (
                f" · w {d.get('w', 0):.1f} h1 {d.get('h1', 0):.1f} h2 {d.get('h2', 0):.1f} "
                f"gap {d.get('gap', 0):.1f} px · conf {d.get('confidence', 0):.2f}"
            )
        if not self.lip_panel.chk_zoom.isChecked() or not found:
            return None, caption
        return self._mouth_rect(d), caption

    @staticmethod
    def _mouth_rect(d):
        """QRectF around the lips of one lip-frame record (a dict), or None (no contour)."""
        from PySide6.QtCore import QRectF

        try:
            from nurbsface.core.lips.track import lip_contour

            outer, _inner = lip_contour(d)
        except Exception:  # noqa: BLE001 - no contour: show the whole frame
            return None
        if not len(outer):
            return None
        outer = np.asarray(outer, float)
        lo, hi = outer.min(axis=0), outer.max(axis=0)
        c = (lo + hi) / 2
        half = max(hi[0] - lo[0], 1.0) * 1.1  # the mouth about half the width of the view
        return QRectF(c[0] - half, c[1] - half * 0.6, 2 * half, 1.2 * half)

    def _scrub_dragging(self, on: bool) -> None:
        """A drag across the lip plot shows the coarse head in the main view (each frame of the
        drag costs a fraction of a full render); its release brings back the full head, and
        the panel's coarse head takes the full head's normals again."""
        if not on:
            self.viewport.hold_lod()  # the full head follows once the playhead rests
        self.viewport.set_lod(on or self.ctl.playing)

    def _on_main_refined(self) -> None:
        """The main view shows the full head again after a scrub: the panel's coarse head
        takes its normals again (the same shading as the full head)."""
        v = self.ctl.vertices
        if v is not None and self.lip_panel_shown() and not self.live.running:
            n = self.viewport.normals_for(v)
            if n is not None:
                self.lip_panel.head_view.set_vertices(v, normals=n)

    def _scrub_frame(self, i: int) -> None:
        lip = self.ctl.lip
        if lip.track is not None:
            off = self.ctl.timeline.lip_source.offset if self.ctl.timeline.lip_source else 0.0
            self._scrub(i / float(lip.track.fps) - off)

    def lip_panel_shown(self) -> bool:
        """The review panel is on screen: a dock tabbed behind another is "visible" to Qt but
        parked outside the window, and its 3D view must not render."""
        return self.dock_lips.isVisible() and not self.lip_panel.visibleRegion().isEmpty()

    def _on_lip_visibility(self, visible: bool) -> None:
        if visible:  # once Qt has moved the tab's widgets into place
            QTimer.singleShot(0, self, self._guard(self._update_lip_frame))

    def _on_lip_changed(self) -> None:
        lip = self.ctl.lip
        lp = self.lip_panel
        lp.set_has_track(lip.track is not None, lip.enabled)
        if lip.result is not None:
            lp.plot.set_data(lip.result.q_video, lip.result.q_3d, lip.result.found)
        else:
            lp.plot.set_data({}, {}, None)
            lp.video_view.set_image(None)
            lp.set_fidelity(None, None, False)
        self._on_timeline_changed()
        self._update_lip_frame()

    def _update_lip_frame(self) -> None:
        """Video frame + contour, 3D head and fidelity at the playhead (when the panel shows)."""
        lip = self.ctl.lip
        lp = self.lip_panel
        if self._closed or not self.lip_panel_shown() or self.ctl.vertices is None:
            return
        if self.live.running:
            return  # live frames are shown by _render_live
        # the main view has just computed the normals of these vertices: share them
        lp.head_view.set_vertices(
            self.ctl.vertices, normals=self.viewport.normals_for(self.ctl.vertices)
        )
        i = lip.frame_index(self.ctl.time)
        if i is None and lip.track is not None and self.ctl.timeline is not None:
            # the timeline's last frame may lie up to a video frame past the video's last one
            # (a 72-frame clip is 2.40 s long: the playhead's end, 2.40 s, is "frame 72")
            i = lip.frame_index(self.ctl.time - 1.0 / float(lip.track.fps))
        if i is None:
            lp.set_fidelity(None, None, False)
            if lip.track is not None:
                n = len(lip.track.frames)
                lp.video_view.placeholder = (
                    f"no video frame here: the video has {n} frames "
                    f"({n / float(lip.track.fps):.2f} s with the lip offset)"
                )
                lp.video_view.set_image(None)
            return
        lp.video_view.placeholder = lp.video_view.default_placeholder
        img = lip.frame_image(i)
        found = bool(lip.result.found[i]) if lip.result is not None else False
        focus, caption = None, f"frame {i}"
        if img is not None:
            focus, caption = self._mouth_focus(i, found)
        lp.video_view.set_image(None if img is None else bgr_to_qimage(img), focus, caption)
        lp.set_fidelity(i, lip.fidelity(i, self.ctl.vertices) if found else None, found)
        lp.plot.set_frame(i)
        self.lip_frame_shown = i
        if self.ctl.playing:
            self._present_playback_frame()

    def _present_playback_frame(self) -> None:
        """Playing with the review panel: the timeline's playhead and label, the video frame
        and the panel's head reach the screen together (the label was painted a deformation
        and a main-view render ahead of the panel, 1-2 frames, in X screenshots)."""
        tl = self.ctl.timeline
        if tl is None:
            return
        tp = self.timeline_panel
        tp.set_time(self.ctl.time, tl.fps, tl.duration)
        self.lip_panel.head_view.render_now()  # the slowest of them first
        # (a repaint paints every widget of the window waiting for one: the label and the
        # timeline's playhead come with the video frame)
        self.lip_panel.video_view.repaint()

    # ------------------------------------------------------------------ timeline
    def _step(self, n: int) -> None:
        """Step ``n`` frames (``-10**9``: to the start). When the playhead cannot move (Left at
        frame 0, Right at the end) nothing happens: the slider pose stays."""
        c = self.ctl
        tl = c.timeline
        if tl is None:
            return
        c.pause()
        target = 0.0 if n <= -(10**8) else c.time + n / tl.fps
        target = max(0.0, min(target, tl.duration))
        if abs(round(target * tl.fps) - round(c.time * tl.fps)) < 1:
            return
        self.viewport.hold_lod()  # stepping is scrubbing: coarse head, full once it rests
        c.set_time(target)

    def _scrub(self, t: float) -> None:
        self.ctl.pause()
        self.viewport.hold_lod()  # coarse head while scrubbing, the full one once it rests
        self.ctl.set_time(t)

    def _on_time_changed(self, t: float) -> None:
        tl = self.ctl.timeline
        if tl is not None:
            if self.ctl.playing and self.lip_panel_shown() and not self.live.running:
                # playing with the review panel: the timeline shows the frame when the panel
                # does (_update_lip_frame), not a deformation earlier
                return
            self.timeline_panel.set_time(t, tl.fps, tl.duration)
        # the sliders follow through poseChanged, which set_time emits right after (refreshing
        # them here too cost a second evaluation of the timeline per playback frame)

    def timeline_rows(self) -> list[RowData]:
        """Rows of the timeline view: keyframe tracks, AU event rows, the lip track."""
        c = self.ctl
        tl = c.timeline
        if tl is None:
            return []
        labels = {au: label for au, label, _ in c.facs.au_rows()}
        rows = []
        ts = np.linspace(0.0, tl.duration, 240)
        for tr in tl.tracks:
            label = (
                labels.get(tr.target, tr.target)
                if tr.target_kind == "au"
                else tr.target.replace("_", " ")
            )
            curve = list(zip(ts.tolist(), tr.evaluate_many(ts).tolist())) if len(tr) else None
            rows.append(
                RowData(
                    tr.target_kind,
                    tr.target,
                    label,
                    [(k.time, k.value, k.interp) for k in tr.keys],
                    [],
                    curve,
                )
            )
        by_au: dict[str, list] = {}
        for k, e in enumerate(tl.events):
            by_au.setdefault(e.au, []).append(
                (e.start, e.apex_start, e.apex_end, e.end, e.intensity, k)
            )
        for au, evs in by_au.items():
            rows.append(RowData("event", au, f"{labels.get(au, 'AU' + au)} (events)", [], evs))
        lip = c.lip
        if lip.result is not None:
            fps = float(lip.track.fps)
            off = tl.lip_source.offset if tl.lip_source else 0.0
            q = lip.result.q_video.get("gap")
            if q is not None:
                qn = np.asarray(q, float)
                found = lip.result.found
                top = max(
                    float(np.nanmax(np.where(found, qn, np.nan))) if found.any() else 1.0, 1e-6
                )
                curve = [(i / fps - off, float(qn[i]) / top) for i in range(len(qn)) if found[i]]
            else:
                curve = None
            state = "on" if lip.enabled else "off"
            rows.append(RowData("lip", "lip", f"Lip track ({state})", [], [], curve))
        return rows

    def _on_timeline_changed(self) -> None:
        tl = self.ctl.timeline
        if tl is None:
            return
        # Bake (and its undo) switch the lip source on/off through the timeline: the checkbox follows
        lip = self.ctl.lip
        self.lip_panel.set_has_track(lip.track is not None, lip.enabled)
        view = self.timeline_panel.view
        refit = abs(view.duration - tl.duration) > 1e-9
        view.set_model(self.timeline_rows(), tl.duration, tl.fps)
        if refit:
            view.fit()
        self.timeline_panel.set_duration(tl.duration)
        self.timeline_panel.set_time(self.ctl.time, tl.fps, tl.duration)

    # ------------------------------------------------------------------ muscles / sliders
    def _toggle_pick(self) -> None:
        self.viewport.pick_mode = self.act_pick.isChecked()

    def _start_add(self, kind: str) -> None:
        self.ctl.start_add(kind)
        self.act_pick.setChecked(True)
        self._toggle_pick()

    def _end_pick(self) -> None:
        """Pick on Skin goes off when the picking task ends: a left drag orbits again."""
        if self.ctl.pending_kind is None and self.ctl.landmark_target is None:
            self.act_pick.setChecked(False)
            self._toggle_pick()

    def _finish_add(self, name: str = "") -> None:
        self.ctl.finish_add(name)
        self._end_pick()

    def _cancel_add(self) -> None:
        self.ctl.cancel_add()
        self._end_pick()

    def _pick_landmarks(self, name: str) -> None:
        self.ctl.set_landmark_target(name or None)
        if name:
            self.act_pick.setChecked(True)
            self._toggle_pick()
        else:
            self._end_pick()

    def _set_show_influence(self, on: bool) -> None:
        self.show_influence = bool(on)
        self._update_overlay()

    def _muscle_signature(self):
        c = self.ctl
        if c.muscles is None:
            return ()
        return tuple((n, c.muscles.kind(n)) for n in c.muscles.names)

    def _on_muscles_changed(self) -> None:
        """Rebuild the list / sliders only when the names changed; else refresh values in place
        (a spin box being edited keeps its focus)."""
        sig = self._muscle_signature()
        if sig != getattr(self, "_last_sig", None):
            self._last_sig = sig
            self.muscle_panel.set_muscles(list(sig), self.ctl.selected)
            self._fill_sliders()
            self._param_sig = None
        self._on_selection_changed()

    def _show_landmark_reference(self, target: str | None) -> None:
        """The built-in head with ``target``'s dot beside the landmark being picked (rendered
        once per landmark and cached by core.landmark_ref)."""
        mp = self.muscle_panel
        if target is None:
            mp.set_landmark_reference(None)
            return
        if getattr(mp, "lm_ref_name", None) == target:
            return
        try:
            from nurbsface.core.landmark_ref import landmark_reference

            mp.set_landmark_reference(landmark_reference(target), target)
        except Exception as exc:  # noqa: BLE001 - a missing picture never stops the picking
            log.warning("no reference picture for %s: %s", target, exc)
            mp.set_landmark_reference(None)

    def _on_selection_changed(self) -> None:
        c = self.ctl
        mp = self.muscle_panel
        mp.set_adding(c.pending_kind, len(c.pending))
        if c.mesh is not None:
            from nurbsface.core.mesh import LANDMARK_NAMES

            mp.set_landmarks(list(LANDMARK_NAMES), set(c.mesh.landmarks), c.landmark_target)
            # the built-in head has its landmarks: the box only matters for an imported head
            builtin = c.project is not None and not isinstance(c.project.mesh, Path)
            mp.lm_box.setVisible(not builtin or c.landmark_target is not None)
            self._show_landmark_reference(c.landmark_target)
        sel = c.selected
        if c.muscles is not None and sel is not None and sel in c.muscles.names:
            if mp._current != sel or mp.current_name() != sel:
                mp.select(sel)
            ctrl = c.muscles.control(sel)
            params = c.muscles.params(sel)
            values = {p: getattr(ctrl, p) for p in params}
            pts = c.muscles.control_points(sel)
            n = 0 if pts is None else len(pts)
            fat = getattr(ctrl, "fat", None)
            driven = (
                [{"index": i, "gain": gn} for i, gn in zip(ctrl.current, ctrl.gains)]
                if c.muscles.kind(sel) == "sphincter"
                else None
            )
            # the form is rebuilt only when its shape changes (another kind or point count):
            # clicking through muscles of one kind just refills the values
            psig = (n, tuple(params), fat is not None, driven is not None)
            if psig == getattr(self, "_param_sig", None):
                mp.current_params_for(sel)
                mp.update_values(values, fat, driven)
            else:
                self._param_sig = psig
                mp.show_params(sel, params, values, n, fat=fat, driven=driven)
        else:
            if mp._current or mp.current_name():
                mp.select(None)
            self._param_sig = None
            mp.show_params(None, {}, {})
        self._update_overlay()

    def _update_overlay(self) -> None:
        """Coalesced: many muscle events in one event-loop turn redraw the overlay once."""
        if not self._closed:
            self._overlay_timer.start()

    def flush_overlay(self) -> None:
        if self._overlay_timer.isActive():
            self._overlay_timer.stop()
            self._do_update_overlay()

    def _do_update_overlay(self) -> None:
        c = self.ctl
        if c.muscles is None or c.mesh is None:
            return
        curves, cps = [], []
        for n in (
            c.muscles.names
            if self.act_show_muscles.isChecked()
            else ([c.selected] if c.selected else [])
        ):
            cur = c.muscles.curve_points(n)
            if cur is not None:
                curves.append((n, cur))
            pts = c.muscles.control_points(n)
            if pts is not None:
                cps.append((n, pts))
        pending = c.rest[c.pending] if c.pending else None
        labels = None
        if c.landmark_target is not None and c.mesh.landmarks:
            names = list(c.mesh.landmarks)
            pending = c.rest[[c.mesh.landmarks[n] for n in names]]
            labels = (pending, [n.replace("_", " ") for n in names])  # picked dots are named
        self.viewport.set_overlay(curves, cps, c.selected, pending)
        self.viewport.set_labels(*labels) if labels else self.viewport.set_labels(None, None)
        w = c.muscles.influence(c.selected) if (self.show_influence and c.selected) else None
        self.viewport.set_highlight(w)

    def _fill_sliders(self) -> None:
        c = self.ctl
        # muscle names as the list shows them (one spelling everywhere)
        muscles = [] if c.muscles is None else [(n, n) for n in c.muscles.names]
        self.au_panel.set_targets(c.facs.au_rows(), muscles)
        self.au_panel.set_hint(
            ""
            if muscles
            else "This head has no muscles yet, so the AU sliders and expressions do "
            "nothing: place the muscle template (Muscles ▸ Landmarks) or add muscles."
        )
        self.au_panel.set_expressions(c.facs.expressions())
        self.timeline_panel.set_aus(c.facs.au_rows())
        self._refresh_sliders()

    #: while playing, the sliders (a read-out then) follow at most this often; every frame
    #: repainted a column of sliders. They show the exact values when playback stops.
    PLAY_SLIDERS_S = 0.1

    def _refresh_sliders(self) -> None:
        import time as _time

        if self.ctl.playing:
            now = _time.perf_counter()
            if now - self._sliders_t < self.PLAY_SLIDERS_S:
                return
            self._sliders_t = now
        try:
            self.au_panel.set_values(self.ctl.slider_values(), self.ctl.keyed_targets())
        except Exception:  # noqa: BLE001
            log.exception("slider refresh failed")

    _sliders_t = 0.0

    # ------------------------------------------------------------------ view updates
    def _on_mesh_replaced(self) -> None:
        try:
            self.viewport.set_mesh(self.ctl.mesh, self.ctl.vertices)
            self.lip_panel.head_view.set_mesh(self.ctl.mesh, self.ctl.vertices)
        except Exception as exc:  # noqa: BLE001
            log.exception("cannot show mesh")
            self.show_error(f"cannot show the mesh: {exc}")
        self._update_title()

    #: while the animation plays with the review panel showing, the main view renders every
    #: other frame at most, and at most every this many seconds (the panel's head and video
    #: show every frame): the panel is what a lip review watches, and two software-rendered
    #: views per frame cannot keep a 30 fps video's pace. The main view shows the last frame
    #: when playback stops.
    PLAY_MAIN_VIEW_S = 1 / 12

    def _on_deformed(self) -> None:
        import time as _time

        if self.ctl.vertices is not None:
            if self.live.running and self.lip_panel_shown():
                self.viewport.set_vertices(self.ctl.vertices, render=False)
            elif self.ctl.playing and self.lip_panel_shown():
                now = _time.perf_counter()
                due = not self._play_main_last and (
                    now - self._play_main_t >= self.PLAY_MAIN_VIEW_S
                )
                self._play_main_last = due
                if due:
                    self._play_main_t = now
                self.viewport.set_vertices(self.ctl.vertices, render=False)
                self._update_lip_frame()
                if due:  # after the panel's (its render timer started first): the frame a
                    self.viewport.request_render()  # review watches is on screen first
                return
            else:
                self.viewport.set_vertices(self.ctl.vertices)
            self._update_lip_frame()

    _play_main_t = 0.0
    _play_main_last = False  # the main view rendered the previous playback frame

    def _on_rendered(self, dt: float) -> None:
        self.perf_label.setText(
            f"deform {self.ctl.last_deform_s * 1e3:.1f} ms · render {dt * 1e3:.1f} ms"
        )

    def _on_undo_index(self, _i: int) -> None:
        if self._closed:
            return
        try:
            self._update_title()
        except RuntimeError:  # the stack is being destroyed with the window
            pass

    def _update_title(self) -> None:
        name = self.ctl.path.name if self.ctl.path else "untitled"
        self.setWindowTitle(f"{name}{' *' if self.ctl.modified else ''} — nurbsface")

    CONTROLS = (
        "<b>Viewport</b>: left drag orbits, Shift+left drag or middle drag pans, wheel or right drag "
        "zooms; R resets, 1-4 front / three-quarter / side / mouth.<br>"
        "<b>Picking</b>: with <i>Pick on Skin</i> (P) on, or holding Ctrl, a click on the skin picks "
        "the vertex under the mouse (a point of the muscle being added, or a landmark); a drag that "
        "starts on a control point of the selected muscle slides it over the skin.<br>"
        "<b>Muscles</b>: Linear… / Sphincter… then click the points (bony attachment first), Finish. "
        "Double-click a name to rename it.<br>"
        "<b>Animation</b>: sliders set a pose; K (or ◆) keys it at the playhead. Space plays, "
        "Left/Right step a frame, Home goes to the start. On the timeline: click the ruler to scrub, "
        "drag a key (Shift: its value), Delete removes it, right-click for its interpolation; drag an "
        "AU event bar to move it; Ctrl+wheel zooms, Shift+wheel scrolls.<br>"
        "<b>Lip-sync</b>: File ▸ Import Video analyses the lips in the background; the Lip-sync "
        "review tab shows the video frame with its contour next to the 3D head; Bake makes keyframes; "
        "Live… drives the head from a video at real speed or a camera.<br>"
        "Ctrl+Z / Ctrl+Shift+Z undo and redo every edit."
    )

    def show_controls(self) -> None:
        box = QMessageBox(
            QMessageBox.Information, "Mouse and keys", self.CONTROLS, QMessageBox.Ok, self
        )
        box.setTextFormat(Qt.RichText)
        box.setModal(False)
        box.open()
        self._controls_box = box

    def _clear_old_error(self, _text: str = "") -> None:
        """A later success clears a message (error or note) shown more than a moment ago."""
        import time as _time

        if (
            self.messages.kind in ("error", "info")
            and self.messages.isVisible()
            and _time.monotonic() - getattr(self, "_error_t", 0.0) > 1.0
        ):
            self.messages.hide()

    def show_error(self, text: str) -> None:
        import time as _time

        self._error_t = _time.monotonic()
        log.warning("error shown: %s", text)
        self.messages.show_message(text, "error")
        self.statusBar().showMessage(text, 10000)

    def show_info(self, text: str) -> None:
        import time as _time

        self._error_t = _time.monotonic()
        self.messages.show_message(text, "info")

    # ------------------------------------------------------------------ file menu
    def _ask_path(self, title, flt, save=False, suffix=None) -> str | None:
        if save:
            path, _ = QFileDialog.getSaveFileName(self, title, "", flt)
            if path and suffix and not Path(path).suffix:
                path += suffix
        else:
            path, _ = QFileDialog.getOpenFileName(self, title, "", flt)
        return path or None

    def _maybe_save(self, action: str = "closing") -> bool:
        """True when it is fine to drop the current document (saved, discarded, or not asked).
        Every action that replaces the document (New, Open, Open Recent, Import Mesh, Quit)
        asks here first."""
        if not self.ask_on_close or not self.ctl.modified:
            return True
        r = self.ask_unsaved(action)
        if r == "save":
            return self.file_save()
        return r == "discard"

    def ask_unsaved(self, action: str) -> str:
        """'save' | 'discard' | 'cancel': the unsaved-changes prompt, naming the file."""
        name = self.ctl.path.name if self.ctl.path else "the untitled project"
        box = QMessageBox(
            QMessageBox.Warning,
            "Unsaved changes",
            f"Save the changes to {name} before {action}?",
            QMessageBox.NoButton,
            self,
        )
        box.setInformativeText("Your changes are lost if you don't save them.")
        b_save = box.addButton("&Save", QMessageBox.AcceptRole)
        b_discard = box.addButton("&Don't Save", QMessageBox.DestructiveRole)
        b_cancel = box.addButton("&Cancel", QMessageBox.RejectRole)
        box.setDefaultButton(b_save)
        box.setEscapeButton(b_cancel)
        self._unsaved_box = box
        try:
            box.exec()
        finally:
            self._unsaved_box = None
        clicked = box.clickedButton()
        return "save" if clicked is b_save else "discard" if clicked is b_discard else "cancel"

    def file_new(self) -> None:
        if self._maybe_save("starting a new project"):
            self.ctl.new_document()

    def file_open(self, path: str | None = None) -> bool:
        if not self._maybe_save("opening another project"):
            return False
        path = path or self._ask_path("Open project", PROJECT_FILTER)
        if not path:
            return False
        recover = False
        try:
            from nurbsface.core.project import find_recovery

            auto = find_recovery(path)
        except Exception:  # noqa: BLE001
            auto = None
        if auto is not None:
            recover = self.ask_recover(path, auto)
        proj, missing = self._load_for_relink(path, recover)
        if missing:
            choices = self.ask_relink(Path(path).name, missing)
            if choices is None:
                self.statusBar().showMessage(f"did not open {Path(path).name}", 8000)
                return False
            dropped = self._apply_relink(proj, missing, choices)
            ok = self.ctl.open_project(path, recover=recover, project=proj)
        else:
            dropped = []
            ok = self.ctl.open_project(path, recover=recover)
        if ok:
            self._add_recent(path)
            if recover or missing:
                # recovered or relinked work is not what the file on disk holds: show it as
                # unsaved ("*", asked about on close) until it is saved
                self.ctl.undo_stack.resetClean()
                self._update_title()
            notes = []
            if recover:
                notes.append(
                    f"recovered the unsaved changes of {Path(path).name} from its autosave"
                )
            if missing:
                relinked = [m.label.lower() for m in missing if m.label.lower() not in dropped]
                if relinked:
                    notes.append(f"relinked the {', '.join(relinked)}")
                if dropped:
                    notes.append(
                        f"opened without the {', '.join(dropped)} (not found); "
                        "save to keep the new links"
                    )
                else:
                    notes.append("save to keep the new links")
            if notes:
                self.show_info("; ".join(notes))
        return ok

    # -- moved files
    def _load_for_relink(self, path, recover: bool):
        """(project loaded without checking its files, [MissingFile]) when the project refers to
        files that are not there; (None, []) when all are there or it cannot be read at all (the
        controller's own load then reports the problem)."""
        from nurbsface.core import project as core_project
        from nurbsface.widgets.relinkdialog import MissingFile, find_moved

        try:
            proj = (
                core_project.load_recovery(path, check_files=False)
                if recover
                else core_project.Project.load(path, check_files=False)
            )
        except Exception:  # noqa: BLE001 - reported by ctl.open_project
            return None, []
        folders = [Path(path).parent]
        missing = []

        def check(key, label, p, required, flt):
            if p is not None and isinstance(p, Path) and not p.is_file():
                missing.append(MissingFile(key, label, p, required, flt, find_moved(p, folders)))

        mesh = proj.mesh
        check("mesh", "Mesh", mesh if isinstance(mesh, Path) else None, True, MESH_FILTER)
        check(
            "landmarks",
            "Landmarks",
            proj.landmarks if isinstance(proj.landmarks, Path) else None,
            False,
            "Landmarks (*.json);;All files (*)",
        )
        check("video", "Video", proj.video, False, VIDEO_FILTER)
        lip = proj.timeline.lip_source
        check(
            "lip_track",
            "Lip track",
            lip.path if lip is not None else None,
            False,
            "Lip tracks (*.json);;All files (*)",
        )
        return proj, missing

    def ask_relink(self, name: str, missing) -> dict | None:
        """The relink dialog: {key: Path | None} or None when cancelled."""
        from nurbsface.widgets.relinkdialog import RelinkDialog

        dlg = RelinkDialog(name, missing, self)
        self._relink_dialog = dlg
        try:
            ok = dlg.exec() == RelinkDialog.Accepted
        finally:
            self._relink_dialog = None
            dlg.deleteLater()
        return dict(dlg.choices) if ok else None

    @staticmethod
    def _apply_relink(proj, missing, choices) -> list[str]:
        """Point ``proj`` at the located files; returns the labels of those left out."""
        import dataclasses

        dropped = []
        for m in missing:
            new = choices.get(m.key)
            if new is not None and not Path(new).is_file():
                new = None
            if new is None:
                dropped.append(m.label.lower())
            if m.key == "mesh":
                proj.mesh = Path(new).resolve()
            elif m.key == "landmarks":
                proj.landmarks = None if new is None else Path(new).resolve()
            elif m.key == "video":
                proj.video = None if new is None else Path(new).resolve()
            elif m.key == "lip_track":
                lip = proj.timeline.lip_source
                proj.timeline.set_lip_source(
                    None if new is None else dataclasses.replace(lip, path=Path(new).resolve())
                )
        return dropped

    def ask_recover(self, path, auto) -> bool:
        """Offer the autosave newer than the project (tests replace this)."""
        r = QMessageBox.question(
            self,
            "Recover unsaved changes?",
            f"{Path(path).name} has an autosave newer than the file.\nOpen the autosaved version?",
            QMessageBox.Yes | QMessageBox.No,
        )
        return r == QMessageBox.Yes

    def file_save(self) -> bool:
        if self.ctl.path is None:
            return self.file_save_as()
        return self.ctl.save_project(self.ctl.path)

    def file_save_as(self, path: str | None = None) -> bool:
        path = path or self._ask_path("Save project as", PROJECT_FILTER, save=True, suffix=".nface")
        if not path:
            return False
        ok = self.ctl.save_project(path)
        if ok:
            self._add_recent(path)
        return ok

    # ------------------------------------------------------------------ export
    def export_png(self, path: str | None = None) -> bool:
        """The head as it is now (project render size and view), rendered offscreen to PNG."""
        from nurbsface.core.render import render_png

        path = path or self._ask_path("Export PNG", "PNG images (*.png)", save=True, suffix=".png")
        if not path:
            return False
        rs = self.ctl.project.render
        try:
            render_png(path, self.ctl.mesh, self.ctl.vertices, size=tuple(rs.size), view=rs.view)
        except Exception as exc:  # noqa: BLE001
            self.show_error(f"{path}: cannot export: {exc}")
            return False
        self.statusBar().showMessage(f"wrote {path}", 8000)
        return True

    def export_mp4(self, path: str | None = None) -> bool:
        """Render the timeline to MP4. VTK stays on the GUI thread, so this runs here with a
        progress dialog that keeps the window responsive and can cancel (Cancelled)."""
        from PySide6.QtWidgets import QApplication, QProgressDialog

        from nurbsface.core import export as E
        from nurbsface.core.errors import Cancelled

        path = path or self._ask_path("Export MP4", "MP4 video (*.mp4)", save=True, suffix=".mp4")
        if not path:
            return False
        self.ctl.pause()
        dlg = QProgressDialog("Rendering the animation…", "Cancel", 0, 100, self)
        dlg.setWindowTitle("Export MP4")
        dlg.setMinimumDuration(300)
        dlg.setWindowModality(Qt.WindowModal)
        self._export_dialog = dlg

        def progress(done, total, label=""):
            dlg.setMaximum(max(total, 1))
            dlg.setValue(done)
            dlg.setLabelText(f"{label or 'rendering'} {done}/{total}")
            QApplication.processEvents()
            if dlg.wasCanceled():
                raise Cancelled("export cancelled")

        try:
            E.export_mp4(self.ctl.make_scene(), path, progress=progress, force=True)
        except Cancelled:
            self.statusBar().showMessage("export cancelled", 8000)
            return False
        except Exception as exc:  # noqa: BLE001
            self.show_error(f"{path}: cannot export: {exc}")
            return False
        finally:
            dlg.reset()
            dlg.deleteLater()
            self._export_dialog = None
        self.statusBar().showMessage(f"wrote {path}", 8000)
        return True

    def export_glb(self, path: str | None = None):
        """glTF export in a worker (numpy only); returns the Worker."""
        from nurbsface.core import export as E

        from .workers import Worker, start

        path = path or self._ask_path(
            "Export glTF", "glTF binary (*.glb)", save=True, suffix=".glb"
        )
        if not path:
            return None
        scene = self.ctl.make_scene()
        w = Worker(
            lambda progress: E.export_glb(scene, path, progress=progress, force=True),
            name="glTF export",
        )
        w.signals.finished.connect(lambda res: self.statusBar().showMessage(f"wrote {path}", 8000))
        w.signals.failed.connect(self.show_error)
        w.signals.progress.connect(
            lambda d, t, label: self.statusBar().showMessage(f"glTF export: {label} {d}/{t}")
        )
        self._glb_worker = w
        start(w)
        return w

    def file_import_mesh(self, path: str | None = None) -> bool:
        """Import a mesh as the head of a new project (asks about unsaved work first)."""
        if not self._maybe_save("importing a mesh (it starts a new project)"):
            return False
        path = path or self._ask_path("Import mesh", MESH_FILTER)
        return bool(path) and self.ctl.import_mesh(path)

    def _settings(self) -> QSettings:
        return QSettings(QSettings.defaultFormat(), QSettings.UserScope, "nurbsface", "editor")

    MAX_RECENT = 8

    def recent_files(self) -> list[str]:
        """The Open Recent list, newest first. QSettings returns a one-item list as a plain
        string (INI and native formats): normalise, never iterate over a string's characters."""
        v = self._settings().value("recent")
        if v is None:
            return []
        if isinstance(v, str):
            v = [v]
        out = []
        for p in v if isinstance(v, (list, tuple)) else []:
            if isinstance(p, str) and p and p not in out:
                out.append(p)
        return out[: self.MAX_RECENT]

    def _add_recent(self, path) -> None:
        p = str(Path(path).resolve())
        items = [q for q in self.recent_files() if q != p]
        self._settings().setValue("recent", [p] + items[: self.MAX_RECENT - 1])

    def _fill_recent(self) -> None:
        self.menu_recent.clear()
        items = self.recent_files()
        for i, p in enumerate(items):
            label = f"{Path(p).name}  ({Path(p).parent})"
            label = f"&{i + 1} {label}" if i < 9 else label
            a = self.menu_recent.addAction(label)
            a.setToolTip(p)
            a.setStatusTip(p)
            a.setData(p)
            a.triggered.connect(self._guard(lambda p=p: self.file_open(p)))
        if not items:
            self.menu_recent.addAction("(none)").setEnabled(False)

    def grab_image(self):
        """The window as a QImage, with every viewport's OpenGL picture painted in (screenshots)."""
        from PySide6.QtCore import QPoint
        from PySide6.QtGui import QPainter

        img = self.grab().toImage()
        painter = QPainter(img)
        try:
            for vp in self.findChildren(Viewport):
                if vp.isVisible() and not vp.closed:
                    pos = vp.plotter.mapTo(self, QPoint(0, 0))
                    shot = vp.to_qimage().scaled(vp.plotter.width(), vp.plotter.height())
                    painter.drawImage(pos, shot)
        finally:
            painter.end()
        return img

    # ------------------------------------------------------------------ lifetime
    def closeEvent(self, ev) -> None:  # noqa: N802
        try:
            if not self._maybe_save():
                ev.ignore()
                return
        except Exception:  # noqa: BLE001
            log.exception("close prompt failed")
        self.shutdown()
        super().closeEvent(ev)

    def shutdown(self) -> None:
        """Stop timers and workers, close the viewport(s); idempotent."""
        if self._closed:
            return
        self._closed = True
        from PySide6.QtWidgets import QApplication

        app = QApplication.instance()
        if app is not None:
            app.removeEventFilter(self._keyguard)
        self._overlay_timer.stop()
        self.live.stop()
        self.live.wait()
        self.ctl.shutdown()
        self.lip_panel.shutdown()
        self.viewport.shutdown()


class _WidgetKeysFirst(QObject):
    """The focused slider or spin box gets its own keys (arrows, Home/End, Page Up/Down) before
    the window's one-key shortcuts (Left/Right step frames, Home goes to the start)."""

    KEYS = {
        Qt.Key_Left,
        Qt.Key_Right,
        Qt.Key_Up,
        Qt.Key_Down,
        Qt.Key_Home,
        Qt.Key_End,
        Qt.Key_PageUp,
        Qt.Key_PageDown,
    }

    def eventFilter(self, obj, ev):  # noqa: N802 - Qt API
        try:
            if (
                ev.type() == QEvent.ShortcutOverride
                and ev.key() in self.KEYS
                and not ev.modifiers() & (Qt.ControlModifier | Qt.AltModifier)
                and isinstance(obj, (QAbstractSlider, QAbstractSpinBox))
                and obj.hasFocus()
            ):
                ev.accept()
                return True
        except Exception:  # noqa: BLE001 - never raise into Qt
            pass
        return False


def keyboard_focus_policy(widget) -> None:
    widget.setFocusPolicy(Qt.StrongFocus)
