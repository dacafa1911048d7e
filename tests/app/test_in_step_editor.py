"""Issue 11 item 4 (editor): importing a 30 fps video makes the timeline the video's (one undo
step, a message), and the arrow keys step one video frame with the timeline's frame label
equal to the review panel's video frame."""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtTest import QTest

from tests.conftest import shared_file


def _timeline_frame(window) -> int:
    """The frame number the timeline dock shows (its label "... (f<k>)")."""
    text = window.timeline_panel.time_label.text()
    return int(text.rsplit("(f", 1)[1].rstrip(")"))


def test_import_sets_fps_and_duration_undoably_and_stays_frame_locked(window, qtbot):
    video = shared_file("video/single_face.mp4")  # 30 fps, 72 frames
    ctl = window.ctl
    tl = ctl.timeline
    assert tl.fps == 25.0  # the editor's default, not the video's
    before = (tl.fps, tl.duration)
    assert window.file_import_video(str(video))
    qtbot.waitUntil(lambda: not ctl.lip.busy, timeout=60000)
    ctl.flush()
    assert ctl.undo_stack.count() == 1
    assert abs(tl.fps - 30.0) < 1e-6 and abs(tl.duration - 72 / 30.0) < 1e-9
    assert tl.n_frames == 72
    assert window.messages.kind == "info" and "30 fps" in window.messages.text
    # undo restores the timeline's rate and length with the rest of the import
    ctl.undo_stack.undo()
    ctl.flush()
    assert (tl.fps, tl.duration) == before and tl.lip_source is None
    ctl.undo_stack.redo()
    ctl.flush()
    assert abs(tl.fps - 30.0) < 1e-6
    # arrow keys: one video frame per key, the timeline's label = the panel's video frame
    window.dock_lips.show()
    window.dock_lips.raise_()
    assert window.lip_panel_shown()
    window.activateWindow()
    w = window.viewport.plotter
    w.setFocus(Qt.OtherFocusReason)
    qtbot.waitUntil(lambda: w.hasFocus(), timeout=3000)
    ctl.set_time(0.0)
    ctl.flush()
    shown = []
    for _ in range(49):
        QTest.keyClick(w, Qt.Key_Right)
        ctl.flush()
        window._update_lip_frame()
        i = ctl.lip.frame_index(ctl.time)
        assert _timeline_frame(window) == i == window.lip_frame_shown
        shown.append(i)
    assert shown == list(range(1, 50))
    assert window.lip_panel_shown() and window.lip_frame_shown == 49  # the panel's own frame
    QTest.keyClick(w, Qt.Key_Left)
    ctl.flush()
    assert ctl.lip.frame_index(ctl.time) == 48 == _timeline_frame(window)


def test_import_with_the_playhead_past_the_videos_end_brings_it_onto_the_timeline(window, qtbot):
    """Playhead at 4 s, then a 2.4 s video imported: the label said "5.00 / 2.40 s (f150)"."""
    video = shared_file("video/single_face.mp4")  # 30 fps, 2.4 s
    ctl = window.ctl
    ctl.set_time(4.0)
    ctl.flush()
    assert window.file_import_video(str(video))
    qtbot.waitUntil(lambda: not ctl.lip.busy, timeout=60000)
    ctl.flush()
    tl = ctl.timeline
    assert ctl.time <= tl.duration + 1e-9
    assert abs(ctl.time * tl.fps - round(ctl.time * tl.fps)) < 1e-6  # on a video frame
    # on the video's last frame (71 of 0-71), the review panel's frame too
    assert _timeline_frame(window) == round(ctl.time * tl.fps) == 71
    window.dock_lips.show()
    window.dock_lips.raise_()
    qtbot.waitUntil(window.lip_panel_shown, timeout=5000)
    window._update_lip_frame()
    assert window.lip_frame_shown == 71
