"""The timeline dock: keyframes from the sliders, scrubbing, dragging, playback, undo."""

from __future__ import annotations

import time

import numpy as np
from PySide6.QtCore import QPoint, QPointF, Qt
from PySide6.QtTest import QTest


def _key_au(window, au, t, value):
    ctl = window.ctl
    ctl.set_time(t)
    row = window.au_panel.rows[("au", au)]
    row.slider.setValue(int(value * 1000))
    row.key.click()


def test_au_keyframe_then_playhead_matches_the_core_timeline(window):
    ctl = window.ctl
    _key_au(window, "12", 0.0, 0.0)
    _key_au(window, "12", 1.0, 0.8)
    tr = ctl.timeline.find_track("au", "12")
    assert [(k.time, k.value) for k in tr.keys] == [(0.0, 0.0), (1.0, 0.8)]
    assert not ctl.overrides  # the key took over the slider value
    # move the playhead by clicking on the timeline's ruler
    view = window.timeline_panel.view
    view.fit()
    x = view.t_to_x(0.52)
    QTest.mouseClick(view, Qt.LeftButton, Qt.NoModifier, QPoint(round(x), 10))
    t = ctl.time
    assert (
        abs(t - 0.52) < 1.5 / ctl.timeline.fps
        and abs(t * ctl.timeline.fps - round(t * ctl.timeline.fps)) < 1e-9
    )
    ctl.flush()
    # the core timeline's evaluation at that time...
    ev = ctl.timeline.evaluate(t, ctl.au_to_muscles)
    assert 0.0 < ev["au"]["12"] < 0.8
    expected = ctl.muscles.muscle_set.deform(ev["muscle"])
    assert np.allclose(ctl.vertices, expected)
    # ... and the same through the FACS table's own (scalar) mapping
    acts = ctl.facs.table.activations({"12": ev["au"]["12"]}, known=ctl.muscles.names)
    assert np.allclose(ctl.vertices, ctl.muscles.muscle_set.deform(acts))
    # the slider shows the animated value
    assert abs(window.au_panel.rows[("au", "12")].value() - ev["au"]["12"]) < 2e-3
    # undo the second key: the mesh at t is the rest shape again
    ctl.undo_stack.undo()
    ctl.flush()
    assert np.allclose(ctl.vertices, ctl.rest)


def test_drag_delete_and_interpolation_of_a_key(window, qtbot):
    ctl = window.ctl
    _key_au(window, "1", 1.0, 0.6)
    window._on_timeline_changed()
    view = window.timeline_panel.view
    view.fit()
    pos = view.key_pos(0, 1.0, 0.6)
    target_x = view.t_to_x(2.0)
    n = ctl.undo_stack.count()
    QTest.mousePress(view, Qt.LeftButton, Qt.NoModifier, pos.toPoint())
    for f in (0.25, 0.5, 1.0):
        QTest.mouseMove(view, QPoint(round(pos.x() + f * (target_x - pos.x())), round(pos.y())))
    QTest.mouseRelease(view, Qt.LeftButton, Qt.NoModifier, QPoint(round(target_x), round(pos.y())))
    tr = ctl.timeline.find_track("au", "1")
    assert [k.time for k in tr.keys] == [0.0, 2.0]  # a new track starts from rest at 0 s
    assert ctl.undo_stack.count() == n + 1  # one drag, one undo step
    ctl.set_interp("au", "1", 2.0, "constant")
    assert tr.keys[1].interp == "constant"
    view.selected = ("au", "1", 2.0)
    view.setFocus()
    QTest.keyClick(view, Qt.Key_Delete)
    assert [k.time for k in tr.keys] == [0.0]
    ctl.undo_stack.undo()
    ctl.undo_stack.undo()
    ctl.undo_stack.undo()
    assert [(k.time, k.value) for k in tr.keys] == [(0.0, 0.0), (1.0, 0.6)]


