"""Offscreen rendering of heads with pyvista/VTK (no display needed).

The only core module that touches pyvista/VTK; it imports them lazily so that importing
``nurbsface.core`` stays cheap and UI-free. The same scene helpers (:func:`add_head`,
:func:`set_view`) are used by the editor's viewport, which is a pyvista plotter too.

Camera presets (model units, y up, face toward +z):

- ``front``: on the +z axis looking at the face;
- ``three-quarter``: 35 degrees toward the subject's left (+x), slightly from above;
- ``side``: on the +x axis (the subject's left profile);
- ``mouth``: front close-up of the mouth (needs the mouth landmarks; else lower face);
- ``lower-face``: nose to chin, the mouth large (the lip-sync panel).

The camera maths is in :mod:`nurbsface.core.camera` (plain numpy), so measurements can project
points through exactly the camera a picture was rendered with.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .atomic import atomic_path
from .camera import VIEWS, Camera, view_camera

__all__ = [
    "MATERIALS",
    "VIEWS",
    "Camera",
    "OffscreenRenderer",
    "add_head",
    "face_materials",
    "group_material",
    "add_lights",
    "visible_subset",
    "apply_camera",
    "contact_sheet",
    "parse_size",
    "polydata",
    "render_image",
    "render_png",
    "save_png",
    "set_view",
    "update_normals",
    "view_camera",
]
from .errors import NurbsfaceError
from .mesh import FaceMesh

if TYPE_CHECKING:  # pyvista is imported lazily at run time (_pv)
    import pyvista

SKIN_RGB = (224, 172, 150)
BACKGROUND = (38, 41, 48)


def _pv():
    """pyvista, imported lazily. Never touches pyvista's global state (``pyvista.OFF_SCREEN``):
    offscreen plotters ask for it themselves (``Plotter(off_screen=True)``); a global switch
    would turn the editor's on-screen viewports into off-screen windows that show black."""
    import pyvista as pv

    return pv


def _has_display() -> bool:
    import os
    import sys

    return not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY"))


def parse_size(text: str) -> tuple[int, int]:
    """'1024x768' -> (1024, 768); a clear ValueError otherwise."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ValueError(
            f"size must look like WIDTHxHEIGHT (e.g. 1024x1024), got {text!r}"
        ) from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise ValueError(f"size {w}x{h} out of range (16..8192)")
    return w, h


def polydata(vertices: np.ndarray, faces: np.ndarray):
    """pyvista.PolyData of a triangle mesh (faces in VTK's flat [3, a, b, c, ...] layout)."""
    pv = _pv()
    flat = np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces.astype(np.int64)]).ravel()
    return pv.PolyData(np.asarray(vertices, dtype=float), flat)


#: Surface materials by kind: VTK lighting coefficients and the colour used when the mesh has no
#: vertex colours. Enamel is brighter and glossier than skin, the eyes wet, gums and tongue moist.
MATERIALS: dict[str, dict] = {
    "skin": {
        "ambient": 0.12,
        "diffuse": 0.85,
        "specular": 0.15,
        "specular_power": 12.0,
        "rgb": SKIN_RGB,
    },
    "teeth": {
        "ambient": 0.22,
        "diffuse": 0.85,
        "specular": 0.45,
        "specular_power": 40.0,
        "rgb": (236, 230, 214),
    },
    "gums": {
        "ambient": 0.16,
        "diffuse": 0.85,
        "specular": 0.3,
        "specular_power": 24.0,
        "rgb": (200, 104, 112),
    },
    "tongue": {
        "ambient": 0.16,
        "diffuse": 0.85,
        "specular": 0.3,
        "specular_power": 20.0,
        "rgb": (196, 100, 106),
    },
    "eyes": {
        "ambient": 0.15,
        "diffuse": 0.85,
        "specular": 0.55,
        "specular_power": 50.0,
        "rgb": (238, 236, 230),
    },
}


def group_material(name: str) -> str:
    """Material kind of a mesh group from its name (``skin`` for anything unrecognised):
    teeth / tooth -> teeth, gum -> gums, tongue, eye / cornea / iris / sclera -> eyes."""
    n = name.lower()
    if "tongue" in n:
        return "tongue"
    if "gum" in n:
        return "gums"
    if "teeth" in n or "tooth" in n:
        return "teeth"
    if (
        "eye" in n
        and "brow" not in n
        and "lash" not in n
        and "lid" not in n
        or any(k in n for k in ("cornea", "iris", "sclera", "pupil"))
    ):
        return "eyes"
    return "skin"


