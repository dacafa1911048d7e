"""The 3D viewport: one pyvistaqt ``QtInteractor`` showing the skin, muscle curves and control points.

Lifetime rules (ARCHITECTURE.md, "Views"): ``auto_update=False``; renders are requested with
:meth:`Viewport.request_render` and coalesced by a 0 ms single-shot QTimer; head points are updated
in place (the same ``pyvista.PolyData``); :meth:`Viewport.close` stops the timer and closes the
plotter, after which nothing renders. VTK is touched on the GUI thread only.

Mouse (in addition to VTK's trackball: left drag orbits, shift+left or middle pans, wheel or right
drag zooms):

- in *pick mode* (or with Ctrl held) a left click on the skin emits :attr:`vertexPicked` with the
  nearest mesh vertex; a left press within ``GRAB_PX`` pixels of a drawn control point of the
  selected muscle starts a drag: the point slides along the surface (``controlPointDragged``
  per move, ``dragFinished`` on release).
"""

from __future__ import annotations

import logging
import time

import numpy as np
from PySide6.QtCore import QEvent, QObject, Qt, QTimer, Signal
from PySide6.QtWidgets import QVBoxLayout, QWidget

log = logging.getLogger(__name__)

GRAB_PX = 9.0
CURVE_RGB = (70, 160, 255)
CURVE_SELECTED_RGB = (255, 210, 60)
POINT_RGB = (40, 110, 230)
POINT_SELECTED_RGB = (255, 120, 30)
PENDING_RGB = (90, 230, 120)
HIGHLIGHT_RGB = np.array((255, 70, 60), dtype=float)


class FastNormals:
    """Area-weighted vertex normals of a fixed triangle topology, per frame in a few array ops:
    face normals (cross products, (m, 3)) summed onto vertices with a precomputed sparse
    incidence matrix (n x m). ~5x faster than vtkPolyDataNormals on the built-in head, and the
    same result as core.mesh.vertex_normals (area weighting) for a consistent mesh.

    In float32 by default (``dtype``): OpenGL gets float32 normals anyway, and the gathers and
    cross products of 127k faces take about half the time of float64 (within ~1e-5 of the
    float64 result)."""

    #: recompute everything (no accumulated rounding) every this many incremental updates
    FULL_EVERY = 200
    #: a full pass when more than 1/this of the vertices moved (a partial update costs about as
    #: much per face as the full pass, plus a fixed part)
    PARTIAL_FRACTION = 8

    def __init__(self, faces: np.ndarray, n_vertices: int, dtype=np.float32):
        from scipy.sparse import csr_matrix

        f = np.asarray(faces, dtype=np.int64)
        m = len(f)
        self.n = int(n_vertices)
        self.dtype = np.dtype(dtype)
        self.f0, self.f1, self.f2 = (np.ascontiguousarray(f[:, k]) for k in range(3))
        self.A = csr_matrix(
            (np.ones(3 * m, dtype=self.dtype), (f.ravel(), np.repeat(np.arange(m), 3))),
            shape=(n_vertices, m),
        )
        # incremental state: the last vertices, their face normals and unnormalised sums
        self._last: np.ndarray | None = None
        self._fn: np.ndarray | None = None
        self._sum: np.ndarray | None = None
        self._unit: np.ndarray | None = None
        self._since_full = 0
        self._Acsc = None  # column-sliceable copy of A (partial updates), made on first use

    def _face_normals(self, x, y, z, f0, f1, f2) -> np.ndarray:
        ax, ay, az = x[f0], y[f0], z[f0]
        e1x, e1y, e1z = x[f1] - ax, y[f1] - ay, z[f1] - az
        e2x, e2y, e2z = x[f2] - ax, y[f2] - ay, z[f2] - az
        fn = np.empty((len(f0), 3), dtype=self.dtype)
        fn[:, 0] = e1y * e2z - e1z * e2y
        fn[:, 1] = e1z * e2x - e1x * e2z
        fn[:, 2] = e1x * e2y - e1y * e2x
        return fn

    @staticmethod
    def _normalise(n: np.ndarray) -> np.ndarray:
        ln = np.sqrt(np.einsum("ij,ij->i", n, n))
        ln[ln < 1e-20] = 1.0
        return n / ln[:, None]

    def full(self, v: np.ndarray) -> np.ndarray:
        """(n, 3) vertices -> (n, 3) unit normals, all faces recomputed (resets the state)."""
        v = np.asarray(v, dtype=float)
        x, y, z = np.ascontiguousarray(v.T, dtype=self.dtype)
        self._fn = self._face_normals(x, y, z, self.f0, self.f1, self.f2)
        self._sum = self.A @ self._fn
        self._unit = self._normalise(self._sum)
        self._last = v.copy()
        self._since_full = 0
        return self._unit.copy()

    def __call__(self, v: np.ndarray) -> np.ndarray:
        """(n, 3) vertices -> (n, 3) unit normals (a new array). Only the faces around vertices
        that moved since the last call are recomputed (an expression or a muscle moves part of
        the head); a large change, a new shape or every FULL_EVERY calls recompute all."""
        v = np.asarray(v, dtype=float)
        if self._last is None or v.shape != self._last.shape or self._since_full >= self.FULL_EVERY:
            return self.full(v)
        moved_mask = (v != self._last).any(axis=1)
        n_moved = int(np.count_nonzero(moved_mask))
        if n_moved == 0:
            return self._unit.copy()
        if n_moved > self.n // self.PARTIAL_FRACTION:
            return self.full(v)
        fidx = np.flatnonzero(moved_mask[self.f0] | moved_mask[self.f1] | moved_mask[self.f2])
        f0, f1, f2 = self.f0[fidx], self.f1[fidx], self.f2[fidx]
        x, y, z = np.ascontiguousarray(v.T, dtype=self.dtype)
        fn = self._face_normals(x, y, z, f0, f1, f2)
        d = fn - self._fn[fidx]
        self._fn[fidx] = fn
        if self._Acsc is None:
            self._Acsc = self.A.tocsc()
        self._sum += self._Acsc[:, fidx] @ d
        hit = np.zeros(self.n, dtype=bool)
        hit[f0] = True
        hit[f1] = True
        hit[f2] = True
        touched = np.flatnonzero(hit)
        self._unit[touched] = self._normalise(self._sum[touched])
        self._last[moved_mask] = v[moved_mask]
        self._since_full += 1
        return self._unit.copy()


