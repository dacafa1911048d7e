"""Issue 15 "Should fix" behaviour, with real key presses where the bug was about keys: Pick on
Skin ends with the muscle it picked for; pose-only edits do not make the project unsaved; Left at
frame 0 keeps the pose; a focused slider takes the arrow keys; letters typed in the muscle list do
not fire one-key shortcuts; Ctrl+Y redoes."""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtTest import QTest

from tests.app.test_muscles import _add_muscle


def _focus(qtbot, window, w):
    window.activateWindow()
    w.setFocus(Qt.OtherFocusReason)
    qtbot.waitUntil(lambda: w.hasFocus(), timeout=3000)


def test_pick_mode_ends_with_finish_and_cancel(window, qtbot):
    _add_muscle(window, qtbot)
    assert window.ctl.selected == "zyg_test_l"
    assert not window.act_pick.isChecked() and not window.viewport.pick_mode
    window.muscle_panel.btn_add_linear.click()
    assert window.viewport.pick_mode
    window.muscle_panel.btn_cancel.click()
    assert not window.act_pick.isChecked() and not window.viewport.pick_mode


def test_pose_edits_are_undoable_but_do_not_mark_the_project_modified(window, qtbot):
    ctl = window.ctl
    assert not ctl.modified
    window.au_panel.expression_buttons["happiness"].click()
    row = window.au_panel.rows[("au", "12")]
    assert row.value() > 0.1
    assert not ctl.modified and "*" not in window.windowTitle()
    assert ctl.undo_stack.canUndo()
    ctl.set_slider("au", "4", 0.3)
    assert not ctl.modified
    ctl.key_pose()  # a keyframe is a document change
    assert ctl.modified and "*" in window.windowTitle()
    ctl.undo_stack.undo()
    assert not ctl.modified


def test_left_at_frame_zero_keeps_the_pose_and_a_focused_slider_takes_the_arrows(window, qtbot):
    ctl = window.ctl
    window.au_panel.expression_buttons["happiness"].click()
    pose = dict(ctl.overrides)
    assert pose and ctl.time == 0.0
    _focus(qtbot, window, window.viewport.plotter)
    QTest.keyClick(window.viewport.plotter, Qt.Key_Left)
    QTest.keyClick(window.viewport.plotter, Qt.Key_Home)
    assert ctl.time == 0.0 and ctl.overrides == pose, "Left/Home at frame 0 dropped the pose"
    QTest.keyClick(window.viewport.plotter, Qt.Key_Right)  # the playhead can move: it does
    assert abs(ctl.time - 1 / ctl.timeline.fps) < 1e-9
    ctl.set_time(0.0)
    row = window.au_panel.rows[("au", "1")]
    window.au_panel.scroll.ensureWidgetVisible(row)
    _focus(qtbot, window, row.slider)
    v0 = row.slider.value()
    QTest.keyClick(row.slider, Qt.Key_Right)
    QTest.keyClick(row.slider, Qt.Key_Right)
    assert row.slider.value() > v0, "the arrow key did not nudge the slider"
    assert ctl.time == 0.0, "the arrow key stepped frames instead"
    assert ctl.overrides.get(("au", "1"), 0.0) > 0.0


def test_letters_in_the_muscle_list_do_not_fire_shortcuts_and_ctrl_y_redoes(window, qtbot):
    lw = window.muscle_panel.list
    shown = window.act_show_muscles.isChecked()
    pick = window.act_pick.isChecked()
    _focus(qtbot, window, lw)
    for key in (Qt.Key_M, Qt.Key_P, Qt.Key_R):
        QTest.keyClick(lw, key)
    assert window.act_show_muscles.isChecked() == shown and window.act_pick.isChecked() == pick
    assert window.ctl.selected is not None and window.ctl.selected.startswith(
        ("m", "p", "r", "o", "l", "z")
    )
    ctl = window.ctl
    ctl.set_time(0.2)
    ctl.set_slider("au", "12", 0.5)
    ctl.key_pose()
    n = len(ctl.timeline.tracks)
    ctl.undo_stack.undo()
    assert len(ctl.timeline.tracks) == n - 1
    _focus(qtbot, window, window.viewport.plotter)
    QTest.keyClick(window.viewport.plotter, Qt.Key_Y, Qt.ControlModifier)
    assert len(ctl.timeline.tracks) == n
