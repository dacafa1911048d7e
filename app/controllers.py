"""The editor's controller: owns the document (mesh, muscles, timeline, activations), runs every edit
through the undo stack, and tells the views what changed.

Data flow: a widget asks the controller for an edit -> the controller pushes a core Command on the
:class:`~nurbsface.app.undo.EditorUndoStack` -> the command mutates a core model -> the model's
event (or the command's callback) marks the controller dirty -> one 0 ms QTimer later the mesh is
deformed once and the viewport's points are moved in place. Many events in one event-loop turn give
one deformation and one render.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
from nurbsface.core.errors import NurbsfaceError
from PySide6.QtCore import QObject, QTimer, Signal

from . import controllers_core as cc
from .undo import EditorUndoStack

log = logging.getLogger(__name__)


class EditorController(QObject):
    """Document state + edits. Signals carry no heavy payloads; views read the state back."""

    meshReplaced = Signal()          # a new mesh (structure) is in place
    deformed = Signal()              # self.vertices changed (after coalescing)
    musclesChanged = Signal()        # muscle set structure or parameters changed
    selectionChanged = Signal()      # selected muscle / control point changed
    activationsChanged = Signal()    # AU / muscle slider values changed
    timeChanged = Signal(float)      # playhead moved (seconds)
    timelineChanged = Signal()       # tracks/keys/events changed
    documentChanged = Signal()       # path / dirty flag changed (title bar)
    error = Signal(str)              # a one-line message for the user
    status = Signal(str)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.undo_stack = EditorUndoStack(self)
        self.undo_stack.failed.connect(self.error)
        self.undo_stack.cleanChanged.connect(lambda _c: self.documentChanged.emit())
        self.mesh = None
        self.rest: np.ndarray | None = None
        self.vertices: np.ndarray | None = None
        self.path: Path | None = None
        self.time = 0.0
        self.last_deform_s = 0.0
        self._dirty = False
        self._deform_timer = QTimer(self)
        self._deform_timer.setSingleShot(True)
        self._deform_timer.setInterval(0)
        self._deform_timer.timeout.connect(self._flush)

    # ------------------------------------------------------------------ mesh / document
    def load_builtin(self) -> None:
        self.set_mesh(cc.load_builtin_head())

    def set_mesh(self, mesh) -> None:
        self.mesh = mesh
        self.rest = np.asarray(mesh.vertices, dtype=float)
        self.vertices = self.rest.copy()
        self.meshReplaced.emit()
        self.mark_dirty()

    def import_mesh(self, path) -> bool:
        """Load a mesh file as the head; False (and an error signal) when it cannot be read."""
        try:
            mesh = cc.load_mesh_file(path)
        except (NurbsfaceError, OSError) as exc:
            self.error.emit(str(exc))
            return False
        self.undo_stack.clear()
        self.set_mesh(mesh)
        self.status.emit(f"imported {Path(path).name}: {mesh.n_vertices} vertices")
        return True

    @property
    def modified(self) -> bool:
        return not self.undo_stack.isClean()

    # ------------------------------------------------------------------ deformation
    def compute_vertices(self) -> np.ndarray:
        """Deformed skin (n, 3) for the current activations; the rest shape without muscles."""
        return self.rest

    def mark_dirty(self) -> None:
        """Schedule one deformation + view update (coalesced, 0 ms timer)."""
        self._dirty = True
        self._deform_timer.start()

    def flush(self) -> None:
        """Run a pending deformation now (tests, latency measurements)."""
        self._deform_timer.stop()
        self._flush()

    def _flush(self) -> None:
        if not self._dirty or self.rest is None:
            return
        self._dirty = False
        try:
            t0 = time.perf_counter()
            self.vertices = np.asarray(self.compute_vertices(), dtype=float)
            self.last_deform_s = time.perf_counter() - t0
            self.deformed.emit()
        except Exception as exc:  # noqa: BLE001 - never raise in a timer slot
            log.exception("deformation failed")
            self.error.emit(f"deformation failed: {exc}")

    def shutdown(self) -> None:
        self._deform_timer.stop()