def coarse_faces(
    rest: np.ndarray,
    faces_all: np.ndarray,
    groups: list,
    keep: float,
    keep_small: float,
    min_faces: int,
    return_groups: bool = False,
):
    """(k, 3) triangles over vertex indices of ``rest``: the coarse head of a level of detail
    (``return_groups``: and (k,) the index into ``groups`` each triangle comes from, or
    ``len(groups)`` for the faces of no group).

    Each face group (skin, eyes, teeth, ...) is simplified on its own, so that an eyelid and the
    eyeball under it never merge; groups under ``min_faces`` are kept whole, the others keep
    ``keep`` (the large ones) or ``keep_small`` of their triangles. vtkDecimatePro keeps the
    topology and the boundaries (the mouth slit, the eye openings) and its points are mesh
    vertices: vertex clustering merged the upper and lower lips of the closed rest mouth, so an
    open mouth played as a closed slab. No GL: safe off the GUI thread."""
    import pyvista as pv
    import vtk
    from scipy.spatial import cKDTree

    from nurbsface.core.render import polydata

    covered = np.zeros(len(faces_all), bool)
    for g in groups:
        covered[g] = True
    groups = list(groups)
    if not groups or not covered.all():
        groups.append(np.flatnonzero(~covered))
    parts, labels = [], []
    for gi, g in enumerate(groups):
        gf = faces_all[g]
        labels.append(gi)
        if len(gf) < min_faces:
            parts.append(gf)
            continue
        dp = vtk.vtkDecimatePro()
        dp.SetInputData(polydata(rest, gf))
        dp.SetTargetReduction(1.0 - (keep if len(gf) >= 20 * min_faces else keep_small))
        dp.PreserveTopologyOn()
        dp.BoundaryVertexDeletionOff()
        dp.SplittingOff()
        dp.Update()
        dec = pv.wrap(dp.GetOutput())
        if dec.n_cells == 0:
            parts.append(gf)
            continue
        tri = np.asarray(dec.faces).reshape(-1, 4)[:, 1:]
        gv = np.unique(gf)  # the decimated points are this group's own vertices
        _, j = cKDTree(rest[gv]).query(np.asarray(dec.points))
        parts.append(gv[j][tri])
    f = np.concatenate(parts)
    lab = np.concatenate([np.full(len(p), gi, np.int64) for gi, p in zip(labels, parts)])
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f, lab = f[ok], lab[ok]
    # wind every coarse triangle like the surface under it
    vn = FastNormals(faces_all, len(rest))(rest)
    fn = np.cross(rest[f[:, 1]] - rest[f[:, 0]], rest[f[:, 2]] - rest[f[:, 0]])
    flip = np.einsum("ij,ij->i", fn, vn[f].sum(axis=1)) < 0
    f[flip] = f[flip][:, ::-1]
    return (f, lab) if return_groups else f


