"""Muscles on any head: a landmark-relative template placed and projected onto a mesh.

A template (``resources/muscle_template.json``, format ``nurbsface-muscle-template``) describes
every muscle of the left side (and the midline ones) with control points given as
*affine combinations of landmarks plus an offset in the face frame, in units of the face size*:

    P = sum_i c_i L_i + S * (offset @ axes)

(face frame: origin between the eyes, x to the subject's left, y up, z out of the face;
S = height of the eye line above the mouth centre; see :func:`face_frame`). The point is then
projected onto the skin along a ray (default straight into the face, -z; lateral points give
their own ray) by taking the intersection nearest to it, and pushed ``depth * S`` under the skin
along the surface normal (negative depth = above the skin, for fatty-tissue points). Muscles
whose name ends in ``_l`` are mirrored to ``_r`` (landmark names ``_l`` <-> ``_r``, offset and ray
x negated). Influence radii are fractions of the muscle length (linear: ``rs = rs_frac * L``,
``rf = rf_frac * L``) or of S (sphincter ``ra``, ``rb``), so they scale with the face.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .errors import FileFormatError
from .geometry import ray_hits
from .jsonio import check_header, read_json
from .mesh import FaceMesh
from .muscles import (
    Control,
    FaceInfo,
    JawControl,
    LinearMuscle,
    LipSeal,
    MuscleSet,
    SphincterMuscle,
)

__all__ = [
    "TEMPLATE_FORMAT",
    "face_frame",
    "load_template",
    "place_muscles",
    "project_points",
    "ray_hits",
    "default_template_path",
]

TEMPLATE_FORMAT = "nurbsface-muscle-template"
TEMPLATE_VERSION = 1


def default_template_path() -> Path:
    from nurbsface.resources import resource_path

    return Path(resource_path("muscle_template.json"))


def face_frame(points: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, float]:
    """Face frame ``(origin (3,), axes (3, 3) rows x, y, z, S)`` from landmark positions.

    origin = mid-point of the two eye centres (mean of each eye's corners); x = from the right
    eye to the left eye; y = the model's +y made orthogonal to x (meshes are y up, face toward
    +z: FaceMesh convention); z = x cross y (out of the face); S = height of the eye line above
    the mouth centre (mid-point of upper_lip_bottom and lower_lip_top) along y.
    """
    el = (points["eye_inner_l"] + points["eye_outer_l"]) / 2
    er = (points["eye_inner_r"] + points["eye_outer_r"]) / 2
    o = (el + er) / 2
    x = el - er
    x /= np.linalg.norm(x)
    up = np.array([0.0, 1.0, 0.0])
    y = up - (up @ x) * x
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    mc = (points["upper_lip_bottom"] + points["lower_lip_top"]) / 2
    S = float((o - mc) @ y)
    if not S > 0:
        raise ValueError("landmarks: the mouth is not below the eyes")
    return o, np.stack([x, y, z]), S


# --------------------------------------------------------------------------- projection
def project_points(
    mesh: FaceMesh,
    skin_faces: np.ndarray,
    points: np.ndarray,
    rays: np.ndarray,
    depth: np.ndarray,
    max_dist: float = np.inf,
) -> np.ndarray:
    """Project points ``(k, 3)`` onto the skin along ``rays`` ``(k, 3)`` (nearest intersection),
    then move ``depth`` ``(k,)`` model units under the skin along the outward normal.

    Falls back to the nearest skin vertex when a ray misses or its nearest hit is farther than
    ``max_dist`` (e.g. a ray grazing under the chin that would land on the throat).
    """
    f = mesh.faces[skin_faces]
    tri = mesh.vertices[f]
    vn = mesh.vertex_normals()
    out = np.empty_like(points)
    skin_v = np.unique(f)
    for i, (p, r) in enumerate(zip(points, rays)):
        r = r / np.linalg.norm(r)
        t, ti, bc = ray_hits(tri, p, r, bary=True)
        if len(t) and np.min(np.abs(t)) <= max_dist:
            j = int(np.argmin(np.abs(t)))
            hit = p + t[j] * r
            n = bc[j] @ vn[f[ti[j]]]  # interpolated (smooth, symmetric) normal
            n /= max(np.linalg.norm(n), 1e-30)
            if n @ r > 0:
                n = -n
        else:
            k = skin_v[np.argmin(np.linalg.norm(mesh.vertices[skin_v] - p, axis=1))]
            hit = mesh.vertices[k]
            n = vn[k]
        out[i] = hit - depth[i] * n
    return out


# --------------------------------------------------------------------------- template
def load_template(path=None) -> dict:
    """Read and check a muscle template (FileFormatError naming file and field)."""
    path = Path(path) if path is not None else default_template_path()
    d = check_header(
        read_json(path, "muscle template"),
        path,
        TEMPLATE_FORMAT,
        TEMPLATE_VERSION,
        "muscle template",
    )
    if not isinstance(d.get("muscles"), list):
        raise FileFormatError(path, "must be a list", "muscles")
    for i, m in enumerate(d["muscles"]):
        if not isinstance(m, dict) or "name" not in m or "type" not in m:
            raise FileFormatError(path, "needs name and type", f"muscles[{i}]")
        for j, p in enumerate(m.get("points", [])):
            if not isinstance(p, dict) or not isinstance(p.get("at"), dict):
                raise FileFormatError(
                    path,
                    "a point needs 'at': {landmark: coefficient}",
                    f"muscles.{m['name']}.points[{j}]",
                )
    d["_source"] = str(path)
    return d


def _swap(name: str) -> str:
    if name.endswith("_l"):
        return name[:-2] + "_r"
    if name.endswith("_r"):
        return name[:-2] + "_l"
    return name


def _mirror_spec(m: dict) -> dict:
    r = json.loads(json.dumps(m))
    r["name"] = _swap(m["name"])
    for p in r.get("points", []):
        p["at"] = {_swap(k): v for k, v in p["at"].items()}
        off = p.get("offset", [0, 0, 0])
        p["offset"] = [-off[0], off[1], off[2]]
        if "ray" in p:
            p["ray"] = [-p["ray"][0], p["ray"][1], p["ray"][2]]
    return r


def place_muscles(
    mesh: FaceMesh,
    template: dict | None = None,
    *,
    jaw_pivot=None,
    skin_groups=("skin", "body"),
    symmetric: bool = True,
) -> MuscleSet:
    """Build the muscle set of ``mesh`` (which needs its landmarks) from ``template``.

    jaw_pivot : optional (3,) point on the TMJ axis (e.g. from the built-in head's parameters);
        default from the template's ``jaw.pivot`` (face-frame offset in S units).
    symmetric : for a symmetric mesh, mirror the placed left control points to the right
        (exact left/right mirror images) instead of projecting the right side on its own.
    Returns a bound :class:`MuscleSet`.
    """
    if template is None:
        template = load_template()
    src = template.get("_source", "template")
    lm = mesh.landmark_points()
    need = {
        "eye_inner_l",
        "eye_outer_l",
        "eye_inner_r",
        "eye_outer_r",
        "upper_lip_bottom",
        "lower_lip_top",
        "mouth_corner_l",
        "mouth_corner_r",
    }
    missing = sorted(need - set(lm))
    if missing:
        raise FileFormatError(
            mesh.source or mesh.name, f"missing landmarks: {', '.join(missing)}", "landmarks"
        )
    o, axes, S = face_frame(lm)
    # virtual landmarks used by the template
    lm = dict(lm)
    for s in ("l", "r"):
        lm[f"eye_center_{s}"] = (lm[f"eye_inner_{s}"] + lm[f"eye_outer_{s}"]) / 2
    lm["mouth_center"] = (lm["upper_lip_bottom"] + lm["lower_lip_top"]) / 2
    lm["eye_midpoint"] = o
    names = [g for g in skin_groups if g in mesh.groups]
    skin_faces = (
        np.concatenate([mesh.groups[g] for g in names]) if names else np.arange(mesh.n_faces)
    )
    jaw_spec = template.get("jaw", {})
    if jaw_pivot is None:
        jaw_pivot = o + S * (np.asarray(jaw_spec.get("pivot", [0.0, -0.75, -0.95]), float) @ axes)
    face = FaceInfo(
        o,
        axes,
        S,
        lm["upper_lip_bottom"],
        lm["lower_lip_top"],
        lm["mouth_corner_l"],
        lm["mouth_corner_r"],
        jaw_pivot,
    )
    specs = []
    for m in template["muscles"]:
        specs.append(m)
        if m["name"].endswith("_l"):
            specs.append(_mirror_spec(m))
    controls: list[Control] = []
    placed: dict[str, np.ndarray] = {}
    for m in specs:
        name = m["name"]
        f = f"muscles.{name}"
        try:
            pts_spec = m.get("points", [])
            P = np.zeros((len(pts_spec), 3))
            rays = np.zeros((len(pts_spec), 3))
            depth = np.zeros(len(pts_spec))
            proj = np.zeros(len(pts_spec), bool)
            for j, p in enumerate(pts_spec):
                base = sum(float(c) * lm[k] for k, c in p["at"].items())
                tot = sum(float(c) for c in p["at"].values())
                if abs(tot - 1.0) > 1e-6:
                    raise FileFormatError(
                        src, f"coefficients must sum to 1, got {tot}", f"{f}.points[{j}].at"
                    )
                P[j] = base + S * (np.asarray(p.get("offset", [0, 0, 0]), float) @ axes)
                rays[j] = np.asarray(p.get("ray", [0, 0, -1]), float) @ axes
                depth[j] = S * float(p.get("depth", 0.0))
                proj[j] = bool(p.get("project", True))
        except KeyError as exc:
            raise FileFormatError(src, f"unknown landmark {exc.args[0]!r}", f"{f}.points") from None
        if symmetric and name.endswith("_r") and _swap(name) in placed:
            P = face.mirror_x(placed[_swap(name)])
        elif len(P):
            P[proj] = project_points(mesh, skin_faces, P[proj], rays[proj], depth[proj], 0.3 * S)
        placed[name] = P
        t = m["type"]
        if t == "linear":
            ref = int(m.get("reference", 0))
            L = float(np.linalg.norm(P[-1] - P[ref]))
            controls.append(
                LinearMuscle(
                    name,
                    P,
                    degree=int(m.get("degree", 2)),
                    reference=ref,
                    current=int(m.get("current", ref)),
                    K=float(m.get("K", 1.0)),
                    zone_angle=float(m.get("zone_angle", 45.0)),
                    rs=float(m.get("rs_frac", 0.75)) * L,
                    rf=float(m.get("rf_frac", 1.25)) * L,
                    gain=float(m.get("gain", 2.0)),
                    samples=int(m.get("samples", 16)),
                    zone_axis=m.get("zone_axis", "centroid"),
                    lip=m.get("lip", "both"),
                    fat=m.get("fat", []),
                    lining=float(m.get("lining", 0.0)),
                )
            )
        elif t == "sphincter":
            controls.append(
                SphincterMuscle(
                    name,
                    P,
                    current=m["current"],
                    gains=m["gains"],
                    degree=int(m.get("degree", 3)),
                    K=float(m.get("K", 1.0)),
                    ra=float(m["ra_frac"]) * S,
                    rb=float(m["rb_frac"]) * S,
                    samples=int(m.get("samples", 64)),
                )
            )
        elif t == "jaw":
            kw = {k: m[k] for k in ("max_angle", "band_mid", "band_side", "back", "neck") if k in m}
            controls.append(JawControl(name, rigid_groups=m.get("rigid_groups", []), **kw))
        elif t == "lip_seal":
            kw = {k: m[k] for k in ("band", "lateral_end") if k in m}
            controls.append(LipSeal(name, **kw))
        else:
            raise FileFormatError(src, f"unknown type {t!r}", f"{f}.type")
    ms = MuscleSet(controls, face, skin_groups, name=f"muscles for {mesh.name}")
    for c in ms.controls.values():  # validates ranges (rs < rf, degrees, ...)
        try:
            type(c).from_dict(c.to_dict(), src)
        except FileFormatError as exc:
            raise FileFormatError(src, exc.problem, exc.field) from None
    return ms.bind(mesh)


# --------------------------------------------------------------------------- the built-in set
DEFAULT_MUSCLES = "muscles_default.json"


def builtin_jaw_pivot() -> np.ndarray:
    """Mid-point of the built-in head's two temporomandibular joints (its generator's constants)."""
    from .head import default_head_constants

    c = default_head_constants()
    return (np.asarray(c["jaw_pivot_l"], float) + np.asarray(c["jaw_pivot_r"], float)) / 2


def build_default_muscles(mesh: FaceMesh | None = None, template=None) -> MuscleSet:
    """The template placed on the built-in head (what resources/muscles_default.json holds)."""
    from .head import load_default_head

    mesh = load_default_head() if mesh is None else mesh
    ms = place_muscles(mesh, template, jaw_pivot=builtin_jaw_pivot())
    ms.name = "built-in muscle set (muscle_template.json placed on the built-in head)"
    return ms


def default_muscle_set(mesh: FaceMesh | None = None) -> MuscleSet:
    """The shipped muscle set (resources/muscles_default.json), bound to the built-in head."""
    from nurbsface.resources import resource_path

    from .head import load_default_head

    return MuscleSet.load(
        resource_path(DEFAULT_MUSCLES), load_default_head() if mesh is None else mesh
    )


def muscles_for(mesh: FaceMesh, project=None, *, empty_ok: bool = False) -> MuscleSet:
    """The one decision of which muscle set a head gets (CLI, export, lip-sync, editor), bound
    to ``mesh``:

    1. the project's own muscle set, when ``project`` has one;
    2. the shipped set (resources/muscles_default.json) for the built-in head;
    3. the template placed on ``mesh`` from its landmarks (:func:`place_muscles`);
    4. with ``empty_ok`` (the editor, where landmarks can be picked later) an empty set on the
       face frame of :func:`face_info_for` when the mesh lacks the landmarks to place it;
       otherwise a :class:`FileFormatError` naming the mesh.
    """
    from .head import DEFAULT_HEAD_NAME

    ms = None if project is None else project.muscle_set()
    if ms is not None:
        return ms.bind(mesh)
    if mesh.source is None and mesh.name == DEFAULT_HEAD_NAME:
        return default_muscle_set(mesh)
    try:
        if not mesh.landmarks:
            raise FileFormatError(
                mesh.source or mesh.name,
                "muscles need the mesh's landmarks (give --landmarks FILE.json)",
                "landmarks",
            )
        return place_muscles(mesh)
    except FileFormatError:
        if not empty_ok:
            raise
    return MuscleSet([], face_info_for(mesh)).bind(mesh)


def face_info_for(mesh: FaceMesh) -> FaceInfo:
    """A FaceInfo for any mesh: from its landmarks when it has them, else from its bounding box
    (y up, face toward +z), so that muscles can be added by hand to a mesh without landmarks."""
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
    jaw_pivot = np.array([origin[0], origin[1] - 0.6 * scale, origin[2] - 1.1 * scale])
    return FaceInfo(origin, np.eye(3), scale, ub, lt, cl, cr, jaw_pivot)


if __name__ == "__main__":  # pragma: no cover - regenerates the shipped set
    from nurbsface.resources import resource_path

    build_default_muscles().save(resource_path(DEFAULT_MUSCLES))
