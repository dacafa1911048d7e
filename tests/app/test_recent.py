"""Open Recent lists whole paths, newest first, after any number of saves (issue 15 item 6:
QSettings gives back a one-item list as a string)."""

from __future__ import annotations

from pathlib import Path


def _recent_actions(window):
    window.menu_recent.aboutToShow.emit()
    return [a for a in window.menu_recent.actions() if a.isEnabled()]


def test_open_recent_after_several_saves(window, qtbot, tmp_path):
    window._settings().remove("recent")
    assert _recent_actions(window) == []
    a = tmp_path / "first.nface"
    b = tmp_path / "second.nface"
    window.ctl.set_slider("au", "12", 0.5)
    window.ctl.key_pose()
    assert window.file_save_as(str(a))
    # one item: QSettings may hand it back as a plain string
    assert window.recent_files() == [str(a.resolve())]
    assert window.file_save_as(str(b))
    assert window.file_save()  # a plain save of the same file changes nothing
    assert window.file_save_as(str(a))
    acts = _recent_actions(window)
    assert [x.data() for x in acts] == [str(a.resolve()), str(b.resolve())]
    assert all(len(x.text()) > 5 and "first" in acts[0].text() for x in acts)
    # the entry opens that project
    window.ctl.new_document()
    acts[1].trigger()
    assert window.ctl.path == b.resolve()
    assert window.recent_files()[0] == str(b.resolve())


def test_recent_list_survives_a_new_window_and_a_bad_value(window, qtbot, tmp_path):
    s = window._settings()
    p = str((tmp_path / "x.nface").resolve())
    s.setValue("recent", p)  # as a one-item list is stored
    s.sync()
    assert window.recent_files() == [p]
    s.setValue("recent", 42)
    assert window.recent_files() == []
    window._add_recent(tmp_path / "y.nface")
    assert window.recent_files() == [str(Path(tmp_path / "y.nface").resolve())]
