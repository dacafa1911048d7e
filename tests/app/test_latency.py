"""Editor latency (issue 15) by counting work, never by timing it: one render per user action,
only the views that changed, the review video decoded ahead of the playhead, the main view
rendering every other frame while the review panel plays."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QPoint, Qt

from tests.conftest import shared_file


def _recull_pending(view) -> bool:
    """The panel's view is waiting to be culled again for its new shape (after a resize)."""
    t = view.__dict__.get("_recull_timer")
    return t is not None and t.isActive()


def _settle(qtbot, window):
    """Let the coalescing timers fire."""
    qtbot.waitUntil(
        lambda: (
            not (
                window.ctl._deform_timer.isActive()
                or window.viewport._timer.isActive()
                or window.lip_panel.head_view._timer.isActive()
                or window._overlay_timer.isActive()
                or _recull_pending(window.lip_panel.head_view)
            )
        ),
        timeout=5000,
    )
    qtbot.wait(20)


def test_expression_and_muscle_clicks_render_the_main_view_once(window, qtbot):
    vp, hv = window.viewport, window.lip_panel.head_view
    window.dock_aus.raise_()
    _settle(qtbot, window)
    for name, button in list(window.au_panel.expression_buttons.items())[:3]:
        r0, h0 = vp.render_count, hv.render_count
        qtbot.mouseClick(button, Qt.LeftButton)
        _settle(qtbot, window)
        assert vp.render_count - r0 == 1, name
        assert hv.render_count == h0  # the review panel is a hidden tab: it never renders
    lw = window.muscle_panel.list
    for row in (2, 9, 4):
        it = lw.item(row)
        lw.scrollToItem(it)
        _settle(qtbot, window)
        r0 = vp.render_count
        qtbot.mouseClick(
            lw.viewport(), Qt.LeftButton, Qt.NoModifier, lw.visualItemRect(it).center()
        )
        _settle(qtbot, window)
        assert window.ctl.selected == it.data(Qt.UserRole)
        assert vp.render_count - r0 == 1
    # clicking the selected row again changes nothing: no render at all
    r0 = vp.render_count
    qtbot.mouseClick(lw.viewport(), Qt.LeftButton, Qt.NoModifier, lw.visualItemRect(it).center())
    _settle(qtbot, window)
    assert vp.render_count == r0


def test_muscle_curves_are_cached_until_the_muscle_changes(window):
    ctl = window.ctl
    name = ctl.muscles.names[0]
    a = ctl.muscles.curve_points(name)
    assert ctl.muscles.curve_points(name) is a  # a selection change re-uses it
    pts = ctl.muscles.control_points(name)
    vid = int(np.argmin(np.linalg.norm(ctl.rest - (pts[1] + [0.0, 3.0, 0.0]), axis=1)))
    ctl.move_control_point(name, 1, vid)
    b = ctl.muscles.curve_points(name)
    assert b is not a and not np.allclose(a, b)


def _import(window, qtbot):
    video = shared_file("video/single_face.mp4")
    assert window.file_import_video(str(video))
    qtbot.waitUntil(lambda: not window.ctl.lip.busy, timeout=60000)
    assert window.ctl.lip.track is not None
    window.dock_lips.show()
    window.dock_lips.raise_()
    qtbot.waitUntil(window.lip_panel_shown, timeout=5000)
    _settle(qtbot, window)


def test_review_scrub_renders_each_view_once_from_prefetched_frames(window, qtbot):
    _import(window, qtbot)
    ctl, lp = window.ctl, window.lip_panel
    frames = ctl.lip.frames
    n = len(ctl.lip.track.frames)
    assert frames.wait_prefetched(n - 1, timeout=20)  # a short clip is decoded whole, in order
    vp, hv = window.viewport, lp.head_view
    seeks = frames.seeks
    for f in (5, 40, 17, 63):
        r0, h0 = vp.render_count, hv.render_count
        qtbot.mouseClick(lp.plot, Qt.LeftButton, Qt.NoModifier, QPoint(round(lp.plot._x(f)), 20))
        _settle(qtbot, window)
        assert window.lip_frame_shown == f
        assert (vp.render_count - r0, hv.render_count - h0) == (1, 1)
    assert frames.seeks == seeks  # every frame came from the decoding thread


