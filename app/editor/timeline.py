"""Wiring of the timeline panel's edit controls to the :class:`EditorController`.

:func:`bind_timeline_panel` connects, for the main window's ``_connect``:

- ``TimelineView.eventEdited(id, changes)`` -> :meth:`EditorController.edit_event` (a handle or
  the intensity of an AU event dragged, or the event dialog; merged into one undo step, the
  view's ``dragFinished`` already ends the run);
- ``TimelineView.statusMessage`` -> the controller's ``status``;
- ``TimelinePanel.lipOffsetChanged(s)`` -> :meth:`EditorController.set_lip_offset`,
  ``lipOffsetFinished`` -> ``end_drag``; and back: the spin box shows the lip source's offset on
  every timeline change (undo included).

Every slot is guarded (:func:`.slots.guarded`): an exception is logged and reported through
``ctl.error``, never raised into Qt.
"""

from __future__ import annotations

from .slots import guarded


def _guarded(ctl, fn):
    return guarded(fn, ctl.error.emit, what="timeline edit")


def bind_timeline_panel(ctl, panel) -> None:
    """Connect ``panel`` (a :class:`~nurbsface.widgets.timelinedock.TimelinePanel`) to ``ctl``."""
    view = panel.view
    view.eventEdited.connect(_guarded(ctl, lambda i, ch: ctl.edit_event(int(i), dict(ch))))
    view.statusMessage.connect(ctl.status)
    panel.lipOffsetChanged.connect(_guarded(ctl, ctl.set_lip_offset))
    panel.lipOffsetFinished.connect(_guarded(ctl, ctl.end_drag))

    def show_offset():
        tl = ctl.timeline
        if tl is not None:
            panel.set_lip_offset(
                tl.lip_source.offset if tl.lip_source is not None else None, tl.fps
            )

    ctl.timelineChanged.connect(_guarded(ctl, show_offset))
    ctl.lipChanged.connect(_guarded(ctl, show_offset))
