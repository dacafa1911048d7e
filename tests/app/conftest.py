"""Fixtures for the editor window tests (see tests/widgets/conftest.py for the leak checks)."""

from __future__ import annotations

import pytest

from tests.widgets.conftest import head_mesh, no_leaks, viewport  # noqa: F401 - re-exported fixtures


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