def test_events_expression_key_pose_and_playback(window, qtbot):
    ctl = window.ctl
    window.au_panel.expression_buttons["surprise"].click()
    window.timeline_panel.btn_key.click()
    keyed = {tr.target for tr in ctl.timeline.tracks}
    assert set(ctl.facs.expression("surprise")) <= keyed
    ctl.set_time(0.4)
    window.timeline_panel.event_au.setCurrentIndex(window.timeline_panel.event_au.findData("4"))
    window.timeline_panel.btn_event.click()
    assert ctl.timeline.events[0].au == "4" and ctl.timeline.events[0].start == 0.4
    assert any(r.kind == "event" for r in window.timeline_rows())
    # drag the event bar by 0.4 s: one undo step; then delete it
    window._on_timeline_changed()
    view = window.timeline_panel.view
    row = next(i for i, r in enumerate(view.rows) if r.kind == "event")
    y = round(view.row_rect(row).center().y())
    x0 = view.t_to_x(0.6)
    n = ctl.undo_stack.count()
    QTest.mousePress(view, Qt.LeftButton, Qt.NoModifier, QPoint(round(x0), y))
    QTest.mouseMove(view, QPoint(round(x0 + 0.2 * view.px_per_s), y))
    QTest.mouseMove(view, QPoint(round(x0 + 0.4 * view.px_per_s), y))
    QTest.mouseRelease(
        view, Qt.LeftButton, Qt.NoModifier, QPoint(round(x0 + 0.4 * view.px_per_s), y)
    )
    assert abs(ctl.timeline.events[0].start - 0.8) < 1.01 / ctl.timeline.fps
    assert ctl.undo_stack.count() == n + 1
    ctl.undo_stack.undo()
    assert ctl.timeline.events[0].start == 0.4
    # frame steps
    window.act_next.trigger()
    assert abs(ctl.time - (0.4 + 1 / ctl.timeline.fps)) < 1e-9
    window.act_prev.trigger()
    assert abs(ctl.time - 0.4) < 1e-9
    # play at real speed, the head follows
    ctl.set_duration(1.2)
    ctl.set_time(0.0)
    # Load-independent (issue 15): the wall clock drives the playhead, so a loaded machine shows
    # fewer frames but never plays faster than real time, never goes backwards, and ends on the
    # last frame; how many frames a given wall time renders is a benchmark, not a test.
    renders = window.viewport.render_count
    shown: list[float] = []
    ctl.timeChanged.connect(shown.append)
    t0 = time.perf_counter()
    window.act_play.trigger()
    assert ctl.playing
    qtbot.waitUntil(lambda: not ctl.playing, timeout=60000)
    wall = time.perf_counter() - t0
    ctl.timeChanged.disconnect(shown.append)
    assert wall >= 1.2 - 2 / ctl.timeline.fps  # not faster than real time
    last = 29 / ctl.timeline.fps  # the last of the 1.2 s timeline's 30 frames (0-29)
    assert ctl.time == ctl.last_time == last and shown and shown[-1] == last
    assert all(b > a for a, b in zip(shown, shown[1:])), "the playhead went backwards"
    qtbot.waitUntil(lambda: window.viewport.render_count > renders, timeout=10000)
    ctl.flush()  # the last tick's deformation is coalesced: the head shows the last frame
    assert np.allclose(window.viewport.vertices, ctl.vertices_at(last), atol=1e-4)


# --------------------------------------------------------------------------- AU event handles
def _event_view(window):
    """The view after one AU 4 event at 0.4 s (0.4, 0.65, 1.15, 1.5, intensity 1)."""
    ctl = window.ctl
    ctl.set_time(0.4)
    assert ctl.add_event("4")
    view = window.timeline_panel.view
    view.fit()
    row = next(i for i, r in enumerate(view.rows) if r.kind == "event")
    return ctl, view, row


def _drag(view, start: QPointF, end: QPointF, steps: int = 4, mods=Qt.NoModifier):
    """A mouse drag through the widget's own coordinates, in ``steps`` moves."""
    QTest.mousePress(view, Qt.LeftButton, mods, start.toPoint())
    for k in range(1, steps + 1):
        f = k / steps
        QTest.mouseMove(
            view,
            QPoint(
                round(start.x() + f * (end.x() - start.x())),
                round(start.y() + f * (end.y() - start.y())),
            ),
        )
    QTest.mouseRelease(view, Qt.LeftButton, mods, end.toPoint())


