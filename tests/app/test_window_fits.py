"""The window fits a laptop screen and stays usable (issue 15 item 5): selecting a muscle (a tall
parameter form) does not grow it, the 3D view keeps a usable size, and the timeline and status bar
stay inside the window, from 1280x720 up."""

from __future__ import annotations

import pytest
from PySide6.QtCore import QPoint, QRect, Qt
from PySide6.QtTest import QTest


def _inside(win, widget) -> bool:
    tl = widget.mapTo(win, QPoint(0, 0))
    return (
        widget.isVisible()
        and tl.y() >= 0
        and tl.y() + widget.height() <= win.height()
        and tl.x() >= 0
        and tl.x() + widget.width() <= win.width()
    )


@pytest.mark.parametrize("screen", [(1280, 720), (1366, 768)])
def test_window_fits_the_screen_with_a_muscle_selected(window, qtbot, screen):
    sw, sh = screen
    window.fit_to_screen(QRect(0, 0, sw, sh))
    qtbot.wait(50)
    assert window.width() <= sw and window.height() <= sh
    size0 = window.size()
    lw = window.muscle_panel.list
    it = lw.item(lw.count() // 2)
    lw.scrollToItem(it)
    QTest.mouseClick(lw.viewport(), Qt.LeftButton, Qt.NoModifier, lw.visualItemRect(it).center())
    qtbot.wait(50)
    assert window.ctl.selected == it.data(Qt.UserRole)
    assert window.muscle_panel.editors, "the parameter form is shown"
    for tab in (window.dock_aus, window.dock_lips):
        tab.raise_()
        qtbot.wait(50)
        assert window.size() == size0, f"the window grew from {size0} to {window.size()}"
        assert window.minimumSizeHint().height() <= sh and window.minimumSizeHint().width() <= sw
        vp = window.viewport
        assert vp.width() >= 360 and vp.height() >= 260, f"3D view {vp.width()}x{vp.height()}"
        assert _inside(window, window.timeline_panel.view), "the timeline is off the window"
        assert _inside(window, window.statusBar()), "the status bar is off the window"
        assert window.timeline_panel.view.height() >= 60
    # the parameter form scrolls instead of growing the dock (it needed 801 px)
    assert window.dock_muscles.minimumSizeHint().height() < 500


def test_docks_collapse(window, qtbot):
    """Every dock can be closed (View menu brings it back) and the 3D view takes the room."""
    window.fit_to_screen(QRect(0, 0, 1280, 720))
    qtbot.wait(50)
    w0 = window.viewport.width()
    window.dock_muscles.toggleViewAction().trigger()
    qtbot.wait(50)
    assert not window.dock_muscles.isVisible() and window.viewport.width() > w0
    window.dock_muscles.toggleViewAction().trigger()
    qtbot.wait(50)
    assert window.dock_muscles.isVisible()


@pytest.mark.parametrize("screen", [(1280, 720), (1366, 768)])
def test_window_fits_with_an_imported_head_and_the_landmark_box(window, qtbot, screen):
    """An imported head shows the landmark box with its reference picture: the muscle panel
    scrolls instead of growing the window past the screen (it grew to 823 px on 1366x768)."""
    from tests.conftest import shared_file

    sw, sh = screen
    assert window.file_import_mesh(str(shared_file("meshes/makehuman_head.obj")))
    window.ctl.set_landmark_target("forehead")
    qtbot.wait(50)
    assert window.muscle_panel.lm_box.isVisible()
    window.fit_to_screen(QRect(0, 0, sw, sh))
    qtbot.wait(50)
    assert window.width() <= sw and window.height() <= sh, window.size()
    assert _inside(window, window.statusBar())


def test_the_parameter_form_fits_the_docks_width(window, qtbot):
    """No field of the parameter form is cut at the dock's right edge (a one-line hint under
    the form made it 359 px wide in a 308 px view)."""
    window.fit_to_screen(QRect(0, 0, 1366, 768))
    mp = window.muscle_panel
    kinds = {}
    for n in window.ctl.muscles.names:
        kinds.setdefault(window.ctl.muscles.kind(n), n)
    for name in kinds.values():
        window.ctl.select_muscle(name)
        qtbot.wait(30)
        room = mp.param_scroll.viewport().width()
        assert mp.param_box.minimumSizeHint().width() <= room, name
        assert mp.param_box.width() <= room, name
