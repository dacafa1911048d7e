"""Live mode: a video file played at its real speed drives the head; latency is measured."""

from __future__ import annotations

import numpy as np

from tests.conftest import shared_file


def test_a_video_played_live_drives_the_head_at_real_speed(window, qtbot):
    video = shared_file("video/single_face.mp4")  # 72 frames at 30 fps: 2.4 s
    ctl = window.ctl
    moved = []
    window.live.updated.connect(lambda: moved.append(float(np.abs(ctl.vertices - ctl.rest).max())))
    assert window.start_live(str(video))
    assert window.live.running and "Stop" in window.lip_panel.btn_live.text()
    qtbot.waitUntil(lambda: not window.live.running, timeout=120000)
    st = window.live.stats()
    # played at real speed: never faster than the video, and frames were dropped rather than
    # queued (no upper time bounds: how many frames a loaded machine renders is a benchmark)
    assert st["wall_s"] >= 2.3, st
    assert st["frames_rendered"] >= 1
    # the counters add up (issue 15): every source frame was analysed or skipped, every analysed
    # frame was shown or superseded, and the label's figures are these
    assert st["frames_total"] == st["frames_read"] + st["frames_skipped"] >= 70
    assert st["frames_read"] == st["frames_rendered"] + st["frames_dropped"]
    text = window.lip_panel.live_label.text()
    assert f"{st['frames_rendered']} of {st['frames_total']} frames shown" in text, text
    lat = np.asarray(window.live.latencies)
    assert len(lat) == st["frames_rendered"] and np.all(lat > 0)
    assert "latency" in window.lip_panel.live_label.text()
    # the mouth moved with the speaker (once the running neutral reference exists)
    assert max(moved) > 0.3
    # afterwards the head returns to the timeline's pose
    ctl.flush()
    assert ctl.live is None and np.allclose(ctl.vertices, ctl.rest)
    assert window.messages.text == ""


def test_live_can_be_stopped_and_a_bad_source_is_an_error(window, qtbot, tmp_path):
    bad = tmp_path / "cam.mp4"
    bad.write_text("no video here")
    assert window.start_live(str(bad)) is False
    assert "cam.mp4" in window.messages.text
    video = shared_file("video/face_noface.mov")
    reasons = []
    window.live.stopped.connect(reasons.append)
    assert window.start_live(str(video))
    qtbot.wait(300)
    window.lip_panel.btn_live.click()  # "Stop live"
    qtbot.waitUntil(lambda: not window.live.running, timeout=10000)
    assert reasons == ["stopped"]
    # stopped means stopped (no wall-time bound: that would depend on the machine's load)
    read = window.live.stats()["frames_read"]
    qtbot.wait(300)
    assert window.live.stats()["frames_read"] == read and not window.live.running
