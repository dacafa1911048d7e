"""What reaches the X screen (issue 15 item 1): every visible QtInteractor draws into an on-screen
render window, and the screen pixels where it sits show the head, not black.

VTK's read-back (``plotter.screenshot``) has the picture even when the window is off-screen, so
these tests grab the X server's framebuffer (``QScreen.grabWindow(0, ...)``: the root window)
instead of asking VTK.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QPoint


def visible_interactors(win) -> list:
    from pyvistaqt import QtInteractor

    # a dock behind another tab is "visible" to Qt but parked outside the window: visibleRegion()
    return [
        w
        for w in win.findChildren(QtInteractor)
        if w.isVisible() and not w.visibleRegion().isEmpty() and w.width() > 20 and w.height() > 20
    ]


def screen_pixels(widget) -> np.ndarray:
    """(h, w, 3) uint8 RGB of the X root window where ``widget`` sits (what the user sees)."""
    from PySide6.QtGui import QImage

    top_left = widget.mapToGlobal(QPoint(0, 0))
    screen = widget.screen()
    geo = screen.geometry()
    pm = screen.grabWindow(
        0, top_left.x() - geo.x(), top_left.y() - geo.y(), widget.width(), widget.height()
    )
    img = pm.toImage().convertToFormat(QImage.Format_RGB888)
    w, h, bpl = img.width(), img.height(), img.bytesPerLine()
    arr = np.frombuffer(img.constBits(), np.uint8, count=bpl * h).reshape(h, bpl)[:, : 3 * w]
    return arr.reshape(h, w, 3).copy()


def assert_on_screen(win, qtbot, must_include: list) -> None:
    views = visible_interactors(win)
    for m in must_include:
        assert m.plotter in views, f"{m} is not visible"
    for vp in views:
        assert vp.ren_win.GetOffScreenRendering() == 0, (
            f"{vp.objectName() or vp}: off-screen render window"
        )
    for vp in views:
        vp._render()
    qtbot.wait(50)
    for vp in views:
        px = screen_pixels(vp).astype(int)
        # the skin (warm, bright) must be on screen: not black, not only the background
        skin = (px[..., 0] > 120) & (px[..., 0] > px[..., 2] + 30)
        frac = float(skin.mean())
        assert px.max() > 60, f"{vp}: black on screen (max {px.max()})"
        assert frac > 0.02, f"{vp}: the head does not reach the screen ({frac:.1%} skin pixels)"


def test_main_and_review_heads_reach_the_screen(window, qtbot):
    assert_on_screen(window, qtbot, [window.viewport])
    window.dock_lips.show()
    window.dock_lips.raise_()
    qtbot.waitUntil(lambda: window.lip_panel.head_view.isVisible(), timeout=3000)
    window.resize(1400, 900)
    qtbot.wait(100)
    window.lip_panel.head_view.set_vertices(window.ctl.vertices)
    assert_on_screen(window, qtbot, [window.viewport, window.lip_panel.head_view])


def test_an_offscreen_render_does_not_turn_later_viewports_offscreen(window, qtbot):
    """An export (core.render) between two viewports must not change pyvista's global state."""
    import pyvista

    from nurbsface.core.render import render_image

    before = pyvista.OFF_SCREEN
    render_image(window.ctl.mesh, size=(64, 64))
    assert pyvista.OFF_SCREEN == before
    window.dock_lips.show()
    window.dock_lips.raise_()
    qtbot.waitUntil(lambda: window.lip_panel.head_view.isVisible(), timeout=3000)
    assert_on_screen(window, qtbot, [window.viewport, window.lip_panel.head_view])
