"""Fixtures for the editor window tests (see tests/widgets/conftest.py for the leak checks)."""

from __future__ import annotations

import pytest

from tests.widgets.conftest import (  # noqa: F401 - re-exported fixtures
    _no_lod_prebuild,
    head_mesh,
    no_leaks,
    viewport,
)


@pytest.fixture(autouse=True, scope="session")
def _private_settings(tmp_path_factory):
    """Recent files etc. go to a temporary folder, not the user's ~/.config."""
    from PySide6.QtCore import QSettings

    QSettings.setDefaultFormat(QSettings.IniFormat)
    QSettings.setPath(
        QSettings.IniFormat, QSettings.UserScope, str(tmp_path_factory.mktemp("settings"))
    )


@pytest.fixture
def window(qtbot, head_mesh):  # noqa: F811
    """The main window on the built-in head, exposed; closed (and checked closed) at the end."""
    from nurbsface.app.main import create_window

    win = create_window(None)
    win.ask_on_close = False
    win.resize(1280, 820)
    win.show()
    qtbot.waitExposed(win)
    win.ctl.flush()
    win.viewport.render_now()
    yield win
    win.close()
    assert win.viewport.closed