def test_a_scrub_shows_the_coarse_head_then_the_full_head_once_the_playhead_rests(window, qtbot):
    _import(window, qtbot)
    ctl, lp = window.ctl, window.lip_panel
    vp = window.viewport
    assert not vp.lod_active
    refined = []
    vp.refined.connect(lambda: refined.append(ctl.time))
    for f in (5, 40, 17):  # clicks faster than REFINE_MS: the coarse head throughout
        qtbot.mouseClick(lp.plot, Qt.LeftButton, Qt.NoModifier, QPoint(round(lp.plot._x(f)), 20))
        _settle(qtbot, window)
        assert window.lip_frame_shown == f
        assert vp.lod_active and vp.refine_pending
        assert not vp.head.actor.GetVisibility()
    r0 = vp.render_count
    # the playhead rests: the full head comes back once, with the last scrub's pose
    qtbot.waitUntil(lambda: not vp.lod_active, timeout=5 * vp.REFINE_MS)
    _settle(qtbot, window)
    assert len(refined) == 1 and vp.render_count - r0 == 1
    assert vp.head.actor.GetVisibility()
    np.testing.assert_allclose(vp.vertices, ctl.vertices)
    # an arrow key steps a frame the same way
    window.activateWindow()
    vp.plotter.setFocus(Qt.OtherFocusReason)
    qtbot.waitUntil(lambda: vp.plotter.hasFocus(), timeout=3000)
    t0 = ctl.time
    qtbot.keyClick(vp.plotter, Qt.Key_Right)
    _settle(qtbot, window)
    assert ctl.time > t0 and vp.lod_active
    vp.refine_now()  # a click on the skin (a pick) ends the wait at once
    _settle(qtbot, window)
    assert not vp.lod_active and len(refined) == 2
    np.testing.assert_allclose(vp.vertices, ctl.vertices)


def test_review_playback_renders_the_panel_every_frame_and_the_main_view_every_other(window, qtbot):
    _import(window, qtbot)
    ctl = window.ctl
    vp, hv = window.viewport, window.lip_panel.head_view
    ctl.play()
    ctl._play_timer.stop()  # the frames are stepped here, not by the wall clock
    assert vp.lod_active and hv.lod_active
    _settle(qtbot, window)  # the switch to the coarse heads renders once
    r0, h0 = vp.render_count, hv.render_count
    k = 12
    for i in range(1, k + 1):
        ctl.set_time(i / ctl.timeline.fps)
        _settle(qtbot, window)
    main, panel = vp.render_count - r0, hv.render_count - h0
    assert panel == k
    assert 1 <= main <= (k + 1) // 2
    ctl.pause()
    _settle(qtbot, window)
    # stopped: both views show the last frame, at full detail unless the panel's view is too
    # small for it (TRIS_PER_PIXEL)
    assert not vp.lod_active and hv.lod_active == hv._too_small()
    np.testing.assert_allclose(vp.vertices, ctl.vertices)
    np.testing.assert_allclose(hv.vertices, ctl.vertices)


def test_frame_source_decodes_ahead_of_the_playhead_within_its_budget():
    from nurbsface.app.editor.lipreview import FrameSource
    from nurbsface.core.video import open_frames

    path = shared_file("video/single_face.mp4")
    with open_frames(path) as rd:
        ref = [rd.read() for _ in range(72)]
    frame_bytes = ref[0].nbytes
    fs = FrameSource(path, budget_bytes=20 * frame_bytes)  # room for 20 of the 72 frames
    try:
        fs.hint(40)  # the window: a quarter of the budget before the playhead, the rest after
        assert fs.wait_prefetched(54, timeout=20)  # from the playhead on...
        assert fs.wait_prefetched(35, timeout=20)  # ...then a little before it
        assert not any(fs.prefetched(i) for i in (5, 34, 55, 70))  # nothing past the budget
        for i in (40, 47, 54):
            np.testing.assert_array_equal(fs.get(i), ref[i])
        assert fs.seeks == 0
        np.testing.assert_array_equal(fs.get(3), ref[3])  # not decoded yet: read on demand
        assert fs.seeks == 1
    finally:
        fs.close()
    assert not fs._thread.is_alive()