def _times(ev):
    return (ev.start, ev.apex_start, ev.apex_end, ev.end, ev.intensity)


def test_drag_the_apex_start_handle_alone_one_undo_step(window):
    ctl, view, row = _event_view(window)
    before = _times(ctl.timeline.events[0])
    assert before == (0.4, 0.65, 1.15, 1.5, 1.0)
    fps = ctl.timeline.fps
    p = view.event_points(row, view.rows[row].events[0])["apex_start"]
    assert view.event_hit(p)[2] == "apex_start"
    n = ctl.undo_stack.count()
    _drag(view, p, QPointF(view.t_to_x(0.85), p.y()))
    after = _times(ctl.timeline.events[0])
    assert abs(after[1] - 0.85) < 1.01 / fps and abs(after[1] * fps - round(after[1] * fps)) < 1e-9
    assert after[:1] + after[2:] == before[:1] + before[2:]  # only apex_start moved
    assert ctl.undo_stack.count() == n + 1  # four mouse moves, one undo step
    assert view.selected_event == 0
    assert "apex 0.8" in window.statusBar().currentMessage()  # the values while dragging
    ctl.undo_stack.undo()
    assert _times(ctl.timeline.events[0]) == before


def test_handles_are_clamped_by_their_neighbours(window):
    ctl, view, row = _event_view(window)
    before = _times(ctl.timeline.events[0])
    n = ctl.undo_stack.count()
    # apex_start dragged far right, past apex_end and end: stops at apex_end
    p = view.event_points(row, view.rows[row].events[0])["apex_start"]
    _drag(view, p, QPointF(view.t_to_x(2.4), p.y()), steps=6)
    s, a0, a1, e, i = _times(ctl.timeline.events[0])
    assert (s, a1, e, i) == (0.4, 1.15, 1.5, 1.0) and a0 == a1
    assert ctl.undo_stack.count() == n + 1
    # now apex_start == apex_end: a press right of that point takes apex_end; dragged left past
    # start it stops at apex_start (its left neighbour), which stays
    bar = view.rows[row].events[0]
    q = view.event_points(row, bar)["apex_end"]
    hit = view.event_hit(QPointF(q.x() + 2, q.y()))
    assert hit[2] == "apex_end"
    _drag(view, QPointF(q.x() + 2, q.y()), QPointF(view.t_to_x(0.0), q.y()))
    assert _times(ctl.timeline.events[0]) == (0.4, 1.15, 1.15, 1.5, 1.0)  # clamped: no change
    # end dragged left past everything: stops at apex_end; start dragged left stops at 0
    q = view.event_points(row, view.rows[row].events[0])["end"]
    _drag(view, q, QPointF(view.t_to_x(0.1), q.y()))
    assert _times(ctl.timeline.events[0]) == (0.4, 1.15, 1.15, 1.15, 1.0)
    q = view.event_points(row, view.rows[row].events[0])["start"]
    _drag(view, q, QPointF(view.t_to_x(0.0) - 80, q.y()))
    assert _times(ctl.timeline.events[0]) == (0.0, 1.15, 1.15, 1.15, 1.0)
    assert ctl.undo_stack.count() == n + 3  # the no-op drag left no step
    for _ in range(3):
        ctl.undo_stack.undo()
    assert _times(ctl.timeline.events[0]) == before


