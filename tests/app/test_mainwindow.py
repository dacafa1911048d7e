"""The editor window: it opens on the head, survives bad files, and closes cleanly."""

from __future__ import annotations

import numpy as np

from nurbsface.core.render import BACKGROUND


def test_window_opens_and_shows_the_head(window):
    img = window.grab_image()
    assert img.width() >= 1000
    vp = window.viewport
    shot = vp.screenshot()
    assert shot.std() > 10  # not blank
    skin = np.abs(shot.astype(int) - BACKGROUND).sum(axis=2) > 60
    assert 0.15 < skin.mean() < 0.9
    # the head's centre is in the middle third of the viewport and on skin
    c = window.ctl.mesh.vertices.mean(axis=0)
    x, y = vp.world_to_display(c)[0]
    h, w = skin.shape
    assert w / 3 < x < 2 * w / 3 and h / 4 < y < 3 * h / 4
    # the window grab includes the OpenGL picture (not black where the viewport is)
    arr = np.frombuffer(img.convertToFormat(img.Format.Format_RGB888).constBits(), np.uint8)
    assert arr.std() > 10
    assert window.messages.text == ""


def test_bad_mesh_shows_an_error_and_the_window_stays_usable(window, tmp_path, qtbot):
    bad = tmp_path / "broken.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nf 1 2 7\n")
    n_before = window.ctl.mesh.n_vertices
    assert window.file_import_mesh(str(bad)) is False
    assert window.messages.isVisible() and "broken.obj" in window.messages.text
    assert window.isVisible() and window.ctl.mesh.n_vertices == n_before
    missing = tmp_path / "nope.ply"
    assert window.file_import_mesh(str(missing)) is False
    assert "nope.ply" in window.messages.text
    # still renders and picks after the errors
    assert window.viewport.render_now() > 0


def test_opening_a_missing_project_from_the_command_line_keeps_the_editor(
    qtbot, tmp_path, head_mesh
):
    from nurbsface.app.main import create_window

    win = create_window(str(tmp_path / "missing.nface"))
    try:
        win.ask_on_close = False
        win.show()
        qtbot.waitExposed(win)
        assert "missing.nface" in win.messages.text
        assert win.ctl.mesh is not None and win.ctl.muscles is not None  # the built-in head
    finally:
        win.close()
    assert win.viewport.closed


def test_sigterm_ends_the_editor():
    """SIGTERM (and Ctrl+C) end the running editor: the CLI's handler raised an exception that
    Qt printed and swallowed inside a callback, and the editor kept running. Sent early, while
    the coarse heads are still decimated in the background (quitting then crashed in VTK)."""
    import subprocess
    import sys

    code = (
        "import os, signal\n"
        "from PySide6.QtCore import QTimer\n"
        "from PySide6.QtWidgets import QApplication\n"
        "app = QApplication([])\n"
        "QTimer.singleShot(300, lambda: os.kill(os.getpid(), signal.SIGTERM))\n"
        "from nurbsface.app.main import run_editor\n"
        "raise SystemExit(run_editor(None))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
