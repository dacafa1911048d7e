"""The window fits a laptop screen and stays usable (issue 15 item 5): selecting a muscle (a tall
parameter form) does not grow it, the 3D view keeps a usable size, and the timeline and status bar
stay inside the window, from 1280x720 up."""

from __future__ import annotations

import pytest
from PySide6.QtCore import QPoint, QRect, Qt, QTimer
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
        room = window.muscle_scroll.viewport().width()
        assert mp.param_box.minimumSizeHint().width() <= room, name
        assert mp.param_box.width() <= room, name


def _scroll_areas_above(widget, top) -> list:
    from PySide6.QtWidgets import QScrollArea

    out, w = [], widget.parentWidget()
    while w is not None and w is not top:
        if isinstance(w, QScrollArea):
            out.append(w)
        w = w.parentWidget()
    return out


def _assert_dock_fits(window, dock, what) -> None:
    """Every visible widget of ``dock`` lies inside the viewport of the dock's one scroll area,
    horizontally (nothing cut at the right edge), and no scroll area is nested in another."""
    from PySide6.QtWidgets import QWidget

    content = dock.widget()
    areas = {id(a): a for w in content.findChildren(QWidget) for a in _scroll_areas_above(w, dock)}
    for w in content.findChildren(QWidget):
        n = len(_scroll_areas_above(w, dock))
        assert n <= 1, f"{what}: {w.metaObject().className()} sits in {n} nested scroll areas"
    assert len(areas) <= 1, f"{what}: {len(areas)} scroll areas in one dock"
    room = next(iter(areas.values())).viewport() if areas else content
    for w in content.findChildren(QWidget):
        if not w.isVisibleTo(dock) or w.width() <= 0 or w.window() is not window:
            continue
        if room not in _ancestors(w):
            continue
        left = w.mapTo(room, QPoint(0, 0)).x()
        right = left + w.width()
        label = w.objectName() or w.metaObject().className()
        txt = getattr(w, "text", lambda: "")()
        assert left >= 0 and right <= room.width(), (
            f"{what}: {label} {txt!r} spans x {left}..{right} in a {room.width()} px wide dock"
        )


def _ancestors(w) -> list:
    out = []
    while w is not None:
        out.append(w)
        w = w.parentWidget()
    return out


@pytest.mark.parametrize("screen", [(1280, 720), (1366, 768), (1920, 1080)])
def test_the_muscle_dock_has_one_scroll_area_and_nothing_cut(window, qtbot, screen):
    """issue 15 item 5, found on the real screen: the muscle dock had a scroll area inside a
    scroll area (two scrollbars), the parameter fields were cut at its right edge, and with an
    imported head the landmark box's "Place template" button and landmark box were cut."""
    from tests.conftest import shared_file

    window.fit_to_screen(QRect(0, 0, *screen))
    qtbot.wait(50)
    kinds = {}
    for n in window.ctl.muscles.names:
        kinds.setdefault(window.ctl.muscles.kind(n), n)
    longest = max(window.ctl.muscles.names, key=len)
    for name in [*kinds.values(), longest]:
        window.ctl.select_muscle(name)
        qtbot.wait(30)
        _assert_dock_fits(window, window.dock_muscles, f"{screen} {name}")
    assert window.file_import_mesh(str(shared_file("meshes/makehuman_head.obj")))
    window.ctl.set_landmark_target("forehead")
    window.fit_to_screen(QRect(0, 0, *screen))
    qtbot.wait(50)
    mp = window.muscle_panel
    assert mp.lm_box.isVisible() and mp.btn_place.isVisible() and mp.lm_combo.isVisible()
    _assert_dock_fits(window, window.dock_muscles, f"{screen} landmarks")
    # the landmark's name is readable, not cut to "• forehea"
    assert mp.lm_combo.width() >= mp.lm_combo.fontMetrics().horizontalAdvance("\u2022 forehead")
    # the window still fits and the timeline shows more than 3 rows
    assert window.width() <= screen[0] and window.height() <= screen[1]
    assert window.timeline_panel.view.visible_rows() >= 4, window.timeline_panel.view.height()


def test_live_mode_text_is_not_cut_and_the_video_is_zoomed_to_the_mouth(window, qtbot):
    """At 1280x720 the live status text lost its third line, and the live video showed the
    whole frame (the review zooms to the mouth)."""
    from tests.conftest import shared_file

    window.fit_to_screen(QRect(0, 0, 1280, 720))
    window.dock_lips.show()
    window.dock_lips.raise_()
    qtbot.wait(50)
    lp = window.lip_panel
    assert lp.chk_zoom.isChecked()
    seen, sizes = [], []

    def check():  # once the event loop has laid out the new text, as the screen shows it
        QTimer.singleShot(0, measure)

    def measure():
        lab = lp.live_label
        need = lab.heightForWidth(lab.width())
        rec = window.live.last_record
        seen.append((need, lab.height(), bool(rec is not None and rec.found), lp.video_view.focus))
        sizes.append((window.width(), window.height(), window.minimumSizeHint().height()))

    window.live.updated.connect(check)
    assert window.start_live(str(shared_file("video/single_face.mp4")))
    qtbot.waitUntil(lambda: not window.live.running, timeout=120000)
    qtbot.wait(50)
    assert seen
    # the taller status text does not push the window past the screen
    assert all(w <= 1280 and h <= 720 and m <= 720 for w, h, m in sizes), sizes
    for need, have, _found, _focus in seen:
        assert need <= have, f"the live text needs {need} px, it has {have}"
    found = [focus for _need, _have, f, focus in seen if f]
    assert found and all(f is not None for f in found), "the live video is not zoomed"
    img = lp.video_view.image
    f = found[-1]
    assert f.width() < img.width() / 2 and f.height() < img.height() / 2
    # the text shown after the run is not cut either
    lab = lp.live_label
    assert lab.heightForWidth(lab.width()) <= lab.height()