def face_materials(mesh: FaceMesh) -> np.ndarray:
    """(m,) index into ``list(MATERIALS)`` of each face's material (by its group's name)."""
    kinds = list(MATERIALS)
    out = np.zeros(mesh.n_faces, np.int64)
    for g, idx in mesh.groups.items():
        out[np.asarray(idx, np.int64)] = kinds.index(group_material(g))
    return out


def head_colors(mesh: FaceMesh) -> np.ndarray:
    """(n, 3) uint8 vertex colours: the mesh's own, else each material's colour (skin tone for
    vertices of no recognised group)."""
    if mesh.vertex_colors is not None and len(mesh.vertex_colors) == mesh.n_vertices:
        return np.asarray(mesh.vertex_colors, dtype=np.uint8)
    rgb = np.tile(np.array(SKIN_RGB, dtype=np.uint8), (mesh.n_vertices, 1))
    for g, idx in mesh.groups.items():
        kind = group_material(g)
        if kind != "skin" and len(idx):
            vi = np.unique(mesh.faces[np.asarray(idx, np.int64)])
            rgb[vi] = MATERIALS[kind]["rgb"]
            if kind == "eyes":
                rgb[vi] = _eye_colors(mesh.vertices[vi])
    return rgb


IRIS_RGB, PUPIL_RGB = (92, 66, 44), (14, 12, 12)


def _eye_colors(P: np.ndarray) -> np.ndarray:
    """Sclera, iris and pupil on an uncoloured eyeball (k, 3), looking along +z (the face's
    forward axis by convention): on the front half, iris within 0.22 of the eye's width from its
    axis, pupil within 0.09."""
    c = 0.5 * (P.min(axis=0) + P.max(axis=0))
    w = max(float(np.ptp(P[:, 0])), 1e-9)
    rad = np.hypot(P[:, 0] - c[0], P[:, 1] - c[1]) / w
    front = P[:, 2] > c[2]
    out = np.tile(np.array(MATERIALS["eyes"]["rgb"], np.uint8), (len(P), 1))
    out[front & (rad < 0.22)] = IRIS_RGB
    out[front & (rad < 0.09)] = PUPIL_RGB
    return out


@dataclass
class HeadActors:
    """What :func:`add_head` put in a plotter.

    ``poly`` holds the whole mesh (points, ``rgb``, ``Normals``): write into it in place, then
    call :meth:`sync` (or ``poly.Modified()`` when the head is one actor drawing ``poly``).
    ``actor`` draws the skin; ``parts`` {material: actor} the other materials (teeth, gums,
    tongue, eyes). Each material is its own small PolyData (``pieces``: material -> (PolyData,
    vertex indices into ``poly``, face indices into the mesh)), fed by array copies in
    :meth:`sync`: no VTK pipeline re-executes per frame (a cell extraction of the whole head per
    material cost more than the copies)."""

    poly: pyvista.PolyData
    actor: object
    parts: dict | None = None
    pieces: dict = field(default_factory=dict)

    def sync(self, points: bool = True, normals: bool = True, colors: bool = False) -> None:
        """Push ``poly``'s points / normals / colours to the pieces and mark them modified."""
        self.poly.Modified()
        if not self.pieces:
            return
        from vtk.util.numpy_support import vtk_to_numpy

        pd = self.poly.GetPointData()
        src = {
            "points": vtk_to_numpy(self.poly.GetPoints().GetData()) if points else None,
            "Normals": vtk_to_numpy(pd.GetArray("Normals"))
            if normals and pd.GetArray("Normals") is not None
            else None,
            "rgb": vtk_to_numpy(pd.GetArray("rgb")) if colors else None,
        }
        for piece, used, _faces in self.pieces.values():
            ppd = piece.GetPointData()
            for key, arr in src.items():
                if arr is None:
                    continue
                if key == "points":
                    target = piece.GetPoints().GetData()
                else:
                    target = ppd.GetArray(key)
                    if target is None or target.GetNumberOfTuples() != len(used):
                        piece.point_data[key] = arr[used]
                        if key == "Normals":
                            piece.point_data.active_normals_name = "Normals"
                        continue
                view = vtk_to_numpy(target)  # aliases the VTK array's memory
                if view.dtype == arr.dtype:
                    np.take(arr, used, axis=0, out=view)
                else:
                    view[:] = arr[used]
                target.Modified()
            piece.Modified()

    def mesh_face(self, actor, cell: int) -> int:
        """The mesh face index of cell ``cell`` of ``actor`` (a picked cell)."""
        for kind, (_piece, _used, faces) in self.pieces.items():
            if (self.actor if kind == "skin" else (self.parts or {}).get(kind)) is actor:
                return int(faces[cell])
        return int(cell)

    def set_backface_culling(self, on: bool) -> None:
        actors: list[Any] = [self.actor, *(self.parts or {}).values()]
        for a in actors:
            a.GetProperty().SetBackfaceCulling(bool(on))


