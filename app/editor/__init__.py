"""The editor's non-widget side, one room per concept (no layout here: that is
:mod:`nurbsface.app.mainwindow` and :mod:`nurbsface.widgets`):

- :mod:`.document`  the :class:`EditorController`: the open project, edits through the undo
  stack, the playhead and slider pose, the head posed through the core engine
  (:class:`nurbsface.core.scene.Scene`, the same evaluation as the CLI and the exporters);
- :mod:`.muscles`   the editor's view of the project's muscle set (:class:`MuscleAdapter`);
- :mod:`.facs`      the FACS table as the AU panel shows it (:class:`FacsView`);
- :mod:`.lipreview` lip-sync review: video import in the background, per-frame fidelity, bake;
- :mod:`.live`      live mode: a camera or a video drives the head through the core streaming
  driver (:class:`nurbsface.core.lipsync.LipStream`);
- :mod:`.timeline`  wiring of the timeline panel's edit controls;
- :mod:`.slots`     the one slot guard (a Qt slot never raises).
"""

from .document import EditorController

__all__ = ["EditorController"]
