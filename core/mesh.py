"""Face meshes: the ``FaceMesh`` model, loading OBJ/PLY/STL/glTF, landmarks files.

Units are the file's own; the built-in head is in millimetres, y up, looking toward +z, the
subject's left at +x. Quads and polygons are triangulated (fan). Every reading problem is a
:class:`~nurbsface.core.errors.FileFormatError` naming the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .atomic import atomic_write_json
from .errors import FileFormatError
from .jsonio import check_header, read_json

__all__ = [
    "FaceMesh",
    "load_mesh",
    "load_landmarks",
    "save_landmarks",
    "validate_mesh_arrays",
    "vertex_normals",
    "MESH_SUFFIXES",
    "LANDMARK_NAMES",
]

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".gltf", ".glb")

#: Landmarks every face mesh needs (the built-in head has more).
LANDMARK_NAMES = (
    "forehead",
    "brow_inner_l",
    "brow_inner_r",
    "brow_outer_l",
    "brow_outer_r",
    "eye_inner_l",
    "eye_inner_r",
    "eye_outer_l",
    "eye_outer_r",
    "nose_tip",
    "mouth_corner_l",
    "mouth_corner_r",
    "upper_lip_top",
    "upper_lip_bottom",
    "lower_lip_top",
    "lower_lip_bottom",
    "chin",
)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals ``(n, 3)`` (zero-area neighbourhoods get +z)."""
    v = vertices
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    ln = np.linalg.norm(n, axis=1)
    bad = ln < 1e-20
    n[bad] = (0.0, 0.0, 1.0)
    ln[bad] = 1.0
    return n / ln[:, None]


def validate_mesh_arrays(vertices, faces, source="mesh") -> tuple[np.ndarray, np.ndarray]:
    """Check and convert mesh arrays; raise FileFormatError naming ``source``.

    vertices : (n, 3) finite floats ; faces : (m, 3) ints in [0, n). Returns float64/int64 copies.
    """
    try:
        v = np.asarray(vertices, dtype=float)
        f = np.asarray(faces)
    except (TypeError, ValueError) as exc:
        raise FileFormatError(source, f"not a triangle mesh ({exc})") from None
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
        raise FileFormatError(
            source, f"needs an (n, 3) vertex array, got shape {v.shape}", "vertices"
        )
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1:
        raise FileFormatError(
            source, f"needs an (m, 3) triangle array, got shape {f.shape}", "faces"
        )
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise FileFormatError(source, "face indices are not integers", "faces")
    f = f.astype(np.int64)
    bad_v = ~np.all(np.isfinite(v), axis=1)
    if bad_v.any():
        i = int(np.nonzero(bad_v)[0][0])
        raise FileFormatError(
            source,
            f"{int(bad_v.sum())} vertices are NaN or infinite (first: vertex {i})",
            "vertices",
        )
    if f.min() < 0 or f.max() >= v.shape[0]:
        j = int(np.nonzero((f < 0).any(axis=1) | (f >= v.shape[0]).any(axis=1))[0][0])
        raise FileFormatError(
            source,
            f"face {j} refers to vertex {f[j].tolist()} but there are {v.shape[0]} vertices",
            "faces",
        )
    return v.copy(), f.copy()


