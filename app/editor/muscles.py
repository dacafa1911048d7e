"""The editor's view of the project's muscle set (:class:`MuscleAdapter`): the protocol the core
commands edit, structure edits as whole-set snapshots, the influence highlight."""

from __future__ import annotations

import numpy as np

from nurbsface.core.muscles import MuscleSet
from nurbsface.core.placement import muscles_for


class MuscleAdapter:
    """The editor's view of a core MuscleSet bound to the head.

    The set is the project's own (``project.muscles``, a core MuscleSet): structure edits (add,
    delete, rename, duplicate, mirror) replace the whole set from a dict snapshot (``set_data``),
    so that undo is exact, and put the new set into the project; parameter and control-point
    edits go through core commands (SetMuscleParam, MoveControlPoint) on ``muscle_set``.
    ``on_changed()`` is called after every change.
    """

    def __init__(self, project, mesh, on_changed):
        self.project = project
        self.mesh = mesh
        self.on_changed = on_changed
        self.muscle_set = None
        self._install(muscles_for(mesh, project, empty_ok=True))

    def _install(self, ms) -> None:
        if self.muscle_set is not None:
            self.muscle_set.changed.disconnect(self._relay)
        self.muscle_set = ms
        ms.bind(self.mesh)
        ms.changed.connect(self._relay)
        if self.project.muscles is not ms:
            self.project.muscles = ms
        self._cache: dict[str, np.ndarray] = {}
        self._curves: dict[str, tuple[int, np.ndarray | None]] = {}

    def _relay(self, name, field) -> None:
        self._cache.pop(name, None)
        if name in self._curves:
            self._curves.pop(name, None)
        else:  # a change not tied to one known muscle: drop every cached curve
            self._curves.clear()
        self.on_changed()

    # -- data snapshots for structure edits
    def data(self) -> dict:
        return self.muscle_set.to_dict()

    def set_data(self, d: dict) -> None:
        if d.get("muscles"):
            ms = MuscleSet.from_dict(d)
        else:
            ms = MuscleSet(
                [],
                self.muscle_set.face,
                d.get("skin_groups", ["skin", "body"]),
                name=d.get("name", "muscles"),
            )
        self._install(ms)
        self.on_changed()

    # -- the MuscleSet editing protocol of core commands (SetMuscleParam, MoveControlPoint):
    # commands hold this adapter, which outlives structure edits that replace the set.
    def get_param(self, name, param):
        return self.muscle_set.get_param(name, param)

    def set_param(self, name, param, value):
        return self.muscle_set.set_param(name, param, value)

    def get_control_point(self, name, index):
        return self.muscle_set.get_control_point(name, index)

    def set_control_point(self, name, index, xyz):
        return self.muscle_set.set_control_point(name, index, xyz)

    # -- access
    @property
    def names(self) -> list[str]:
        return list(self.muscle_set.names)

    def control(self, name):
        return self.muscle_set[name]

    def kind(self, name) -> str:
        return self.control(name).TYPE

    def params(self, name) -> dict[str, tuple]:
        return dict(self.control(name).PARAMS)

    def control_points(self, name) -> np.ndarray | None:
        c = self.control(name)
        return np.asarray(c.control_points, float) if hasattr(c, "control_points") else None

    def curve_points(self, name, n: int = 48) -> np.ndarray | None:
        """(n, 3) polyline of the neutral NURBS curve (closed for a sphincter); cached until the
        muscle changes (a selection change redraws the overlay without evaluating every curve)."""
        hit = self._curves.get(name)
        if hit is None or hit[0] != n:
            hit = self._curves[name] = (n, self._curve_points(name, n))
        return hit[1]

    def _curve_points(self, name, n: int) -> np.ndarray | None:
        c = self.control(name)
        try:
            cur = c.curve()
        except Exception:  # noqa: BLE001 - a half-edited muscle has no curve yet
            return None
        if cur is None:
            return None
        closed = getattr(cur, "closed", False)
        u = np.linspace(0.0, 1.0, n, endpoint=not closed)
        pts = np.asarray(cur.evaluate(u), float).reshape(-1, 3)
        return np.vstack([pts, pts[:1]]) if closed else pts

    def influence(self, name) -> np.ndarray:
        """Per-vertex weight in [0, 1] of the muscle's region: displacement at full activation,
        normalised (the highlight on the skin)."""
        if name in self._cache:
            return self._cache[name]
        n = self.mesh.n_vertices
        w = np.zeros(n)
        try:
            disp = self.muscle_set.displacements({name: 1.0})
            mag = np.linalg.norm(disp, axis=1)
            if mag.max() > 0:
                w = np.sqrt(mag / mag.max())
            idx = self.muscle_set.influenced(name)
            w[idx] = np.maximum(w[idx], 0.12)
        except Exception:  # noqa: BLE001
            pass
        self._cache[name] = w
        return w

    def deform(self, activations: dict[str, float]) -> np.ndarray:
        """Deformed vertices (n, 3); unknown names dropped, values clipped to [0, 1]."""
        names = set(self.muscle_set.names)
        acts = {k: min(1.0, max(0.0, float(v))) for k, v in activations.items() if k in names}
        return self.muscle_set.deform(acts)