def _set_material(prop, kind: str) -> None:
    m = MATERIALS[kind]
    prop.SetAmbient(m["ambient"])
    prop.SetDiffuse(m["diffuse"])
    prop.SetSpecular(m["specular"])
    prop.SetSpecularPower(m["specular_power"])
    prop.SetInterpolationToPhong()


def add_head(
    plotter,
    mesh: FaceMesh,
    vertices: np.ndarray | None = None,
    *,
    colors=None,
    specular: float = 0.15,
) -> HeadActors:
    """Add the head, smooth-shaded with per-vertex colours, one actor per material
    (:data:`MATERIALS`, chosen by group name: :func:`group_material`). A mesh whose groups are
    all skin is one actor drawing ``poly`` directly."""
    # a head shown before in this plotter goes entirely: the new one may lack some of its
    # materials (an imported head without gums would otherwise keep the old head's gums)
    for kind in MATERIALS:
        plotter.remove_actor("head" if kind == "skin" else f"head_{kind}", render=False)
    poly = polydata(mesh.vertices if vertices is None else vertices, mesh.faces)
    poly.point_data["rgb"] = head_colors(mesh) if colors is None else np.asarray(colors, np.uint8)
    mats = face_materials(mesh)
    kinds = list(MATERIALS)
    present = [kinds[k] for k in np.unique(mats)]
    if present == ["skin"]:
        actor = plotter.add_mesh(
            poly,
            scalars="rgb",
            rgb=True,
            smooth_shading=True,
            specular=specular,
            specular_power=12,
            ambient=0.12,
            diffuse=0.85,
            show_scalar_bar=False,
            name="head",
            render=False,
        )
        return HeadActors(poly, actor, {})

    update_normals(poly)
    actors = {}
    pieces = {}
    rgb_all = np.asarray(poly.point_data["rgb"])
    nrm_all = np.asarray(poly.point_data["Normals"])
    for kind in present:
        fidx = np.flatnonzero(mats == kinds.index(kind))
        piece, used, actor = material_piece(
            np.asarray(poly.points), np.asarray(mesh.faces)[fidx], rgb_all, nrm_all, kind
        )
        if kind == "skin":
            actor.GetProperty().SetSpecular(specular)
        plotter.add_actor(
            actor,
            name="head" if kind == "skin" else f"head_{kind}",
            reset_camera=False,
            render=False,
        )
        actors[kind] = actor
        pieces[kind] = (piece, used, fidx)
    main_kind = "skin" if "skin" in actors else next(iter(actors))
    main = actors[main_kind]
    if main_kind != "skin":
        pieces["skin"] = pieces.pop(main_kind)
    return HeadActors(poly, main, {k: a for k, a in actors.items() if a is not main}, pieces)


def material_piece(points: np.ndarray, faces: np.ndarray, rgb, normals, kind: str):
    """The part of a head that ``faces`` (k, 3) of ``points`` make, as its own PolyData (per
    vertex colours and normals taken from ``rgb`` and ``normals``) drawn by a vtkActor with the
    material ``kind``. Returns (piece, used vertex indices into ``points``, actor)."""
    import vtk

    used, inv = np.unique(np.asarray(faces).ravel(), return_inverse=True)
    piece = polydata(np.asarray(points)[used], inv.reshape(-1, 3))
    piece.point_data["rgb"] = np.asarray(rgb)[used]
    piece.point_data["Normals"] = np.asarray(normals)[used]
    piece.point_data.active_normals_name = "Normals"
    mapper = vtk.vtkPolyDataMapper()
    mapper.SetInputData(piece)
    mapper.SetScalarModeToUsePointFieldData()
    mapper.SelectColorArray("rgb")
    mapper.SetColorModeToDirectScalars()
    mapper.ScalarVisibilityOn()
    actor = vtk.vtkActor()
    actor.SetMapper(mapper)
    _set_material(actor.GetProperty(), kind)
    return piece, used, actor


def add_lights(plotter) -> None:
    """A key light (upper right of the camera) and a soft fill (lower left), both following the
    camera. Models the face as well as VTK's five-light kit at two thirds of its cost in a
    software renderer (each light is paid per pixel)."""
    pv = _pv()
    plotter.remove_all_lights()
    plotter.add_light(pv.Light(position=(0.4, 0.6, 1.0), light_type="camera light", intensity=0.8))
    plotter.add_light(
        pv.Light(position=(-0.6, -0.2, 0.8), light_type="camera light", intensity=0.35)
    )


