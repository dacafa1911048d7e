"""GUI fixtures (pytest-qt, run under ``xvfb-run -a``; QT_QPA_PLATFORM=offscreen cannot host a
QtInteractor). Every test here fails if it leaves an open QtInteractor or a running QTimer behind
(after pyvistaqt's own conftest)."""

from __future__ import annotations

import gc
import os

import pytest

if os.environ.get("QT_QPA_PLATFORM") == "offscreen":  # pragma: no cover - a misconfigured run
    pytest.skip(
        "GUI tests need an X server (xvfb-run -a), not QT_QPA_PLATFORM=offscreen",
        allow_module_level=True,
    )


def open_interactors() -> list:
    """QtInteractors alive and not closed."""
    from pyvistaqt import QtInteractor

    out = []
    for o in gc.get_objects():
        try:
            if isinstance(o, QtInteractor) and not getattr(o, "_closed", True) and o not in out:
                out.append(o)
        except (ReferenceError, RuntimeError):
            pass
    return out


def active_timers() -> list:
    """QTimers (with a Python wrapper) still running."""
    import shiboken6
    from PySide6.QtCore import QTimer

    out = []
    for o in gc.get_objects():
        try:
            if isinstance(o, QTimer) and shiboken6.isValid(o) and o.isActive():
                out.append(o)
        except (ReferenceError, RuntimeError):
            pass
    return out


@pytest.fixture(autouse=True)
def _no_lod_prebuild(monkeypatch):
    """Most test windows never play: no background decimation of a coarse head per viewport
    (it is built on first use instead; test_viewport checks the prebuild)."""
    from nurbsface.widgets.viewport import Viewport

    monkeypatch.setattr(Viewport, "PREBUILD_LOD", False)


@pytest.fixture(autouse=True)
def no_leaks(qapp):
    """Fail the test if it leaks a QtInteractor or leaves a QTimer running."""
    before_i = {id(o) for o in open_interactors()}
    before_t = {id(t) for t in active_timers()}
    yield
    qapp.processEvents()
    leaked_i = [o for o in open_interactors() if id(o) not in before_i]
    leaked_t = [t for t in active_timers() if id(t) not in before_t]
    for o in leaked_i:  # clean up so that one leak does not cascade into the next tests
        o.close()
    for t in leaked_t:
        t.stop()
    assert not leaked_i, f"test leaked {len(leaked_i)} open QtInteractor(s)"
    assert not leaked_t, (
        f"test left {len(leaked_t)} QTimer(s) running: {[t.objectName() or t for t in leaked_t]}"
    )


@pytest.fixture(scope="session")
def head_mesh():
    from nurbsface.core.head import load_default_head as load_builtin_head

    try:
        return load_builtin_head()
    except Exception as exc:  # noqa: BLE001
        pytest.skip(f"SHARED-DATA-MISSING: no built-in head ({exc})")


@pytest.fixture
def viewport(qtbot, head_mesh):
    """A Viewport showing the built-in head, exposed, closed at the end."""
    from nurbsface.widgets.viewport import Viewport

    vp = Viewport()
    vp.resize(640, 560)
    vp.show()
    qtbot.waitExposed(vp)
    vp.set_mesh(head_mesh)
    vp.render_now()
    yield vp
    vp.close()
    assert vp.closed
