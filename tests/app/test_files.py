"""File menu: save / open round trip, autosave recovery, unsaved-changes prompt, bad project, export."""

from __future__ import annotations

import json

import numpy as np


def _edit(window):
    ctl = window.ctl
    ctl.set_time(0.4)
    ctl.set_slider("au", "12", 0.7)
    ctl.key_pose()
    ctl.set_muscle_param("zygomaticus_major_l", "K", 1.7)


def test_save_then_open_restores_the_document(window, tmp_path):
    ctl = window.ctl
    _edit(window)
    assert ctl.modified and "*" in window.windowTitle()
    path = tmp_path / "face.nface"
    assert window.file_save_as(str(path))
    assert not ctl.modified and "face.nface" in window.windowTitle()
    data = json.loads(path.read_text())
    assert data["format"] == "nurbsface-project" and data["muscles"] is not None
    ctl.set_time(0.4)
    ctl.flush()
    saved_vertices = ctl.vertices.copy()
    window.file_new()
    ctl.flush()
    assert ctl.timeline.find_track("au", "12") is None and np.allclose(ctl.vertices, ctl.rest)
    assert window.file_open(str(path))
    tr = ctl.timeline.find_track("au", "12")
    assert [(k.time, k.value) for k in tr.keys] == [(0.0, 0.0), (0.4, 0.7)]
    assert ctl.muscles.control("zygomaticus_major_l").K == 1.7
    ctl.set_time(0.4)
    ctl.flush()
    assert np.abs(ctl.vertices - saved_vertices).max() < 1e-3, np.abs(
        ctl.vertices - saved_vertices
    ).max()
    assert ctl.undo_stack.count() == 0 and not ctl.modified


def test_autosave_is_offered_on_open(window, tmp_path):
    ctl = window.ctl
    path = tmp_path / "p.nface"
    assert window.file_save_as(str(path))
    _edit(window)
    ctl.autosave()
    from nurbsface.core.project import autosave_path

    assert autosave_path(path).exists()
    window.ask_on_close = False
    window.file_new()
    asked = []
    window.ask_recover = lambda p, a: asked.append(a) or True
    assert window.file_open(str(path))
    assert asked and ctl.timeline.find_track("au", "12") is not None
    assert "recovered" in window.messages.text
    # recovered work is not on disk yet: it shows as unsaved and is asked about on close
    assert ctl.modified and "*" in window.windowTitle()


def test_close_asks_about_unsaved_changes(window, monkeypatch):
    _edit(window)
    window.ask_on_close = True
    asked = []
    answers = iter(["cancel", "discard"])
    monkeypatch.setattr(window, "ask_unsaved", lambda action: asked.append(action) or next(answers))
    window.close()
    assert window.isVisible() and not window.viewport.closed  # cancelled: still open
    window.close()
    assert asked == ["closing", "closing"]
    assert not window.isVisible() and window.viewport.closed  # discarded: closed, plotter closed


def test_bad_project_shows_an_error_and_keeps_the_document(window, tmp_path):
    ctl = window.ctl
    _edit(window)
    bad = tmp_path / "bad.nface"
    bad.write_text(json.dumps({"format": "nurbsface-project", "version": 1, "mesh": 3}))
    window.ask_on_close = False
    assert window.file_open(str(bad)) is False
    assert "bad.nface" in window.messages.text
    assert ctl.timeline.find_track("au", "12") is not None  # nothing lost
    garbage = tmp_path / "garbage.nface"
    garbage.write_bytes(b"\x00\x01not json")
    assert window.file_open(str(garbage)) is False
    assert "garbage.nface" in window.messages.text


def test_export_png_and_mp4(window, tmp_path):
    import cv2

    ctl = window.ctl
    ctl.set_duration(0.4)
    png = tmp_path / "head.png"
    assert window.export_png(str(png))
    img = cv2.imread(str(png))
    assert img is not None and img.std() > 10
    mp4 = tmp_path / "anim.mp4"
    assert window.export_mp4(str(mp4))
    cap = cv2.VideoCapture(str(mp4))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == round(0.4 * ctl.project.render.fps)
    cap.release()