def test_the_coarse_head_keeps_an_open_mouth_open(window, qtbot):
    """Playback and slider drags show a coarse head: it must keep the mouth's opening (vertex
    clustering merged the closed rest lips, and an open mouth played as a closed slab)."""
    ctl, vp = window.ctl, window.viewport
    ctl.apply_expression("surprise")
    ctl.flush()
    vp.set_preset("mouth")
    full = vp.screenshot().astype(int)
    vp.set_lod(True)
    coarse = vp.screenshot().astype(int)
    vp.set_lod(False)
    assert vp._lod[0].n_cells < 0.45 * ctl.mesh.n_faces
    # the coarse head's points are mesh vertices (they follow the deformation by index)
    np.testing.assert_allclose(np.asarray(vp._lod[0].points), ctl.vertices[vp._lod[2]])
    differ = (np.abs(full - coarse).max(axis=2) > 40).mean()
    assert differ < 0.06, differ
    # the teeth show between the lips in both (bright, greyish-white pixels; skin is redder)
    teeth = [((img.min(axis=2) > 150) & (np.ptp(img, axis=2) < 45)).sum() for img in (full, coarse)]
    assert teeth[0] > 200 and teeth[1] > 0.5 * teeth[0], teeth


def test_playing_hides_the_muscle_overlay_and_stopping_brings_it_back(window, qtbot):
    vp = window.viewport
    window.ctl.select_muscle(window.ctl.muscles.names[0])
    window.flush_overlay()
    shown = {n for n, a in vp._overlay_actor_map.items() if a.GetVisibility()}
    assert {"curves", "cps", "curve_sel", "cps_sel"} <= shown
    window.ctl.play()
    assert not any(a.GetVisibility() for a in vp._overlay_actor_map.values())
    window.ctl.select_muscle(window.ctl.muscles.names[1])  # an overlay update while playing
    window.flush_overlay()
    assert not any(a.GetVisibility() for a in vp._overlay_actor_map.values())
    window.ctl.pause()
    assert {n for n, a in vp._overlay_actor_map.items() if a.GetVisibility()} == shown


def test_the_playhead_at_the_end_shows_the_videos_last_frame(window, qtbot):
    """A 72-frame clip at 30 fps is 2.40 s: the playhead's end (2.40 s, "frame 72") shows the
    last video frame, not "no video frame here"."""
    _import(window, qtbot)
    ctl = window.ctl
    n = len(ctl.lip.track.frames)
    ctl.set_time(ctl.timeline.duration)
    ctl.flush()
    _settle(qtbot, window)
    assert window.lip_frame_shown == n - 1
    assert window.lip_panel.video_view.image is not None


def test_playback_frames_do_not_lay_the_window_out_again(window, qtbot):
    """The per-frame texts (the time, the fidelity, the render read-out) have fixed sizes: a
    label whose size could change asked the whole window for a new layout every frame."""
    from PySide6.QtCore import QEvent, QObject
    from PySide6.QtWidgets import QApplication, QDockWidget, QMainWindow

    _import(window, qtbot)
    ctl = window.ctl
    seen = []

    class Count(QObject):
        def eventFilter(self, obj, ev):  # noqa: N802
            if ev.type() == QEvent.LayoutRequest and isinstance(obj, (QMainWindow, QDockWidget)):
                seen.append(type(obj).__name__)
            return False

    ctl.play()
    ctl._play_timer.stop()
    _settle(qtbot, window)
    f = Count()
    QApplication.instance().installEventFilter(f)
    try:
        for i in range(1, 11):
            ctl.set_time(i / ctl.timeline.fps)
            _settle(qtbot, window)
    finally:
        QApplication.instance().removeEventFilter(f)
        ctl.pause()
    assert window.lip_frame_shown == 10
    assert len(seen) <= 1, seen