def test_intensity_by_the_plateau_edge_or_shift_and_the_event_dialog(window):
    ctl, view, row = _event_view(window)
    pts = view.event_points(row, view.rows[row].events[0])
    top = pts["intensity"]
    assert view.event_hit(top)[2] == "intensity"
    n = ctl.undo_stack.count()
    _drag(view, top, QPointF(top.x(), top.y() + 9))  # 9 px of the row's 18 px range: half
    assert _times(ctl.timeline.events[0]) == (0.4, 0.65, 1.15, 1.5, 0.5)
    assert ctl.undo_stack.count() == n + 1
    # Shift + drag on the bar's body: intensity too (the times stay)
    body = QPointF(view.t_to_x(1.3), view.row_rect(row).bottom() - 5)
    assert view.event_hit(body)[2] == "move"
    _drag(view, body, QPointF(body.x() + 40, body.y() - 9), mods=Qt.ShiftModifier)
    assert _times(ctl.timeline.events[0]) == (0.4, 0.65, 1.15, 1.5, 1.0)
    ctl.undo_stack.undo()
    ctl.undo_stack.undo()
    assert ctl.timeline.events[0].intensity == 1.0 and ctl.undo_stack.index() == n
    # a double-click opens the dialog with the five numbers (one undo step on OK)
    bar = view.rows[row].events[0]
    c = view.event_points(row, bar)["intensity"]
    QTest.mouseDClick(view, Qt.LeftButton, Qt.NoModifier, QPoint(round(c.x()), round(c.y()) + 6))
    dlg = view.event_dialog
    assert dlg is not None and dlg.isVisible()
    b = dlg.boxes
    b[1].setValue(5.0)  # past apex_end: bounded by its neighbour
    assert b[1].value() == 1.15
    b[3].setValue(2.0)
    b[2].setValue(1.6)
    b[1].setValue(0.8)
    b[4].setValue(0.7)
    n = ctl.undo_stack.index()
    dlg.accept()
    assert _times(ctl.timeline.events[0]) == (0.4, 0.8, 1.6, 2.0, 0.7)
    assert ctl.undo_stack.index() == n + 1 == ctl.undo_stack.count()
    ctl.undo_stack.undo()
    assert _times(ctl.timeline.events[0]) == (0.4, 0.65, 1.15, 1.5, 1.0)


# --------------------------------------------------------------------------- lip offset
def _synthetic_lip_source():
    """A 2 s, 25 fps lip track: mouth closed, opening wide over 0.8..1.2 s."""
    from nurbsface.core.lips.track import LipFrame, LipTrack
    from nurbsface.core.timeline import LipSource

    frames = []
    for i in range(50):
        o = 1.0 if 20 <= i < 30 else 0.0
        frames.append(
            LipFrame(
                i,
                i / 25,
                True,
                w=60.0,
                h1=12.0,
                h2=14 + 6 * o,
                x_off=0.0,
                delta=0.0,
                skew=0.0,
                angle_deg=0.0,
                center=(320.0, 300.0),
                gap=18 * o,
                confidence=0.9,
            )
        )
    return LipSource(data=LipTrack("synthetic.mp4", 25.0, (640, 480), frames).to_dict())


def test_lip_offset_control_is_an_undoable_edit_the_head_follows(window):
    from nurbsface.core.commands import SetLipSource

    ctl = window.ctl
    box = window.timeline_panel.lip_offset
    assert not box.isEnabled()  # no lip track yet
    ctl.push(SetLipSource(ctl.timeline, _synthetic_lip_source()))
    assert ctl.lip.result is not None and box.isEnabled() and box.value() == 0.0
    assert abs(box.singleStep() - 1 / ctl.timeline.fps) < 1e-12  # one frame
    ctl.set_time(0.2)
    ctl.flush()
    closed = ctl.vertices.copy()
    assert ctl.lip.frame_index(0.2) == 5
    n = ctl.undo_stack.count()
    box.setFocus()
    box.stepBy(1)  # one frame, then typed: one merged undo step
    assert abs(ctl.timeline.lip_source.offset - 1 / ctl.timeline.fps) < 1e-9
    box.setValue(0.8)
    box.editingFinished.emit()
    assert ctl.timeline.lip_source.offset == 0.8
    assert ctl.undo_stack.count() == n + 1
    # the head and the lip panel follow: at 0.2 s the track is at 1.0 s, mouth open
    ctl.flush()
    assert ctl.lip.frame_index(0.2) == 25
    assert np.abs(ctl.vertices - closed).max() > 1e-3
    assert np.allclose(ctl.vertices, ctl.vertices_at(0.2))
    lip_row = next(r for r in window.timeline_panel.view.rows if r.kind == "lip")
    assert abs(lip_row.curve[0][0] - (-0.8)) < 1e-9  # the lip curve on the timeline moved too
    ctl.undo_stack.undo()
    assert ctl.timeline.lip_source.offset == 0.0 and box.value() == 0.0
    ctl.flush()
    assert np.allclose(ctl.vertices, closed)