def update_normals(poly) -> None:
    """Recompute point normals in place after moving points (keeps smooth shading correct)."""
    n = poly.compute_normals(
        point_normals=True,
        cell_normals=False,
        split_vertices=False,
        consistent_normals=False,
        auto_orient_normals=False,
        inplace=False,
    )
    poly.point_data["Normals"] = n.point_data["Normals"]
    poly.point_data.active_normals_name = "Normals"


def set_view(plotter, mesh: FaceMesh, view: str = "front", *, view_angle: float = 30.0) -> Camera:
    """Put the plotter's camera at a preset of :data:`VIEWS` (:func:`camera.view_camera`)."""
    c = view_camera(mesh, view, view_angle)
    apply_camera(plotter, c)
    return c


def apply_camera(plotter, c: Camera) -> None:
    cam = plotter.camera
    cam.focal_point = c.focal_point
    cam.position = c.position
    cam.up = c.up
    cam.view_angle = c.view_angle
    plotter.reset_camera_clipping_range()


def _kept_groups(mesh: FaceMesh, kept: np.ndarray) -> dict:
    """Groups of ``mesh`` renumbered to the faces ``mesh.faces[kept]`` (kept: (m,) bool)."""
    new = np.cumsum(kept) - 1
    out = {}
    for g, idx in mesh.groups.items():
        idx = np.asarray(idx, np.int64)
        idx = idx[kept[idx]]
        out[g] = new[idx]
    return out


def visible_subset(
    mesh: FaceMesh, cam: Camera, size, margin: float = 0.15, return_kept: bool = False
):
    """Vertices and triangles of ``mesh`` a fixed camera can see (with a margin).

    Returns ``(used (k,) sorted vertex indices, faces (m, 3) original indices)``: triangles with
    a corner inside the picture grown by ``margin`` of its size on every side, in front of the
    camera, and not facing away from it (``cos > -0.25``, so skin that turns a little while
    animating stays).
    """
    from .camera import project

    v = mesh.vertices
    f = mesh.faces
    px = project(v, cam, size)
    w, h = size
    mx, my = margin * w, margin * h
    inside = (px[:, 0] > -mx) & (px[:, 0] < w + mx) & (px[:, 1] > -my) & (px[:, 1] < h + my)
    pos = np.asarray(cam.position)
    fwd = np.asarray(cam.focal_point) - pos
    in_front = (v - pos) @ fwd > 0
    ok_v = inside & in_front
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    to_cam = pos - v[f].mean(axis=1)
    cosang = np.einsum("ij,ij->i", fn, to_cam) / (
        np.linalg.norm(fn, axis=1) * np.linalg.norm(to_cam, axis=1) + 1e-12
    )
    keep = ok_v[f].any(axis=1) & (cosang > -0.25)
    faces = f[keep]
    if return_kept:
        return np.unique(faces), faces, keep
    return np.unique(faces), faces