def test_the_coarse_head_replaces_every_material_and_takes_the_main_views_normals(window, qtbot):
    """The review panel's small view shows the coarse head: it draws every material itself
    (the full teeth and eyes stayed drawn under it, frozen at an old pose) and, when the main
    view shows the same vertices at full detail, takes its normals instead of a second pass."""
    _import(window, qtbot)
    ctl, vp, hv = window.ctl, window.viewport, window.lip_panel.head_view
    assert hv.lod_active and not vp.lod_active
    kinds = {
        n for n, a in hv.plotter.actors.items() if n.startswith("head_lod") and a.GetVisibility()
    }
    assert {"head_lod", "head_lod_teeth", "head_lod_eyes"} <= kinds
    full = [hv.head.actor, *hv.head.parts.values()]
    assert not any(a.GetVisibility() for a in full)
    shared = hv.lod_shared_normals
    ctl.apply_expression("surprise")
    _settle(qtbot, window)
    assert hv.lod_shared_normals == shared + 1
    poly, _actor, idx, _n = hv._lod
    want = vp.normals_for(ctl.vertices)[hv._used][idx]
    np.testing.assert_allclose(np.asarray(poly.point_data["Normals"]), want, atol=1e-6)
    for piece, _a, sub in hv._lod_pieces:  # every piece follows the new vertices
        np.testing.assert_allclose(np.asarray(piece.points), ctl.vertices[hv._used][idx][sub])
    # playing: the main view is coarse too (no full normals to share); the panel's own
    ctl.play()
    ctl._play_timer.stop()
    ctl.set_time(0.5)
    _settle(qtbot, window)
    assert hv.lod_shared_normals == shared + 1
    np.testing.assert_allclose(
        np.asarray(poly.point_data["Normals"]), _n(np.asarray(poly.points)), atol=1e-5
    )
    ctl.pause()


def test_a_drag_across_the_lip_plot_shows_the_coarse_head_until_the_playhead_rests(window, qtbot):
    from PySide6.QtCore import QEvent, QPointF
    from PySide6.QtGui import QMouseEvent
    from PySide6.QtWidgets import QApplication

    _import(window, qtbot)
    ctl, lp = window.ctl, window.lip_panel
    vp, hv, plot = window.viewport, lp.head_view, lp.plot
    y = plot.height() // 2
    qtbot.mousePress(plot, Qt.LeftButton, Qt.NoModifier, QPoint(round(plot._x(4)), y))
    _settle(qtbot, window)
    assert window.lip_frame_shown == 4 and vp.lod_active  # a press is a scrub: coarse head
    for f in (9, 15, 22):
        r0, h0 = vp.render_count, hv.render_count
        p = QPointF(plot._x(f), y)
        QApplication.sendEvent(
            plot,
            QMouseEvent(
                QEvent.MouseMove, p, plot.mapToGlobal(p), Qt.NoButton, Qt.LeftButton, Qt.NoModifier
            ),
        )
        _settle(qtbot, window)
        assert window.lip_frame_shown == f and vp.lod_active
        # one render of each view per move (the first move's switch to the coarse head is
        # coalesced with its frame)
        assert (vp.render_count - r0, hv.render_count - h0) == (1, 1)
        np.testing.assert_allclose(vp.vertices, ctl.vertices)
    r0, h0 = vp.render_count, hv.render_count
    qtbot.mouseRelease(plot, Qt.LeftButton, Qt.NoModifier, QPoint(round(plot._x(22)), y))
    _settle(qtbot, window)
    # the release renders nothing; the full head comes back once the playhead has rested
    assert vp.lod_active and (vp.render_count - r0, hv.render_count - h0) == (0, 0)
    qtbot.waitUntil(lambda: not vp.lod_active, timeout=5 * vp.REFINE_MS)
    _settle(qtbot, window)
    assert (vp.render_count - r0, hv.render_count - h0) == (1, 1)
    np.testing.assert_allclose(np.asarray(vp.head.poly.points), ctl.vertices)
    # the panel's coarse head has the full head's normals again
    poly, _a, idx, _n = hv._lod
    want = vp.normals_for(ctl.vertices)[hv._used][idx]
    np.testing.assert_allclose(np.asarray(poly.point_data["Normals"]), want, atol=1e-6)


def test_playback_steps_the_playhead_frame_by_frame_at_the_wall_clocks_pace(window, qtbot):
    """Each timeline frame the wall clock enters is shown once, on the frame grid from where
    play started; the timer ticks at twice the frame rate so that a late frame does not cost
    the next one."""
    ctl = window.ctl
    ctl.set_duration(3.0)
    ctl.set_time(0.1)
    fps = ctl.timeline.fps
    t0 = ctl.time
    shown = []
    ctl.timeChanged.connect(shown.append)
    ctl.play()
    assert ctl._play_timer.interval() == int(500 / fps)
    qtbot.wait(600)
    ctl.pause()
    ctl.timeChanged.disconnect(shown.append)
    k = np.round((np.asarray(shown) - t0) * fps, 6)
    assert len(k) >= 3
    np.testing.assert_allclose(k, np.round(k))  # on the grid
    assert k[0] >= 1 and np.all(np.diff(k) >= 1)  # each frame once, in order


