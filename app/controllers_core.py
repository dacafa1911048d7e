"""Thin adapters from the editor to core APIs that are still landing (or may be absent).

Everything the editor needs from core goes through here, so that a core API change is fixed in
one place. Each function imports its core module lazily and raises a one-line
:class:`~nurbsface.core.errors.NurbsfaceError` when the piece is not there yet.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np

from nurbsface.core.errors import NurbsfaceError

ROOT = Path(__file__).resolve().parents[1]
MAKEHUMAN_HEAD = (ROOT / ".." / "shared" / "data" / "meshes" / "makehuman_head.obj").resolve()


def core_module(name: str):
    """``nurbsface.core.<name>`` or None when that module is not available."""
    try:
        return importlib.import_module(f"nurbsface.core.{name}")
    except ImportError:
        return None


def load_builtin_head():
    """The built-in head (core.head.load_default_head), else the MakeHuman head from shared data."""
    head = core_module("head")
    if head is not None and hasattr(head, "load_default_head"):
        try:
            return head.load_default_head()
        except (NurbsfaceError, OSError):
            pass
    from nurbsface.core.mesh import load_mesh

    if MAKEHUMAN_HEAD.exists():
        return load_mesh(MAKEHUMAN_HEAD)
    raise NurbsfaceError("no built-in head: resources/default_head.npz is missing (core/head.py)")


def load_mesh_file(path):
    from nurbsface.core.mesh import load_mesh

    return load_mesh(path)


def load_project_mesh(project):
    """The FaceMesh of a core Project (built-in head or its mesh file, with its landmarks)."""
    from nurbsface.core.mesh import load_landmarks

    path = project.mesh_path()
    mesh = load_builtin_head() if path is None else load_mesh_file(path)
    lm = project.landmarks
    if lm is not None:
        marks = dict(lm) if isinstance(lm, dict) else load_landmarks(lm, n_vertices=mesh.n_vertices) \
            if _accepts(load_landmarks, "n_vertices") else load_landmarks(lm)
        mesh.landmarks.update({k: int(v) for k, v in marks.items()})
    return mesh


def _accepts(fn, name: str) -> bool:
    import inspect

    try:
        return name in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


class Facs:
    """The FACS table (core/facs.py) seen by the editor, for the muscle names of the current set.

    :meth:`au_to_muscles` is the timeline's ``au_to_muscles``: ``{au: (n,) array}`` ->
    ``{muscle: (n,) array}``, vectorised over time with the table's saturating combination
    ``1 - prod(1 - i_k a_k)`` (core.facs.combine, elementwise).
    """

    def __init__(self):
        self.table = None
        self.known: list[str] = []
        mod = core_module("facs")
        if mod is not None:
            try:
                self.table = mod.load_facs()
            except Exception:  # noqa: BLE001 - the editor works without AUs
                self.table = None
        self._map: dict[str, list[tuple[str, float]]] = {}

    def set_muscles(self, names) -> None:
        """Bind to the muscle names of the current set (expands ``_*`` to both sides)."""
        self.known = list(names)
        known = set(self.known)
        self._map = {}
        if self.table is None:
            return
        for au, unit in self.table.aus.items():
            pairs = []
            for m, a in unit.muscles.items():
                try:
                    pairs += [(n, float(a)) for n in self.table._expand(m, known)]
                except ValueError:
                    continue  # the set lacks that muscle (e.g. an imported head's partial set)
            self._map[au] = pairs

    def au_ids(self) -> list[str]:
        return [] if self.table is None else list(self.table.aus)

    def au_rows(self) -> list[tuple[str, str, str]]:
        """(au id, slider label, description)."""
        if self.table is None:
            return []
        out = []
        for au, unit in self.table.aus.items():
            musc = ", ".join(sorted({m for m, _ in self._map.get(au, [])})) or "no muscle in this set"
            out.append((au, f"AU{au} {unit.name}", f"AU{au} {unit.name}: {musc}"))
        return out

    def expressions(self) -> list[str]:
        return [] if self.table is None else list(self.table.expressions)

    def expression(self, name: str) -> dict[str, float]:
        """AU intensities of an expression."""
        if self.table is None or name not in self.table.expressions:
            raise NurbsfaceError(f"unknown expression {name!r}")
        return dict(self.table.expressions[name].aus)

    def expression_muscles(self, name: str) -> dict[str, float]:
        """Direct muscle activations of an expression (names expanded for this set)."""
        e = self.table.expressions[name]
        out = {}
        for m, a in e.muscles.items():
            try:
                for n in self.table._expand(m, set(self.known)):
                    out[n] = float(a)
            except ValueError:
                continue
        return out

    def au_to_muscles(self, au_values):
        keep: dict[str, np.ndarray] = {}
        for au, val in au_values.items():
            key = str(au).upper().removeprefix("AU")
            pairs = self._map.get(key)
            if not pairs:
                continue
            v = np.asarray(val, dtype=float)
            for m, a in pairs:
                keep[m] = keep.get(m, 1.0) * (1.0 - np.clip(v * a, 0.0, 1.0))
        return {m: 1.0 - k for m, k in keep.items()}


def face_info_for(mesh):
    """A core.muscles.FaceInfo for ``mesh``: from its landmarks when it has them, else from its
    bounding box (y up, face toward +z), so that muscles can be added to any mesh. Built by
    keyword from ``FaceInfo.FIELDS`` (whatever subset of the known fields the class takes)."""
    import inspect

    from nurbsface.core.muscles import FaceInfo

    v = mesh.vertices
    lm = mesh.landmarks
    lo, hi = v.min(axis=0), v.max(axis=0)
    size = hi - lo
    if all(k in lm for k in ("eye_inner_l", "eye_inner_r", "mouth_corner_l", "mouth_corner_r")):
        origin = (v[lm["eye_inner_l"]] + v[lm["eye_inner_r"]]) / 2
        cl, cr = v[lm["mouth_corner_l"]], v[lm["mouth_corner_r"]]
        ub = v[lm["upper_lip_bottom"]] if "upper_lip_bottom" in lm else (cl + cr) / 2
        lt = v[lm["lower_lip_top"]] if "lower_lip_top" in lm else (cl + cr) / 2
        scale = float(np.linalg.norm(origin - (ub + lt) / 2))
    else:
        origin = np.array([(lo[0] + hi[0]) / 2, lo[1] + 0.62 * size[1], hi[2] - 0.15 * size[2]])
        scale = 0.22 * size[1]
        ub = lt = origin - (0.0, scale, -0.02 * size[2])
        cl, cr = ub + (0.2 * size[0], 0, -0.03 * size[2]), ub - (0.2 * size[0], 0, 0.03 * size[2])
    mouth = (ub + lt) / 2
    known = {"origin": origin, "axes": np.eye(3), "scale": scale, "mouth_center": mouth,
             "upper_lip_bottom": ub, "lower_lip_top": lt, "mouth_corner_l": cl, "mouth_corner_r": cr,
             "lip_gap": float(np.linalg.norm(ub - lt)),
             "jaw_pivot": np.array([origin[0], origin[1] - 0.6 * scale, origin[2] - 1.1 * scale])}
    params = [p for p in inspect.signature(FaceInfo).parameters if p != "self"]
    return FaceInfo(**{p: known[p] for p in params})


class MuscleAdapter:
    """The editor's view of a core MuscleSet bound to the head.

    Structure edits (add, delete, rename, duplicate, mirror) replace the whole set from a dict
    snapshot (``set_data``), so that undo is exact; parameter and control-point edits go through
    core commands (SetMuscleParam, MoveControlPoint) on ``muscle_set``. ``on_changed()`` is called
    after every change.
    """

    def __init__(self, muscle_set, mesh, on_changed):
        self.mesh = mesh
        self.on_changed = on_changed
        self.muscle_set = None
        self._install(muscle_set)

    def _install(self, ms) -> None:
        if self.muscle_set is not None:
            try:
                self.muscle_set.changed.disconnect(self._relay)
            except Exception:  # noqa: BLE001
                pass
        self.muscle_set = ms
        ms.bind(self.mesh)
        ms.changed.connect(self._relay)
        self._cache: dict[str, np.ndarray] = {}

    def _relay(self, name, field) -> None:
        self._cache.pop(name, None)
        self.on_changed()

    # -- data snapshots for structure edits
    def data(self) -> dict:
        return self.muscle_set.to_dict()

    def set_data(self, d: dict) -> None:
        from nurbsface.core.muscles import MuscleSet

        if d.get("muscles"):
            ms = MuscleSet.from_dict(d)
        else:
            ms = MuscleSet([], self.muscle_set.face, d.get("skin_groups", ["skin", "body"]),
                           name=d.get("name", "muscles"))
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
        return getattr(self.control(name), "TYPE", "control")

    def params(self, name) -> dict[str, tuple]:
        return dict(getattr(self.control(name), "PARAMS", {}))

    def control_points(self, name) -> np.ndarray | None:
        c = self.control(name)
        return np.asarray(c.control_points, float) if hasattr(c, "control_points") else None

    def curve_points(self, name, n: int = 48) -> np.ndarray | None:
        """(n, 3) polyline of the neutral NURBS curve (closed for a sphincter)."""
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


_PLACED: dict = {}  # the last template placement (placing takes ~1 s on the built-in head)


def muscles_for(project, mesh, on_changed):
    """A MuscleAdapter for the project's muscles, else the template placed on ``mesh`` (core
    placement), else an empty set; None when core.muscles is not available."""
    muscles = core_module("muscles")
    if muscles is None:
        return None
    ms = None
    try:
        ms = project.muscle_set()
    except Exception:  # noqa: BLE001 - a bad muscle dict was already rejected by Project.load
        ms = None
    key = (getattr(mesh, "name", ""), mesh.n_vertices, tuple(sorted(mesh.landmarks.items())))
    if ms is None and key in _PLACED:
        ms = muscles.MuscleSet.from_dict(_PLACED[key])
    if ms is None:
        placement = core_module("placement")
        for fn_name in ("place_template", "place_muscles", "template_for"):
            fn = getattr(placement, fn_name, None) if placement is not None else None
            if fn is not None:
                try:
                    kw = {}
                    if getattr(mesh, "name", "") == "default_head" and core_module("head") is not None:
                        c = core_module("head").default_head_constants()
                        kw["jaw_pivot"] = (np.asarray(c["jaw_pivot_l"]) + np.asarray(c["jaw_pivot_r"])) / 2
                    ms = fn(mesh, **kw)
                    _PLACED.clear()
                    _PLACED[key] = ms.to_dict()
                    break
                except Exception:  # noqa: BLE001 - e.g. landmarks missing: start empty
                    ms = None
    if ms is None:
        ms = muscles.MuscleSet([], face_info_for(mesh))
    return MuscleAdapter(ms, mesh, on_changed)


def store_muscles(project, adapter) -> None:
    """Put the edited muscle set back into the project before saving."""
    if adapter is not None and project.muscles is not adapter.muscle_set:
        project.muscles = adapter.muscle_set


def lip_state_for(project):
    return None
