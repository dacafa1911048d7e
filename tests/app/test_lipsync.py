"""Lip-sync review: background video import (progress, cancel), the side-by-side panel, bake."""

from __future__ import annotations

import numpy as np

from tests.conftest import shared_file


def _wait_import(window, qtbot, path):
    ctl = window.ctl
    progress = []
    ctl.lip.progress.connect(lambda d, t, label: progress.append((d, t)))
    assert window.file_import_video(str(path))
    assert window.lip_panel.progress_row.isVisible()  # a progress bar while it runs
    qtbot.waitUntil(lambda: not ctl.lip.busy, timeout=60000)
    return progress


def test_video_import_fills_the_comparison_panel(window, qtbot):
    video = shared_file("video/single_face.mp4")
    ctl = window.ctl
    progress = _wait_import(window, qtbot, video)
    assert window.messages.kind != "error"  # an info: the timeline took the video's 30 fps
    assert ctl.undo_stack.count() == 1  # the import is one undo step
    assert progress and progress[-1][0] == progress[-1][1]
    assert not window.lip_panel.progress_row.isVisible()
    lip = ctl.lip
    assert lip.track is not None and len(lip.track.frames) == 72
    assert ctl.timeline.lip_source is not None and lip.enabled
    # the panel follows the playhead: frame 30 at 1 s (30 fps)
    ctl.set_time(1.0)
    ctl.flush()
    window._update_lip_frame()
    assert window.lip_frame_shown == 30
    img = window.lip_panel.video_view.image
    assert img is not None and (img.width(), img.height()) == (640, 360)
    # the contour is drawn on the frame (green pixels that the raw frame does not have)
    arr = (
        np.frombuffer(img.constBits(), np.uint8)
        .reshape(360, img.bytesPerLine())[:, : 640 * 3]
        .reshape(360, 640, 3)
    )
    green = (arr[:, :, 1] > 200) & (arr[:, :, 0] < 80) & (arr[:, :, 2] < 80)
    assert green.sum() > 30
    # the 3D head next to it shows the same vertices as the main viewport, mouth driven by the lips
    head = window.lip_panel.head_view
    assert np.allclose(head.vertices, ctl.vertices)
    assert not np.allclose(ctl.vertices, ctl.rest)
    shot = head.screenshot()
    assert shot.std() > 10
    # side by side: the video view is left of the 3D head view
    assert window.lip_panel.video_view.geometry().right() <= head.geometry().left() + 8
    assert "fidelity" in window.lip_panel.fidelity.text()
    assert window.lip_panel.plot.found is not None and window.lip_panel.plot.head
    # lip track row on the timeline
    assert any(r.kind == "lip" for r in window.timeline_rows())
    # bake: muscle keyframes, the lip source is switched off, the head stays the same
    before = ctl.vertices.copy()
    window.lip_panel.btn_bake.click()
    ctl.flush()
    assert not lip.enabled
    tracks = [t for t in ctl.timeline.tracks if t.target_kind == "muscle"]
    assert tracks and all(len(t) >= 2 for t in tracks)
    assert np.abs(ctl.vertices - before).max() < 0.5  # baked within tolerance (mm)
    ctl.undo_stack.undo()
    assert lip.enabled and not [t for t in ctl.timeline.tracks if t.target_kind == "muscle"]
    # undo the import: the panel empties
    ctl.undo_stack.undo()
    assert lip.track is None and ctl.timeline.lip_source is None


def test_bad_video_shows_an_error_and_the_window_stays_usable(window, qtbot, tmp_path):
    bad = tmp_path / "clip.mp4"
    bad.write_bytes(b"this is not a video at all" * 20)
    assert window.file_import_video(str(bad)) is False
    assert "clip.mp4" in window.messages.text
    assert not window.ctl.lip.busy and window.isVisible()
    # a video without any face: the analysis fails with a message, nothing changes
    window.messages.hide()
    no_face = shared_file("video/no_face.mp4")
    assert window.file_import_video(str(no_face))
    qtbot.waitUntil(lambda: not window.ctl.lip.busy, timeout=60000)
    assert "no lips" in window.messages.text
    assert window.ctl.timeline.lip_source is None
    window.ctl.set_slider("au", "12", 0.5)  # still editable
    window.ctl.flush()
    assert not np.allclose(window.ctl.vertices, window.ctl.rest)


def test_cancel_stops_the_analysis(window, qtbot):
    video = shared_file("video/face_noface.mov")
    ctl = window.ctl
    cancelled = []
    assert window.file_import_video(str(video))
    ctl.lip.worker.signals.cancelled.connect(lambda: cancelled.append(True))
    window.lip_panel.btn_cancel.click()
    qtbot.waitUntil(lambda: not ctl.lip.busy, timeout=30000)
    assert ctl.timeline.lip_source is None and ctl.lip.track is None
    assert window.messages.text == ""
    assert window.lip_panel.btn_import.isEnabled()
