"""The timeline dock: keyframes from the sliders, scrubbing, dragging, playback, undo."""

from __future__ import annotations

import time

import numpy as np
from PySide6.QtCore import QPoint, Qt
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
    assert abs(t - 0.52) < 1.5 / ctl.timeline.fps and abs(t * ctl.timeline.fps - round(t * ctl.timeline.fps)) < 1e-9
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
    QTest.mouseRelease(view, Qt.LeftButton, Qt.NoModifier, QPoint(round(x0 + 0.4 * view.px_per_s), y))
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
    renders = window.viewport.render_count
    t0 = time.perf_counter()
    window.act_play.trigger()
    assert ctl.playing
    qtbot.waitUntil(lambda: not ctl.playing, timeout=5000)
    wall = time.perf_counter() - t0
    assert 1.1 < wall < 2.5  # real speed (the software renderer may lag a little)
    assert ctl.time == 1.2
    assert window.viewport.render_count - renders >= 3