class OffscreenRenderer:
    """One offscreen plotter kept alive for many frames (video export, lip-sync).

    ``render(vertices)`` moves the head's points in place and returns an (h, w, 3) uint8 RGB
    image. Close it when done (or use it as a context manager).

    ``cull=True`` (a fixed camera, as in video rendering): only the triangles that can be seen
    from the camera are drawn, chosen once on the neutral mesh with a margin for the motion of
    the skin (inside the picture grown by ``cull_margin`` of its size, not facing away). A
    software renderer's time grows with the triangle count, so a close-up gets much cheaper.
    """

    def __init__(
        self,
        mesh: FaceMesh,
        size=(800, 800),
        view: str = "front",
        *,
        background=BACKGROUND,
        colors=None,
        antialias: bool = True,
        cull: bool = False,
        cull_margin: float = 0.15,
    ):
        pv = _pv()
        self.mesh = mesh
        self._used = None
        if cull:
            used, faces, faces_kept = visible_subset(
                mesh, view_camera(mesh, view), size, cull_margin, return_kept=True
            )
            if len(faces):
                self._used = used
                remap = np.full(mesh.n_vertices, -1, np.int64)
                remap[used] = np.arange(len(used))
                vc = None if mesh.vertex_colors is None else mesh.vertex_colors[used]
                colors = None if colors is None else np.asarray(colors)[used]
                if colors is None and vc is None:
                    colors = head_colors(mesh)[used]
                mesh = FaceMesh(
                    mesh.vertices[used],
                    remap[faces],
                    vertex_colors=vc,
                    groups=_kept_groups(mesh, faces_kept),
                    landmarks={},
                    name=mesh.name,
                )
        self.size = (int(size[0]), int(size[1]))
        import vtk

        # Without a display VTK warns "bad X server connection" and falls back to EGL/OSMesa;
        # that warning is noise for a headless user, so it is muted while the window is made.
        quiet = not _has_display()
        if quiet:
            vtk.vtkObject.GlobalWarningDisplayOff()
        try:
            self.plotter = pv.Plotter(off_screen=True, window_size=list(self.size))
            self.plotter.render()
        except Exception as exc:  # VTK without an OpenGL context
            raise NurbsfaceError(f"cannot start offscreen rendering: {exc}") from None
        finally:
            if quiet:
                vtk.vtkObject.GlobalWarningDisplayOn()
        self.plotter.set_background([c / 255 for c in background])
        # SSAA (the only anti-aliasing VTK's OSMesa/EGL builds support) costs several times a
        # plain render: stills use it, per-frame video rendering may turn it off.
        # pyvista's theme asks for an 8-sample MSAA window, which a software renderer pays for
        # on every frame whether or not anti-aliasing is "enabled": switch it off explicitly.
        self.plotter.ren_win.SetMultiSamples(0)
        if antialias and self.size[0] * self.size[1] <= 1200 * 1200:
            self.plotter.enable_anti_aliasing("ssaa")
        self.head = add_head(self.plotter, mesh, colors=colors)
        add_lights(self.plotter)
        self.camera = set_view(self.plotter, self.mesh, view)
        self._closed = False

    def set_view(self, view: str) -> Camera:
        self.camera = set_view(self.plotter, self.mesh, view)
        return self.camera

    def render(self, vertices: np.ndarray | None = None) -> np.ndarray:
        if self._closed:
            raise RuntimeError("renderer is closed")
        if vertices is not None:
            # in place (the material parts are extracted from poly); pyvista's stub types
            # pyvista_ndarray.__setitem__ without slices
            self.head.poly.points[:] = (  # type: ignore[index]
                vertices if self._used is None else vertices[self._used]
            )
            update_normals(self.head.poly)
            self.head.sync()
        self.plotter.render()
        img = self.plotter.screenshot(return_img=True)
        return np.ascontiguousarray(img[:, :, :3])

    def close(self) -> None:
        if not self._closed:
            self.plotter.close()
            self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def render_image(
    mesh: FaceMesh, vertices=None, size=(1024, 1024), view="front", **kw
) -> np.ndarray:
    """Render a head to an (h, w, 3) uint8 RGB image."""
    with OffscreenRenderer(mesh, size, view, **kw) as r:
        return r.render(vertices)


def save_png(path, image: np.ndarray, *, force: bool = True) -> Path:
    """Write an RGB image to PNG atomically."""
    import cv2

    path = Path(path)
    with atomic_path(path, force=force) as tmp:
        ok = cv2.imwrite(str(tmp), cv2.cvtColor(np.asarray(image), cv2.COLOR_RGB2BGR))
        if not ok:
            raise NurbsfaceError(f"{path}: could not encode the image")
    return path


def render_png(path, mesh: FaceMesh, vertices=None, size=(1024, 1024), view="front", **kw) -> Path:
    """Render a head straight to a PNG file (atomic)."""
    return save_png(path, render_image(mesh, vertices, size, view, **kw))


def contact_sheet(
    images: list[np.ndarray], labels: list[str], columns: int = 3, background=BACKGROUND
) -> np.ndarray:
    """Tile equally sized RGB images with a label under each."""
    import cv2

    h, w = images[0].shape[:2]
    rows = (len(images) + columns - 1) // columns
    band = max(24, h // 14)
    sheet = np.zeros((rows * (h + band), columns * w, 3), np.uint8)
    sheet[:] = background
    for i, (img, lab) in enumerate(zip(images, labels)):
        r, c = divmod(i, columns)
        y, x = r * (h + band), c * w
        sheet[y : y + h, x : x + w] = img
        scale = band / 40
        (tw, th), _ = cv2.getTextSize(lab, cv2.FONT_HERSHEY_SIMPLEX, scale, 2)
        cv2.putText(
            sheet,
            lab,
            (x + (w - tw) // 2, y + h + (band + th) // 2),
            cv2.FONT_HERSHEY_SIMPLEX,
            scale,
            (235, 235, 235),
            2,
            cv2.LINE_AA,
        )
    return sheet