@dataclass(eq=False)
class FaceMesh:
    """A triangle mesh of a head.

    vertices : (n, 3) float64, model units (mm for the built-in head)
    faces : (m, 3) int64 triangle vertex indices
    groups : name -> (k,) int64 face indices (OBJ groups; the built-in head has ``skin``,
        ``eye_l``, ``eye_r``, ...). Empty means one group.
    vertex_colors : optional (n, 3) uint8
    landmarks : name -> vertex index
    source : where it was loaded from (``None`` for the built-in head)
    """

    vertices: np.ndarray
    faces: np.ndarray
    groups: dict[str, np.ndarray] = field(default_factory=dict)
    vertex_colors: np.ndarray | None = None
    landmarks: dict[str, int] = field(default_factory=dict)
    source: Path | None = None
    name: str = "mesh"

    def __post_init__(self):
        self.vertices, self.faces = validate_mesh_arrays(
            self.vertices, self.faces, self.source or self.name
        )
        self.groups = {k: np.asarray(v, dtype=np.int64) for k, v in self.groups.items()}
        self._normals = None

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def vertex_normals(self) -> np.ndarray:
        """Unit vertex normals of the neutral mesh (cached)."""
        if self._normals is None:
            self._normals = vertex_normals(self.vertices, self.faces)
        return self._normals

    def group_vertices(self, *names: str) -> np.ndarray:
        """Sorted unique vertex indices of the faces of the named groups."""
        fs = [self.groups[n] for n in names if n in self.groups]
        if not fs:
            return np.zeros(0, dtype=np.int64)
        return np.unique(self.faces[np.concatenate(fs)].reshape(-1))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def landmark_points(self) -> dict[str, np.ndarray]:
        return {k: self.vertices[i] for k, i in self.landmarks.items()}

    def copy(self, vertices: np.ndarray | None = None) -> FaceMesh:
        return FaceMesh(
            self.vertices if vertices is None else vertices,
            self.faces,
            dict(self.groups),
            self.vertex_colors,
            dict(self.landmarks),
            self.source,
            self.name,
        )


# --------------------------------------------------------------------------- OBJ
#: largest vertex index an OBJ face may use (far beyond any head mesh, inside int32)
_MAX_OBJ_INDEX = 2**31 - 1
#: largest mesh or landmarks file read (bytes)
MAX_MESH_BYTES = 256 * 1024 * 1024
#: most vertices a head mesh may have
MAX_VERTICES = 2_000_000
MAX_LANDMARKS_BYTES = 8 * 1024 * 1024