def _fill_overlay_poly(target, group: list, lines: bool) -> None:
    """Replace ``target``'s points and its line (``lines``) or vertex cells by ``group``: a
    list of (k, 3) polylines or point sets, through VTK arrays made from numpy."""
    import vtk
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    pts = np.ascontiguousarray(np.vstack(group), dtype=float)
    vp = vtk.vtkPoints()
    vp.SetData(numpy_to_vtk(pts, deep=True))
    sizes = np.array([len(c) for c in group]) if lines else np.ones(len(pts), np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    cells = vtk.vtkCellArray()
    cells.SetData(
        numpy_to_vtkIdTypeArray(offsets, deep=True),
        numpy_to_vtkIdTypeArray(np.arange(len(pts), dtype=np.int64), deep=True),
    )
    target.SetPoints(vp)
    if lines:
        target.SetVerts(vtk.vtkCellArray())
        target.SetLines(cells)
    else:
        target.SetLines(vtk.vtkCellArray())
        target.SetVerts(cells)
    target.Modified()


class _MouseFilter(QObject):
    """Intercepts mouse/key events on the interactor before VTK sees them."""

    def __init__(self, viewport: Viewport):
        super().__init__(viewport)
        self.vp = viewport

    def eventFilter(self, obj, ev):  # noqa: N802 - Qt API
        try:
            t = ev.type()
            if t in (QEvent.KeyPress, QEvent.KeyRelease):
                # VTK's style binds 'e'/'q' to exit, 'w' to wireframe, ...: keep keys for Qt shortcuts.
                ev.ignore()
                return True
            if t == QEvent.MouseButtonPress and ev.button() == Qt.LeftButton:
                return self.vp._on_press(ev)
            if t == QEvent.MouseMove and self.vp._dragging is not None:
                return self.vp._on_drag(ev)
            if (
                t == QEvent.MouseButtonRelease
                and ev.button() == Qt.LeftButton
                and self.vp._dragging is not None
            ):
                return self.vp._on_release(ev)
        except Exception:  # noqa: BLE001 - a Qt callback must never raise
            log.exception("viewport mouse handling failed")
        return False


class Viewport(QWidget):
    """A QtInteractor with the head, the muscle overlay and vertex picking.

    Signals
    -------
    vertexPicked(int) : mesh vertex index under a pick click.
    controlPointDragged(str, int, int) : muscle name, control point index, vertex under the cursor.
    dragFinished() : the mouse was released after a control-point drag.
    rendered(float) : seconds spent in the last render (for the latency read-outs).
    refined() : the full head is back after a scrub's coarse one (:meth:`hold_lod`).
    """

    vertexPicked = Signal(int)
    controlPointDragged = Signal(str, int, int)
    dragFinished = Signal()
    rendered = Signal(float)
    refined = Signal()

    def __init__(
        self,
        parent=None,
        *,
        view: str = "front",
        interactive: bool = True,
        cull_to_view: bool = False,
    ):
        super().__init__(parent)
        from pyvistaqt import QtInteractor

        from nurbsface.core import render as core_render

        self._render_mod = core_render
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        # multi_samples=0: 4x MSAA costs ~3.5x the render time under Mesa's software renderer.
        self.plotter = QtInteractor(self, auto_update=False, multi_samples=0)
        lay.addWidget(self.plotter)
        self.plotter.set_background([c / 255 for c in core_render.BACKGROUND])
        # Key + fill camera lights (core.render.add_lights): the offscreen renders' lighting, and
        # a third cheaper per frame than pyvista's five-light kit under a software renderer.
        core_render.add_lights(self.plotter)
        self.plotter._key_press_event_callbacks.clear() if hasattr(
            self.plotter, "_key_press_event_callbacks"
        ) else None
        self._filter = _MouseFilter(self)
        self.plotter.installEventFilter(self._filter)
        self.interactive = interactive
        # a fixed camera (the review panel's lower-face view) draws only the triangles it can
        # see (core.render.visible_subset, with a margin for the motion and the view's aspect)
        self.cull_to_view = bool(cull_to_view) and not interactive
        self._used: np.ndarray | None = None  # full-mesh vertex indices of the drawn subset
        self._full_mesh = None
        self.pick_mode = False
        self._closed = False
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(0)
        self._timer.timeout.connect(self._do_render)
        self.mesh = None
        self.head = None
        self._view = view
        self._base_rgb: np.ndarray | None = None
        self._overlay_actors: list = []
        self._cps: list[tuple[str, np.ndarray]] = []  # (muscle, (m,3)) of the selected muscle
        self._selected_muscle: str | None = None
        self._dragging: tuple[str, int] | None = None
        self._picker = None
        self.last_render_s = 0.0
        self.render_count = 0
        self._lod = None  # (poly, actor, vertex idx (k,), FastNormals) of the coarse head
        self._lod_on = False
        self._full_pending: np.ndarray | None = None  # vertices the full head has not shown yet
        self.lod_shared_normals = 0  # coarse-head updates that took another view's normals

    # ------------------------------------------------------------------ scene
    def set_mesh(
        self, mesh, vertices: np.ndarray | None = None, *, reset_camera: bool = True
    ) -> None:
        """Show ``mesh`` (a FaceMesh): replaces the head actor (structure change only)."""
        if self._closed:
            return
        self._full_mesh, self._used = mesh, None
        if self.cull_to_view:
            full = np.asarray(mesh.vertices if vertices is None else vertices, dtype=float)
            mesh, self._used = self._visible_mesh(mesh)
            if self._used is not None:
                self._full_vertices = full
                vertices = full[self._used]
        self.mesh = mesh
        for _piece, actor, _sub in self._lod_pieces:
            self.plotter.remove_actor(actor, render=False)
        self._lod_pieces = []
        self._lod, self._lod_on, self._full_pending = None, False, None
        self._lod_job = None
        self._lod_held = False
        if self.__dict__.get("_refine_timer") is not None:
            self._refine_timer.stop()
        self.head = self._render_mod.add_head(self.plotter, mesh, vertices)
        self.head.set_backface_culling(self.BACKFACE_CULLING)
        self._base_rgb = np.asarray(self.head.poly.point_data["rgb"]).copy()
        self.__dict__.pop("_highlight_last", None)
        self._normals = FastNormals(mesh.faces, mesh.n_vertices)
        self._update_normals()
        import vtk

        self._picker = vtk.vtkCellPicker()
        self._picker.SetTolerance(0.0005)
        self._picker.PickFromListOn()
        self._picker.AddPickList(self.head.actor)
        if reset_camera:
            self.set_preset(self._view)
        if self.PREBUILD_LOD:
            self._start_lod_faces()
        self.request_render()

    def set_vertices(
        self, vertices: np.ndarray, render: bool = True, *, normals: np.ndarray | None = None
    ) -> None:
        """Move the head's points in place (n, 3) and schedule a render (unless ``render``
        is False: the caller renders). ``normals`` (n, 3): the point normals of ``vertices``
        already computed by another view of the same mesh (:meth:`normals_for`), so that two
        views of one head compute them once."""
        if self._closed or self.head is None:
            return
        if self._used is not None and len(vertices) == self._full_mesh.n_vertices:
            self._full_vertices = np.asarray(vertices)
            vertices = self._full_vertices[self._used]
            normals = None if normals is None else np.asarray(normals)[self._used]
        if self._lod_on:
            # level of detail while dragging / playing: only the coarse head follows; the full
            # one catches up when set_lod(False) ends the interaction
            self._full_pending = np.array(vertices, dtype=float, copy=True)
            poly, _actor, idx, fast = self._lod
            # straight into the VTK arrays (pyvista's attribute access cost ~1 ms a frame)
            from vtkmodules.util.numpy_support import vtk_to_numpy

            pts = poly.GetPoints().GetData()
            pv_ = vtk_to_numpy(pts)
            np.take(self._full_pending, idx, axis=0, out=pv_)
            pts.Modified()
            arr = poly.GetPointData().GetArray("Normals")
            view = vtk_to_numpy(arr)
            if normals is not None and np.shape(normals) == np.shape(vertices):
                # the full head's normals at the coarse head's vertices (another view computed
                # them): no second pass, and the shading of the full head
                np.take(np.asarray(normals, dtype=view.dtype), idx, axis=0, out=view)
                self.lod_shared_normals += 1
            else:
                view[:] = fast(pv_)
            arr.Modified()
            poly.Modified()
            self._lod_push()
        else:
            self._full_pending = None
            self.head.poly.points[:] = vertices
            if normals is not None and np.shape(normals) == np.shape(vertices):
                self.head.poly.point_data["Normals"] = normals
                self.head.poly.point_data.active_normals_name = "Normals"
            else:
                self._update_normals()
            self.head.sync()
        if render:
            self.request_render()

    #: Skip triangles facing away from the camera (VTK backface culling): a closed head's back
    #: faces are hidden anyway, and a software renderer spends about a third of a frame shading
    #: them (measured on the built-in head: 42 -> 27 ms). What changes on screen: the inside of
    #: an open cut (a MakeHuman head's neck) is not drawn (see the README, "Editor: design
    #: choices").
    BACKFACE_CULLING = True

    #: the part of each face group's triangles the coarse head keeps: a software renderer's
    #: time goes with the triangle count (~0.4 us a triangle under llvmpipe, whatever the
    #: view's size). The skin keeps LOD_KEEP, smaller groups (eyes, teeth) LOD_KEEP_SMALL,
    #: groups under LOD_MIN_FACES are kept whole.
    LOD_KEEP = 0.2
    LOD_KEEP_SMALL = 0.4
    LOD_MIN_FACES = 1000

    #: a view this small for its mesh (more triangles than TRIS_PER_PIXEL times its pixels:
    #: the review panel's narrow head) always shows the coarse head; its picture is the same
    #: at that size, at a fraction of the render time
    TRIS_PER_PIXEL = 1.0

    def _too_small(self) -> bool:
        if self.mesh is None or not self.isVisible():
            return False
        ratio = self.plotter.devicePixelRatioF() or 1.0
        px = max(self.plotter.width() * self.plotter.height() * ratio * ratio, 1.0)
        return self.mesh.n_faces > self.TRIS_PER_PIXEL * px

    def resizeEvent(self, ev) -> None:  # noqa: N802
        super().resizeEvent(ev)
        if self.head is not None and not self._closed:
            if self.cull_to_view and self._recull_due():
                # a fixed view culled for another shape: cull again once the resizing stops
                t = self.__dict__.get("_recull_timer")
                if t is None:
                    t = self._recull_timer = QTimer(self)
                    t.setObjectName("viewport re-cull")
                    t.setSingleShot(True)
                    t.setInterval(self.RECULL_MS)
                    t.timeout.connect(self._recull)
                t.start()
            self._apply_lod()

    #: a resized fixed view is culled again this long after the last resize
    RECULL_MS = 150

    def set_lod(self, on: bool) -> None:
        """Show a coarse head (``on``) while a slider is dragged or the animation plays; back
        to the full head (with the latest vertices) when it ends (unless the view is too small
        for the full head: :attr:`TRIS_PER_PIXEL`). Built on first use."""
        self._lod_asked = bool(on)
        self._apply_lod()

    _lod_asked = False
    _lod_held = False

    #: a scrub (a click on the timeline or the lip plot, an arrow key, a drag's release) shows
    #: the coarse head at once and the full head this long after the last one: progressive
    #: refinement, so that stepping through frames answers at the coarse head's cost and a
    #: resting playhead shows the full head (README, "Editor: design choices")
    REFINE_MS = 300

    def hold_lod(self) -> None:
        """Show the coarse head from the next render on (the caller is about to move the head:
        no render of the old pose), and the full head (with the latest vertices) once
        :attr:`REFINE_MS` pass without another call (then ``refined`` is emitted)."""
        if self._closed or self.head is None:
            return
        t = self.__dict__.get("_refine_timer")
        if t is None:
            t = self._refine_timer = QTimer(self)
            t.setObjectName("viewport refine")
            t.setSingleShot(True)
            t.timeout.connect(self.refine_now)
        t.setInterval(self.REFINE_MS)
        self._lod_held = True
        self._apply_lod(render=False)  # (a first use builds the coarse head: then the wait)
        t.start()

    def refine_now(self) -> None:
        """End a :meth:`hold_lod` at once (no-op when none is pending)."""
        if not self._lod_held:
            return
        t = self.__dict__.get("_refine_timer")
        if t is not None:
            t.stop()
        self._lod_held = False
        was = self._lod_on
        self._apply_lod()
        if was and not self._lod_on:
            self.refined.emit()

    @property
    def refine_pending(self) -> bool:
        return self._lod_held

    def _apply_lod(self, render: bool = True) -> None:
        on = self._lod_asked or self._lod_held or self._too_small()
        if self._closed or self.head is None or on == self._lod_on:
            return
        if on and self._lod is None:
            try:
                self._build_lod()
            except Exception:  # noqa: BLE001 - no LOD: the full head keeps rendering
                log.exception("cannot build the coarse head")
                return
        self._lod_on = on
        poly, actor, idx, fast = self._lod
        if on:
            poly.points[:] = self._drawn_vertices[idx]
            poly.point_data["rgb"][:] = np.asarray(self.head.poly.point_data["rgb"])[idx]
            poly.point_data["Normals"][:] = fast(np.asarray(poly.points))
            poly.Modified()
            self._lod_push(rgb=True)
        elif self._full_pending is not None:
            pending, self._full_pending = self._full_pending, None
            self.set_vertices(pending, render=False)
        self._lod_visible(on)
        if render:
            self.request_render()

    @property
    def lod_active(self) -> bool:
        return self._lod_on

    def set_overlay_hidden(self, hidden: bool) -> None:
        """Hide the muscle overlay and labels (while the animation plays: they mark the rest
        pose, and a software renderer pays for their tubes and spheres on every frame)."""
        hidden = bool(hidden)
        if self._closed or hidden == self._overlay_hidden:
            return
        self._overlay_hidden = hidden
        for name, actor in list(self.__dict__.get("_overlay_actor_map", {}).items()):
            actor.SetVisibility(not hidden and name in self._overlay_shown)
        labels = self.plotter.actors.get("labels")
        if labels is not None:
            labels.SetVisibility(not hidden)
        self.request_render()

    _overlay_hidden = False
    _overlay_shown: set = frozenset()  # overlay actors that have geometry to show

    #: decimate the coarse head in a background thread as soon as a mesh is shown (VTK
    #: releases the GIL while it works), so that the first slider drag or playback does not
    #: wait ~1 s for it; False: on first use (the GUI tests, where most windows never play)
    PREBUILD_LOD = True

    def _lod_groups(self, mesh) -> tuple[list, list]:
        """(face index arrays, their material kinds) of ``mesh``'s groups, for coarse_faces."""
        from nurbsface.core.render import group_material

        named = [(n, np.array(g, dtype=np.int64)) for n, g in (mesh.groups or {}).items()]
        named = [(n, g) for n, g in named if len(g)]
        return [g for _, g in named], [group_material(n) for n, _ in named]

    def _start_lod_faces(self) -> None:
        import threading

        mesh = self.mesh
        box: dict = {}
        rest = np.array(mesh.vertices, dtype=float)
        faces = np.array(mesh.faces, dtype=np.int64)
        groups, _kinds = self._lod_groups(mesh)
        params = (self.LOD_KEEP, self.LOD_KEEP_SMALL, self.LOD_MIN_FACES)

        def work():
            try:
                box["faces"] = coarse_faces(rest, faces, groups, *params, return_groups=True)
            except Exception as exc:  # noqa: BLE001 - reported when the LOD is needed
                box["error"] = exc

        t = threading.Thread(target=work, name="coarse head", daemon=True)
        self._lod_job = (mesh, t, box)
        t.start()

    def _build_lod(self) -> None:
        """The coarse head: ``self._lod`` = (PolyData of all its triangles and points: what the
        pieces are copied from, never drawn itself; the skin's actor; its vertex indices into
        the drawn mesh; its FastNormals), and ``self._lod_pieces``: one actor per material
        (skin, teeth, gums, tongue, eyes), with the full head's materials, so that the coarse
        head looks like the full one and replaces all of its actors (the full teeth and eyes
        stayed drawn under the coarse ones, frozen at the pose the coarse head started from)."""

        r = self._render_mod
        groups, kinds = self._lod_groups(self.mesh)
        job = getattr(self, "_lod_job", None)
        if job is not None and job[0] is self.mesh:
            job[1].join()
            if "error" in job[2]:
                raise job[2]["error"]
            f, lab = job[2]["faces"]
        else:
            f, lab = coarse_faces(
                np.asarray(self.mesh.vertices, dtype=float),
                np.asarray(self.mesh.faces, dtype=np.int64),
                groups,
                self.LOD_KEEP,
                self.LOD_KEEP_SMALL,
                self.LOD_MIN_FACES,
                return_groups=True,
            )
        self._lod_job = None
        kinds = [*kinds, "skin"]  # the faces of no group (coarse_faces' last label)
        used, inv = np.unique(f.ravel(), return_inverse=True)
        faces = inv.reshape(-1, 3)
        poly = r.polydata(self._drawn_vertices[used], faces)
        rgb = np.asarray(self.head.poly.point_data["rgb"])[used]
        poly.point_data["rgb"] = rgb
        normals = FastNormals(faces, len(used))
        nrm = normals(np.asarray(poly.points))
        poly.point_data["Normals"] = nrm
        face_kind = np.array([kinds[i] for i in lab]) if len(lab) else np.array([], str)
        pieces = []
        main = None
        for kind in r.MATERIALS:
            fidx = np.flatnonzero(face_kind == kind)
            if not len(fidx):
                continue
            piece, sub, actor = r.material_piece(
                np.asarray(poly.points), faces[fidx], rgb, nrm, kind
            )
            actor.GetProperty().SetBackfaceCulling(self.BACKFACE_CULLING)
            actor.PickableOff()
            actor.SetVisibility(False)
            self.plotter.add_actor(
                actor,
                name="head_lod" if kind == "skin" else f"head_lod_{kind}",
                reset_camera=False,
                render=False,
            )
            pieces.append((piece, actor, sub))
            if kind == "skin" or main is None:
                main = actor
        self._lod_pieces = pieces
        self._lod = (poly, main, used, normals)

    _lod_pieces: list = []

    def _lod_push(self, points: bool = True, normals: bool = True, rgb: bool = False) -> None:
        """Copy the coarse head's points / normals / colours (``self._lod[0]``) into the
        material pieces it draws, in place in their VTK arrays."""
        from vtkmodules.util.numpy_support import vtk_to_numpy

        poly = self._lod[0]
        pd = poly.GetPointData()
        src = []
        if points:
            src.append(("points", vtk_to_numpy(poly.GetPoints().GetData())))
        if normals:
            src.append(("Normals", vtk_to_numpy(pd.GetArray("Normals"))))
        if rgb:
            src.append(("rgb", vtk_to_numpy(pd.GetArray("rgb"))))
        for piece, _actor, sub in self._lod_pieces:
            ppd = piece.GetPointData()
            for key, arr in src:
                target = piece.GetPoints().GetData() if key == "points" else ppd.GetArray(key)
                view = vtk_to_numpy(target)
                if view.dtype == arr.dtype and view.shape == (len(sub), arr.shape[1]):
                    np.take(arr, sub, axis=0, out=view)
                else:
                    view[:] = arr[sub]
                target.Modified()
            piece.Modified()

    def _lod_visible(self, on: bool) -> None:
        for _piece, actor, _sub in self._lod_pieces:
            actor.SetVisibility(on)
        self.head.actor.SetVisibility(not on)
        for a in (self.head.parts or {}).values():
            a.SetVisibility(not on)

    def _update_normals(self) -> None:
        """Point normals for smooth shading, in place (FastNormals; core.render.update_normals
        as the fallback)."""
        try:
            self.head.poly.point_data["Normals"] = self._normals(np.asarray(self.head.poly.points))
            self.head.poly.point_data.active_normals_name = "Normals"
        except Exception:  # noqa: BLE001
            self._render_mod.update_normals(self.head.poly)

    def normals_for(self, vertices: np.ndarray) -> np.ndarray | None:
        """This view's point normals when its full head shows exactly ``vertices`` (else None)."""
        if self._closed or self.head is None or self._lod_on:
            return None
        pts = np.asarray(self.head.poly.points)
        if pts.shape != np.shape(vertices) or not np.array_equal(pts, vertices):
            return None
        n = self.head.poly.point_data.get("Normals")
        return None if n is None else np.asarray(n)

    @property
    def vertices(self) -> np.ndarray:
        """The head's current vertices (n, 3) of the whole mesh (while the coarse head shows:
        the latest ones; a view culled to its camera: the last ones it was given)."""
        if self._used is not None:
            return self._full_vertices
        return self._drawn_vertices

    @property
    def _drawn_vertices(self) -> np.ndarray:
        """The vertices of the mesh this view draws (a culled view: its subset)."""
        if self._full_pending is not None:
            return self._full_pending
        return np.asarray(self.head.poly.points)

    def set_highlight(self, weights: np.ndarray | None) -> None:
        """Tint the skin by per-vertex weights in [0, 1] (the influence region); None clears."""
        if self._closed or self.head is None or self._base_rgb is None:
            return
        key = None if weights is None else np.asarray(weights, dtype=float)
        last = getattr(self, "_highlight_last", None)
        if (key is None and last is None and hasattr(self, "_highlight_last")) or (
            key is not None
            and last is not None
            and key.shape == last.shape
            and np.array_equal(key, last)
        ):
            return  # the same tint: no colour upload, no render
        self._highlight_last = None if key is None else key.copy()
        rgb = self.head.poly.point_data["rgb"]
        # only the vertices tinted before or now change (an influence region is a small part
        # of the head)
        touched = np.zeros(len(self._base_rgb), dtype=bool)
        for a in (key, last):
            if a is not None and a.shape == touched.shape:
                touched |= a > 0
        if last is None and key is None:
            touched[:] = True
        idx = np.flatnonzero(touched)
        if key is None:
            rgb[idx] = self._base_rgb[idx]
        else:
            w = np.clip(key[idx], 0.0, 1.0)[:, None] * 0.75
            rgb[idx] = (self._base_rgb[idx] * (1 - w) + HIGHLIGHT_RGB * w).astype(np.uint8)
        self.head.sync(points=False, normals=False, colors=True)
        if self._lod is not None:
            self._lod[0].point_data["rgb"][:] = np.asarray(rgb)[self._lod[2]]
            self._lod[0].Modified()
            self._lod_push(points=False, normals=False, rgb=True)
        self.request_render()

    def set_overlay(
        self,
        curves: list[tuple[str, np.ndarray]],
        control_points: list[tuple[str, np.ndarray]],
        selected: str | None = None,
        pending: np.ndarray | None = None,
    ) -> None:
        """Draw muscle curves ((k, 3) polylines) and control points ((m, 3)); ``selected`` is
        highlighted and its points can be dragged; ``pending`` are points of a muscle being added.

        The five overlay actors are made once; later calls replace their geometry in place
        (``shallow_copy`` into the same PolyData) and hide the empty ones, which costs a small
        fraction of removing and re-adding actors through pyvista on every selection change."""
        if self._closed:
            return
        self._selected_muscle = selected
        control_points = [(n, np.asarray(p, float).reshape(-1, 3)) for n, p in control_points]
        control_points = [(n, p) for n, p in control_points if len(p)]
        curves = [(n, np.asarray(c, float).reshape(-1, 3)) for n, c in curves]
        curves = [(n, c) for n, c in curves if len(c) >= 2]
        self._cps = [(n, p) for n, p in control_points if n == selected]
        for actor_name, group in (
            ("curves", [c for n, c in curves if n != selected]),
            ("curve_sel", [c for n, c in curves if n == selected]),
        ):
            self._set_overlay_geometry(actor_name, group, lines=True)
        self._set_overlay_geometry("cps", [p for n, p in control_points if n != selected])
        self._set_overlay_geometry("cps_sel", [p for _, p in self._cps])
        self._set_overlay_geometry(
            "pending",
            []
            if pending is None or not len(pending)
            else [np.asarray(pending, float).reshape(-1, 3)],
        )
        self.request_render()

    def set_labels(self, points: np.ndarray | None, texts: list[str] | None) -> None:
        """Name points in the view (the landmarks picked so far); None removes the labels."""
        if self._closed:
            return
        if (points is None or not len(points)) and not getattr(self, "labels", None):
            return  # no labels before, none now: nothing to redraw
        self.plotter.remove_actor("labels", render=False)
        self.labels = []
        if points is None or not len(points):
            self.request_render()
            return
        self.labels = list(texts)
        self.plotter.add_point_labels(
            np.asarray(points, float),
            self.labels,
            name="labels",
            font_size=11,
            point_size=1,
            show_points=False,
            shape_opacity=0.55,
            text_color="white",
            always_visible=True,
            render=False,
            reset_camera=False,
        )
        if self._overlay_hidden:
            self.plotter.actors["labels"].SetVisibility(False)
        self.request_render()

    #: actor name -> (rgb, line width or point size)
    _OVERLAY_STYLE = {
        "curves": (CURVE_RGB, 3),
        "curve_sel": (CURVE_SELECTED_RGB, 5),
        "cps": (POINT_RGB, 9),
        "cps_sel": (POINT_SELECTED_RGB, 15),
        "pending": (PENDING_RGB, 14),
    }

    def _set_overlay_geometry(self, name: str, group: list, lines: bool = False) -> None:
        import pyvista as pv

        # our own map: pyvista's ``plotter.actors`` builds a dict of every actor on each access
        ovl = self.__dict__.setdefault("_overlay_actor_map", {})
        actor = ovl.get(name)
        shown = set(self._overlay_shown)
        shown.discard(name) if not group else shown.add(name)
        self._overlay_shown = shown
        if not group:
            if actor is not None:
                actor.SetVisibility(False)
            return
        polys = self.__dict__.setdefault("_overlay_polys", {})
        if actor is not None and name in polys:
            # new geometry straight into the actor's PolyData (no pyvista object per update)
            _fill_overlay_poly(polys[name], group, lines)
            actor.SetVisibility(not self._overlay_hidden)
            return
        if lines:
            pts, cells, off = [], [], 0
            for c in group:
                pts.append(c)
                cells.append(np.r_[len(c), np.arange(off, off + len(c))])
                off += len(c)
            poly = pv.PolyData(np.vstack(pts), lines=np.concatenate(cells))
        else:
            poly = pv.PolyData(np.vstack(group))
        rgb, width = self._OVERLAY_STYLE[name]
        color = [v / 255 for v in rgb]
        if lines:
            self.plotter.add_mesh(
                poly,
                color=color,
                line_width=width,
                name=name,
                render_lines_as_tubes=True,
                lighting=False,
                show_scalar_bar=False,
                pickable=False,
                reset_camera=False,
                render=False,
            )
        else:
            self.plotter.add_points(
                poly,
                color=color,
                point_size=width,
                render_points_as_spheres=True,
                name=name,
                pickable=False,
                reset_camera=False,
                render=False,
            )
        ovl[name] = self.plotter.actors[name]
        ovl[name].SetVisibility(not self._overlay_hidden)
        mapper = ovl[name].GetMapper()
        polys[name] = pv.wrap(mapper.GetInput()) if mapper.GetInput() is not None else poly
        if name in ("curve_sel", "cps_sel", "pending"):
            self._draw_on_top(name)

    def _draw_on_top(self, name: str) -> None:
        """Muscle curves lie under the skin: offset their depth toward the camera so they stay
        visible while editing (VTK coincident-topology offset, the usual overlay trick)."""
        actor = self.plotter.actors.get(name)
        if actor is None:
            return
        m = actor.GetMapper()
        m.SetResolveCoincidentTopologyToPolygonOffset()
        m.SetRelativeCoincidentTopologyLineOffsetParameters(0, -66000)
        m.SetRelativeCoincidentTopologyPointOffsetParameter(-66000)

    # ------------------------------------------------------------------ camera
    #: margin of the drawn subset of a fixed view, in parts of the picture's size (the skin's
    #: motion, the zoom of set_preset, a view up to ~2.4x wider than tall)
    CULL_MARGIN = 0.25

    def _visible_mesh(self, mesh):
        """(the part of ``mesh`` the fixed ``self._view`` camera can see, its vertex indices);
        (mesh, None) when culling keeps nearly everything or fails."""
        from nurbsface.core.mesh import FaceMesh

        r = self._render_mod
        size = self._cull_size()
        try:
            cam = r.view_camera(mesh, self._view)
            used, faces, kept = r.visible_subset(
                mesh, cam, size, self.CULL_MARGIN, return_kept=True
            )
        except Exception:  # noqa: BLE001 - no culling: draw everything
            log.exception("cannot cull the head to the view")
            return mesh, None
        if not len(faces) or len(faces) > 0.9 * len(mesh.faces):
            return mesh, None
        remap = np.full(mesh.n_vertices, -1, np.int64)
        remap[used] = np.arange(len(used))
        colors = r.head_colors(mesh)[used]
        sub = FaceMesh(
            np.asarray(mesh.vertices)[used],
            remap[faces],
            vertex_colors=colors,
            groups=r._kept_groups(mesh, kept),
            landmarks={},
            name=mesh.name,
        )
        self._culled_view = self._view
        self._culled_size = size
        return sub, used

    #: the picture a fixed view is culled for before it has a size of its own (hidden)
    CULL_DEFAULT_SIZE = (960, 480)

    def _cull_size(self) -> tuple[int, int]:
        """The view's size in pixels when it is laid out (the review panel's narrow view sees
        a narrow strip of the face: culled for a 2:1 picture it drew twice the triangles it
        shows), else CULL_DEFAULT_SIZE."""
        w, h = self.plotter.width(), self.plotter.height()
        if not self.isVisible() or w < 32 or h < 32:
            return self.CULL_DEFAULT_SIZE
        return int(w), int(h)

    def _recull_due(self) -> bool:
        """The view's shape has changed enough since it was culled that its subset may miss
        part of the picture (or draw much more than it)."""
        if self._used is None and not self.cull_to_view:
            return False
        old = getattr(self, "_culled_size", None)
        new = self._cull_size()
        if old is None or new == self.CULL_DEFAULT_SIZE:
            return False
        return abs(np.log((new[0] / new[1]) / (old[0] / old[1]))) > 0.1

    def _recull(self) -> None:
        if self._closed or self._full_mesh is None or not self._recull_due():
            return
        self.set_mesh(self._full_mesh, np.array(self.vertices), reset_camera=True)
        self._apply_lod()

    def set_preset(self, view: str) -> None:
        if self._closed or self.mesh is None:
            return
        if self._used is not None and view != getattr(self, "_culled_view", view):
            self._view = view  # another fixed view: another visible subset (the pose comes
            self.set_mesh(self._full_mesh, None, reset_camera=True)  # with the next vertices)
            return
        # the camera of the whole mesh (a culled view's subset has no landmarks to frame)
        self._render_mod.set_view(self.plotter, self._full_mesh or self.mesh, view)
        self.plotter.camera.zoom(0.88)  # a margin around the face in a wide viewport
        self._view = view
        self.request_render()

    def reset_view(self) -> None:
        self.set_preset("front")

    # ------------------------------------------------------------------ rendering
    def request_render(self) -> None:
        """Coalesced render: many model events in one event-loop turn give one render."""
        if not self._closed:
            self._timer.start()

    def render_now(self) -> float:
        """Render synchronously; returns seconds spent."""
        if self._closed:
            return 0.0
        self._timer.stop()
        return self._do_render()

    def _do_render(self) -> float:
        if self._closed:
            return 0.0
        try:
            t0 = time.perf_counter()
            if self.mesh is not None:
                # the clipping range is a pass over every actor's bounds: only when the camera
                # moved (VTK's trackball resets it itself while orbiting) or the scene changed
                cam = self.plotter.renderer.GetActiveCamera()
                key = (cam.GetMTime(), id(self.head))
                if key != getattr(self, "_clip_key", None):
                    self.plotter.reset_camera_clipping_range()
                    self._clip_key = (cam.GetMTime(), id(self.head))
            self.plotter._render()
            dt = time.perf_counter() - t0
            self.last_render_s = dt
            self.render_count += 1
            self.rendered.emit(dt)
            return dt
        except Exception:  # noqa: BLE001
            log.exception("render failed")
            return 0.0

    def screenshot(self) -> np.ndarray:
        """(h, w, 3) uint8 image of what the viewport shows now."""
        self.render_now()
        return np.asarray(self.plotter.screenshot(return_img=True))[:, :, :3].copy()

    def to_qimage(self):
        """The current picture as a QImage (QWidget.grab() cannot read an OpenGL surface)."""
        from PySide6.QtGui import QImage

        img = np.ascontiguousarray(self.screenshot())
        h, w = img.shape[:2]
        return QImage(img.data, w, h, 3 * w, QImage.Format_RGB888).copy()

    # ------------------------------------------------------------------ picking
    def world_to_display(self, xyz: np.ndarray) -> np.ndarray:
        """(m, 3) world points -> (m, 2) Qt widget pixel coordinates (x right, y down)."""
        ren = self.plotter.renderer
        out = []
        ratio = self.plotter.devicePixelRatioF() or 1.0
        h = self.plotter.height() * ratio
        for p in np.atleast_2d(xyz):
            ren.SetWorldPoint(float(p[0]), float(p[1]), float(p[2]), 1.0)
            ren.WorldToDisplay()
            dx, dy, _ = ren.GetDisplayPoint()
            out.append((dx / ratio, (h - dy - 1) / ratio))
        return np.array(out, dtype=float).reshape(-1, 2)

    def pick_vertex(self, x: float, y: float) -> int | None:
        """Mesh vertex nearest the skin point under Qt pixel (x, y); None when the skin is missed."""
        if self._closed or self.head is None:
            return None
        ratio = self.plotter.devicePixelRatioF() or 1.0
        h = self.plotter.height() * ratio
        ok = self._picker.Pick(x * ratio, h - y * ratio - 1, 0, self.plotter.renderer)
        if not ok or self._picker.GetCellId() < 0:
            return None
        pos = np.array(self._picker.GetPickPosition())
        cell = self.head.mesh_face(self._picker.GetActor(), int(self._picker.GetCellId()))
        tri = self.mesh.faces[cell]
        v = self._drawn_vertices[tri]
        return int(tri[int(np.argmin(np.linalg.norm(v - pos, axis=1)))])

    def _grab_control_point(self, x: float, y: float) -> tuple[str, int] | None:
        for name, pts in self._cps:
            if not len(pts):
                continue
            d = np.linalg.norm(self.world_to_display(pts) - (x, y), axis=1)
            i = int(np.argmin(d))
            if d[i] <= GRAB_PX:
                return name, i
        return None

    def _picking(self, ev) -> bool:
        return self.interactive and (self.pick_mode or bool(ev.modifiers() & Qt.ControlModifier))

    def _on_press(self, ev) -> bool:
        if not self._picking(ev):
            return False
        self.refine_now()  # picks and drags act on the full head, never the coarse one
        p = ev.position()
        grab = self._grab_control_point(p.x(), p.y())
        if grab is not None:
            self._dragging = grab
            return True
        vid = self.pick_vertex(p.x(), p.y())
        if vid is None:
            return False  # missed the skin: let VTK orbit
        self.vertexPicked.emit(vid)
        return True

    def _on_drag(self, ev) -> bool:
        p = ev.position()
        vid = self.pick_vertex(p.x(), p.y())
        if vid is not None and self._dragging is not None:
            self.controlPointDragged.emit(self._dragging[0], self._dragging[1], vid)
        return True

    def _on_release(self, ev) -> bool:
        self._dragging = None
        self.dragFinished.emit()
        return True

    # ------------------------------------------------------------------ lifetime
    def close(self) -> bool:  # noqa: D401
        self.shutdown()
        return super().close()

    def shutdown(self) -> None:
        """Stop the render timer and close the plotter (idempotent); nothing renders afterwards."""
        if self._closed:
            return
        self._closed = True
        self._timer.stop()
        for name in ("_recull_timer", "_refine_timer"):
            t = self.__dict__.get(name)
            if t is not None:
                t.stop()
        job = getattr(self, "_lod_job", None)
        if job is not None:  # VTK still decimating in the background: let it finish first
            job[1].join(30)
            self._lod_job = None
        try:
            self.plotter.removeEventFilter(self._filter)
            self.plotter.close()
        except Exception:  # noqa: BLE001
            log.exception("closing the plotter failed")

    def closeEvent(self, ev):  # noqa: N802
        self.shutdown()
        super().closeEvent(ev)

    @property
    def closed(self) -> bool:
        return self._closed
