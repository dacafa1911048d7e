"""Every action that replaces the document asks about unsaved work first (issue 15 item 3): the
real prompt is answered by clicking its buttons."""

from __future__ import annotations

import pytest
from PySide6.QtCore import Qt, QTimer
from PySide6.QtTest import QTest


def _edit(ctl, n=3):
    for k, au in enumerate(("12", "6", "1")[:n]):
        ctl.set_time(0.2 * (k + 1))
        ctl.set_slider("au", au, 0.6)
        ctl.key_pose()
    assert len(ctl.timeline.tracks) == n and ctl.modified


def _answer(window, qtbot, label: str, seen: list):
    """Click the prompt's button whose text (without '&') is ``label`` as soon as it shows."""

    def click():
        box = getattr(window, "_unsaved_box", None)
        if box is None or not box.isVisible():
            QTimer.singleShot(20, click)
            return
        seen.append(box.text())
        btn = next(b for b in box.buttons() if b.text().replace("&", "") == label)
        QTest.mouseClick(btn, Qt.LeftButton)

    QTimer.singleShot(0, click)


def _tiny_obj(tmp_path):
    p = tmp_path / "tiny.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    return p


@pytest.mark.parametrize("action", ["import_mesh", "new", "open"])
def test_replacing_actions_ask_and_cancel_keeps_the_work(
    window, qtbot, tmp_path, monkeypatch, action
):
    ctl = window.ctl
    window.ask_on_close = True
    _edit(ctl)
    other = tmp_path / "other.nface"
    if action == "open":
        from nurbsface.core.project import Project

        Project().save(other)
    target = {"import_mesh": _tiny_obj(tmp_path), "open": other}.get(action)
    monkeypatch.setattr(window, "_ask_path", lambda *a, **k: str(target) if target else None)
    act = {"import_mesh": window.act_import_mesh, "new": window.act_new, "open": window.act_open}[
        action
    ]
    seen: list = []
    _answer(window, qtbot, "Cancel", seen)
    act.trigger()
    assert seen and "untitled" in seen[0], seen
    assert len(ctl.timeline.tracks) == 3 and ctl.modified, "cancel must keep the work"
    # Don't Save: the document is replaced
    seen.clear()
    _answer(window, qtbot, "Don't Save", seen)
    act.trigger()
    assert seen
    assert len(ctl.timeline.tracks) == 0 and not ctl.modified
    window.ask_on_close = False


def test_save_in_the_prompt_saves_before_replacing(window, qtbot, tmp_path, monkeypatch):
    ctl = window.ctl
    window.ask_on_close = True
    _edit(ctl)
    path = tmp_path / "work.nface"
    assert window.file_save_as(str(path))
    ctl.set_time(1.0)
    ctl.set_slider("au", "4", 0.5)
    ctl.key_pose()
    assert ctl.modified
    monkeypatch.setattr(window, "_ask_path", lambda *a, **k: str(_tiny_obj(tmp_path)))
    seen: list = []
    _answer(window, qtbot, "Save", seen)
    window.act_import_mesh.trigger()
    assert seen and "work.nface" in seen[0]
    from nurbsface.core.project import Project

    assert len(Project.load(path).timeline.tracks) == 4
    window.ask_on_close = False
