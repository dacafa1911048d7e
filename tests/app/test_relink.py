"""A project whose video or mesh was moved still opens (issue 15 item 4): the window says what is
missing and offers to locate it, or to go on without the optional files; the muscles and keys
are kept. The dialog is driven by clicking its buttons."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from PySide6.QtCore import Qt, QTimer
from PySide6.QtTest import QTest
from PySide6.QtWidgets import QFileDialog


def _tiny_video(path: Path) -> Path:
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (64, 48))
    for i in range(5):
        w.write(np.full((48, 64, 3), 40 * i, np.uint8))
    w.release()
    assert path.is_file()
    return path


def _project_with_video(window, tmp_path) -> tuple[Path, Path]:
    ctl = window.ctl
    video = _tiny_video(tmp_path / "clip.mp4")
    ctl.project.video = video
    for k, au in enumerate(("12", "6")):
        ctl.set_time(0.3 * (k + 1))
        ctl.set_slider("au", au, 0.5)
        ctl.key_pose()
    ctl.set_muscle_param("zygomaticus_major_l", "K", 1.7)
    proj = tmp_path / "proj" / "scene.nface"
    proj.parent.mkdir()
    assert window.file_save_as(str(proj))
    return proj, video


def _drive(window, clicks: list):
    """When the relink dialog shows, run ``clicks`` (callables taking the dialog) in order."""

    def step():
        dlg = getattr(window, "_relink_dialog", None)
        if dlg is None or not dlg.isVisible():
            QTimer.singleShot(20, step)
            return
        for c in clicks:
            c(dlg)

    QTimer.singleShot(0, step)


def test_open_without_the_moved_video_keeps_muscles_and_keys(window, qtbot, tmp_path):
    ctl = window.ctl
    proj, video = _project_with_video(window, tmp_path)
    elsewhere = tmp_path.parent / f"{tmp_path.name}_elsewhere"
    elsewhere.mkdir()
    shutil.move(str(video), elsewhere / "renamed.mp4")
    window.ctl.new_document()
    seen = {}

    def look(dlg):
        seen["keys"] = [m.key for m in dlg.missing]
        seen["open_enabled"] = dlg.btn_open.isEnabled()
        seen["open_text"] = dlg.btn_open.text()
        QTest.mouseClick(dlg.btn_open, Qt.LeftButton)

    _drive(window, [look])
    assert window.file_open(str(proj))
    assert seen["keys"] == ["video"] and seen["open_enabled"]
    assert "without" in seen["open_text"]
    assert ctl.path == proj and ctl.project.video is None
    assert len(ctl.timeline.tracks) == 2
    assert abs(ctl.muscles.control("zygomaticus_major_l").K - 1.7) < 1e-9
    assert ctl.modified and "*" in window.windowTitle()
    assert "without the video" in window.messages.text


def test_relink_a_moved_video_and_a_moved_mesh(window, qtbot, tmp_path, monkeypatch):
    ctl = window.ctl
    # a project on an imported mesh (the built-in head written to OBJ) with a video
    mesh_path = tmp_path / "head.obj"
    m = ctl.mesh
    with open(mesh_path, "w") as f:
        f.writelines(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in m.vertices)
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in m.faces)
    window.ask_on_close = False
    marks = dict(m.landmarks)
    assert window.file_import_mesh(str(mesh_path))
    ctl._set_landmarks(marks)  # as if picked; then the template gives it muscles
    assert ctl.place_template()
    proj, video = _project_with_video(window, tmp_path)
    moved = tmp_path.parent / f"{tmp_path.name}_moved"
    moved.mkdir()
    new_video = moved / "clip_v2.mp4"
    new_mesh = moved / "head_v2.obj"
    shutil.move(str(video), new_video)
    shutil.move(str(mesh_path), new_mesh)
    ctl.new_document()
    answers = {"Locate video": str(new_video), "Locate mesh": str(new_mesh)}
    monkeypatch.setattr(
        QFileDialog,
        "getOpenFileName",
        lambda parent, title, *a, **k: (
            next(v for t, v in answers.items() if t.lower() in title.lower()),
            "",
        ),
    )
    seen = {}

    def first(dlg):
        seen["keys"] = sorted(x.key for x in dlg.missing)
        seen["disabled_before"] = not dlg.btn_open.isEnabled()  # the mesh is required
        QTest.mouseClick(dlg.buttons["mesh"], Qt.LeftButton)
        seen["enabled_after_mesh"] = dlg.btn_open.isEnabled()
        QTest.mouseClick(dlg.buttons["video"], Qt.LeftButton)
        seen["text"] = dlg.btn_open.text()
        QTest.mouseClick(dlg.btn_open, Qt.LeftButton)

    _drive(window, [first])
    assert window.file_open(str(proj))
    assert seen["keys"] == ["mesh", "video"]
    assert seen["disabled_before"] and seen["enabled_after_mesh"]
    assert "without" not in seen["text"]
    assert ctl.project.video == new_video.resolve()
    assert ctl.project.mesh == new_mesh.resolve()
    assert len(ctl.timeline.tracks) == 2 and ctl.modified
    assert "relinked" in window.messages.text
    # saved, it opens again with no questions
    assert window.file_save()
    ctl.new_document()
    window._relink_dialog = None
    assert window.file_open(str(proj))
    assert ctl.project.video == new_video.resolve() and not ctl.modified


def test_cancel_leaves_the_current_document(window, qtbot, tmp_path):
    ctl = window.ctl
    proj, video = _project_with_video(window, tmp_path)
    video.unlink()
    ctl.new_document()
    ctl.set_slider("au", "1", 0.4)
    ctl.key_pose()
    _drive(window, [lambda dlg: QTest.mouseClick(dlg.btn_cancel, Qt.LeftButton)])
    assert window.file_open(str(proj)) is False
    assert ctl.path is None and len(ctl.timeline.tracks) == 1