def test_the_panels_view_is_culled_for_its_own_shape_and_again_when_it_changes(window, qtbot):
    """The panel's fixed camera draws only what it can see in its own (narrow) picture; a
    wider panel is culled again once the resizing stops, keeping the pose."""
    _import(window, qtbot)
    ctl, lp = window.ctl, window.lip_panel
    hv = lp.head_view
    w, h = hv.plotter.width(), hv.plotter.height()
    assert hv._culled_size == (w, h)
    narrow = hv.mesh.n_faces
    ctl.apply_expression("surprise")
    _settle(qtbot, window)
    total = sum(lp.split.sizes())
    lp.split.setSizes([total // 4, total - total // 4])
    qtbot.wait(hv.RECULL_MS + 200)
    qtbot.waitUntil(
        lambda: hv._culled_size == (hv.plotter.width(), hv.plotter.height()), timeout=3000
    )
    assert hv.plotter.width() > 1.2 * w
    from nurbsface.core import render as r

    mesh = ctl.mesh
    cam = r.view_camera(mesh, hv._view)
    for size in ((w, h), (hv.plotter.width(), hv.plotter.height())):
        _used, want = r.visible_subset(mesh, cam, size, hv.CULL_MARGIN)
        if size == (w, h):
            assert narrow == len(want)
        else:
            assert hv.mesh.n_faces == len(want)
    np.testing.assert_allclose(hv.vertices, ctl.vertices)
    job = hv._lod_job
    if job is not None:
        job[1].join(30)


def test_a_playback_frame_renders_the_panel_before_the_main_view(window, qtbot):
    _import(window, qtbot)
    ctl = window.ctl
    vp, hv = window.viewport, window.lip_panel.head_view
    ctl.play()
    ctl._play_timer.stop()
    _settle(qtbot, window)
    order = []
    vp.rendered.connect(lambda _dt: order.append("main"))
    hv.rendered.connect(lambda _dt: order.append("panel"))
    frames = []
    for i in range(1, 9):
        order.clear()
        window._play_main_t = 0.0  # the main view is due by the clock at every other frame
        ctl.set_time(i / ctl.timeline.fps)
        _settle(qtbot, window)
        frames.append(list(order))
    ctl.pause()
    both = [f for f in frames if "main" in f]
    assert both and all(f == ["panel", "main"] for f in both), frames


def test_playing_with_the_review_panel_the_timeline_label_shows_the_panels_frame(window, qtbot):
    """The timeline's label and playhead change when the panel shows the frame (painted with
    the video frame and right after the panel's head), not a deformation earlier."""
    import re

    _import(window, qtbot)
    ctl = window.ctl
    lbl = window.timeline_panel.time_label
    hv = window.lip_panel.head_view
    painted = []  # (label's frame, panel's frame) at each paint of the label
    orig = type(lbl).paintEvent

    def paint(ev):
        painted.append((int(re.search(r"\(f(\d+)\)", lbl.text()).group(1)), window.lip_frame_shown))
        return orig(lbl, ev)

    lbl.paintEvent = paint
    rendered = []
    hv.rendered.connect(lambda _dt: rendered.append(window.lip_frame_shown))
    ctl.play()
    ctl._play_timer.stop()  # frames stepped here, not by the wall clock
    _settle(qtbot, window)
    before = lbl.text()
    for i in range(1, 9):
        ctl.set_time(i / ctl.timeline.fps)
        assert lbl.text() == before  # not yet: the panel has not shown frame i
        _settle(qtbot, window)
        assert window.lip_frame_shown == i and f"(f{i})" in lbl.text()
        assert rendered[-1] == i  # the panel's head was rendered with the frame
        before = lbl.text()
    ctl.pause()
    _settle(qtbot, window)
    del lbl.paintEvent
    assert painted and all(a == b for a, b in painted if b is not None and b > 0)