def _check_size(path: Path, limit: int, what: str) -> None:
    """Refuse non-regular files (a FIFO or device would block or never end) and files larger
    than ``limit`` before reading them."""
    import stat

    try:
        st = path.stat()
    except OSError as exc:
        raise FileFormatError(path, f"cannot read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise FileFormatError(path, f"is a folder, not a {what}")
    if not stat.S_ISREG(st.st_mode):
        raise FileFormatError(path, f"is not a regular file (a device or pipe), not a {what}")
    if st.st_size > limit:
        raise FileFormatError(
            path,
            f"is {st.st_size / 1e6:.0f} MB, larger than a {what} can be ({limit / 1e6:.0f} MB)",
        )


def _load_obj(path: Path) -> FaceMesh:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise FileFormatError(path, f"cannot read: {exc.strerror or exc}") from None
    verts: list[list[float]] = []
    tris: list[tuple[int, int, int]] = []
    tri_group: list[int] = []
    group_names: list[str] = ["default"]
    gid = 0
    group_index = {"default": 0}
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line[0] == "#":
            continue
        head, _, rest = line.partition(" ")
        if head == "v":
            parts = rest.split()
            if len(parts) < 3:
                raise FileFormatError(path, f"line {lineno}: vertex needs 3 coordinates")
            if len(verts) >= MAX_VERTICES:
                raise FileFormatError(path, f"more than {MAX_VERTICES} vertices: not a head mesh")
            try:
                verts.append([float(parts[0]), float(parts[1]), float(parts[2])])
            except ValueError:
                raise FileFormatError(path, f"line {lineno}: bad vertex {rest[:40]!r}") from None
        elif head == "f":
            idx = []
            for tok in rest.split():
                s = tok.split("/")[0]
                try:
                    i = int(s)
                except ValueError:
                    raise FileFormatError(
                        path, f"line {lineno}: bad face index {tok[:40]!r}"
                    ) from None
                if i == 0 or abs(i) > _MAX_OBJ_INDEX:
                    raise FileFormatError(
                        path,
                        f"line {lineno}: face index {s[:24]} out of range (OBJ indices start at 1)",
                    )
                idx.append(i - 1 if i > 0 else len(verts) + i)
            if len(idx) < 3:
                raise FileFormatError(path, f"line {lineno}: a face needs at least 3 vertices")
            for k in range(1, len(idx) - 1):  # fan triangulation (quads -> 2 triangles)
                tris.append((idx[0], idx[k], idx[k + 1]))
                tri_group.append(gid)
        elif head in ("g", "o"):
            name = rest.strip() or "default"
            if name not in group_index:
                group_index[name] = len(group_names)
                group_names.append(name)
            gid = group_index[name]
    if not verts:
        raise FileFormatError(path, "no vertices: not an OBJ mesh")
    if not tris:
        raise FileFormatError(path, "no faces: not a surface mesh")
    tg = np.asarray(tri_group)
    groups = {n: np.nonzero(tg == i)[0] for i, n in enumerate(group_names) if np.any(tg == i)}
    if list(groups) == ["default"]:
        groups = {}
    return FaceMesh(np.asarray(verts), np.asarray(tris), groups, source=path, name=path.stem)


def _load_trimesh(path: Path) -> FaceMesh:
    try:
        import trimesh
    except ImportError:  # pragma: no cover - trimesh is a dependency
        raise FileFormatError(path, "reading this format needs the trimesh package") from None
    try:
        obj = trimesh.load(str(path), force=None, process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        raise FileFormatError(path, f"cannot read as {path.suffix[1:].upper()}: {exc}") from None
    groups: dict[str, np.ndarray] = {}
    if isinstance(obj, trimesh.Scene):
        parts = []
        off_v = 0
        off_f = 0
        for k, geom in enumerate(obj.dump(concatenate=False)):  # transforms applied
            if not isinstance(geom, trimesh.Trimesh):
                continue
            name = geom.metadata.get("name") or f"part{k}"
            parts.append((geom.vertices, geom.faces + off_v))
            groups[str(name)] = np.arange(off_f, off_f + len(geom.faces))
            off_v += len(geom.vertices)
            off_f += len(geom.faces)
        if not parts:
            raise FileFormatError(path, "contains no triangle mesh")
        v = np.concatenate([p[0] for p in parts])
        f = np.concatenate([p[1] for p in parts])
        if len(groups) == 1:
            groups = {}
    elif isinstance(obj, trimesh.Trimesh):
        v, f = obj.vertices, obj.faces
    else:
        raise FileFormatError(path, "contains no triangle mesh (a point cloud or an empty scene)")
    if len(f) == 0:
        raise FileFormatError(path, "contains no faces")
    return FaceMesh(np.asarray(v), np.asarray(f), groups, source=path, name=path.stem)


def load_mesh(path, landmarks=None) -> FaceMesh:
    """Load a head mesh (OBJ with quads/groups, PLY, STL, glTF, GLB).

    ``landmarks``: optional path of a landmarks JSON for this mesh. Raises FileFormatError
    (naming the file) for a missing, unreadable or invalid file.
    """
    path = Path(path)
    if not path.exists():
        raise FileFormatError(path, "no such file")
    if path.is_dir():
        raise FileFormatError(path, "is a folder, not a mesh file")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise FileFormatError(
            path, f"unknown mesh format {suffix!r} (use one of {', '.join(MESH_SUFFIXES)})"
        )
    _check_size(path, MAX_MESH_BYTES, "mesh file")
    mesh = _load_obj(path) if suffix == ".obj" else _load_trimesh(path)
    if mesh.n_vertices > MAX_VERTICES or mesh.n_faces > 2 * MAX_VERTICES:
        raise FileFormatError(
            path,
            f"{mesh.n_vertices} vertices, {mesh.n_faces} faces: more than "
            f"a head mesh can have here ({MAX_VERTICES} vertices)",
        )
    if landmarks is not None:
        mesh.landmarks = load_landmarks(landmarks, mesh.n_vertices)
        check_landmark_geometry(mesh.vertices, mesh.landmarks, landmarks)
    return mesh


# --------------------------------------------------------------------------- landmarks
LANDMARKS_FORMAT = "nurbsface-landmarks"
LANDMARKS_VERSION = 1


def load_landmarks(path, n_vertices: int | None = None, required=LANDMARK_NAMES) -> dict[str, int]:
    """Read ``{"format": "nurbsface-landmarks", "version": 1, "landmarks": {name: index}}``."""
    path = Path(path)
    _check_size(path, MAX_LANDMARKS_BYTES, "landmarks file")
    return landmarks_from_dict(read_json(path, "landmarks file"), path, n_vertices, required)


def check_landmark_geometry(vertices: np.ndarray, landmarks: dict[str, int], source) -> None:
    """The landmarks make a face the muscle placement can use: two separate eyes side by side,
    the mouth below the eyes, two separate mouth corners. FileFormatError naming ``source``."""
    need = (
        "eye_inner_l",
        "eye_outer_l",
        "eye_inner_r",
        "eye_outer_r",
        "mouth_corner_l",
        "mouth_corner_r",
        "upper_lip_bottom",
        "lower_lip_top",
    )
    if any(k not in landmarks for k in need):
        return  # the missing ones are reported where they are needed
    v = np.asarray(vertices, float)
    p = {k: v[landmarks[k]] for k in need}
    size = float(np.ptp(v, axis=0).max()) or 1.0
    eps = 1e-6 * size
    el = (p["eye_inner_l"] + p["eye_outer_l"]) / 2
    er = (p["eye_inner_r"] + p["eye_outer_r"]) / 2
    x = el - er
    up = np.array([0.0, 1.0, 0.0])
    xn = float(np.linalg.norm(x))
    if xn <= eps:
        raise FileFormatError(source, "the left and right eye are at the same place", "landmarks")
    x = x / xn
    if abs(float(up @ x)) > 0.95:
        raise FileFormatError(
            source,
            "the eyes are one above the other, not side by side (the mesh must be y up, facing +z)",
            "landmarks",
        )
    y = up - (up @ x) * x
    y /= np.linalg.norm(y)
    mc = (p["upper_lip_bottom"] + p["lower_lip_top"]) / 2
    if not float(((el + er) / 2 - mc) @ y) > eps:
        raise FileFormatError(
            source, "the mouth is not below the eyes (the mesh must be y up)", "landmarks"
        )
    if (
        landmarks["mouth_corner_l"] == landmarks["mouth_corner_r"]
        or float(np.linalg.norm(p["mouth_corner_l"] - p["mouth_corner_r"])) <= eps
    ):
        raise FileFormatError(source, "both mouth corners are on the same vertex", "landmarks")


def landmarks_from_dict(data, source, n_vertices=None, required=LANDMARK_NAMES) -> dict[str, int]:
    check_header(data, source, LANDMARKS_FORMAT, LANDMARKS_VERSION, "landmarks file")
    lm = data.get("landmarks")
    if not isinstance(lm, dict):
        raise FileFormatError(source, "must be an object {name: vertex_index}", "landmarks")
    out: dict[str, int] = {}
    for k, v in lm.items():
        if isinstance(v, bool) or not isinstance(v, int):
            raise FileFormatError(
                source, f"vertex index must be an integer, got {v!r}", f"landmarks.{k}"
            )
        if v < 0 or (n_vertices is not None and v >= n_vertices):
            raise FileFormatError(
                source,
                f"vertex index {v} out of range (mesh has {n_vertices} vertices)",
                f"landmarks.{k}",
            )
        out[str(k)] = int(v)
    missing = [n for n in required if n not in out]
    if missing:
        raise FileFormatError(source, f"missing landmarks: {', '.join(missing)}", "landmarks")
    return out


def landmarks_to_dict(landmarks: dict[str, int]) -> dict:
    return {
        "format": LANDMARKS_FORMAT,
        "version": LANDMARKS_VERSION,
        "landmarks": {k: int(v) for k, v in landmarks.items()},
    }


def save_landmarks(path, landmarks: dict[str, int]) -> None:
    """Write a landmarks file atomically."""
    atomic_write_json(path, landmarks_to_dict(landmarks))
