"""Camera presets and pinhole projection, in plain numpy (no VTK).

The offscreen renderer and the editor's viewport put the VTK camera where :func:`view_camera`
says, and the lip-sync fidelity measurement projects the deformed head's lip landmarks with
:func:`project` through the very same camera, so a 3D lip measurement is in the pixels of the
rendered picture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import FaceMesh

VIEWS = ("front", "three-quarter", "side", "mouth", "lower-face")


@dataclass(frozen=True)
class Camera:
    """A perspective camera: position, focal point, up vector (model units), vertical view angle
    in degrees (VTK's convention)."""

    position: tuple[float, float, float]
    focal_point: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    view_angle: float = 30.0


def _face_frame(mesh: FaceMesh):
    """Centre and height of the part of the mesh worth framing (the face)."""
    lm = mesh.landmarks
    v = mesh.vertices
    if all(k in lm for k in ("forehead", "chin", "nose_tip")):
        top, chin = v[lm["forehead"]], v[lm["chin"]]
        centre = ((top + chin) / 2).copy()
        height = float(np.linalg.norm(top - chin)) * 1.9
        centre[2] = v[lm["nose_tip"]][2] - height * 0.35
        return centre, height
    lo, hi = v.min(axis=0), v.max(axis=0)
    return (lo + hi) / 2, float(np.max(hi - lo))


def _mouth_frame(mesh: FaceMesh, scale: float):
    lm = mesh.landmarks
    v = mesh.vertices
    keys = ("mouth_corner_l", "mouth_corner_r", "upper_lip_top", "lower_lip_bottom")
    if all(k in lm for k in keys):
        cl, cr = v[lm["mouth_corner_l"]], v[lm["mouth_corner_r"]]
        centre = (cl + cr + v[lm["upper_lip_top"]] + v[lm["lower_lip_bottom"]]) / 4
        return centre, scale * float(np.linalg.norm(cl - cr))
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre = np.array([(lo[0] + hi[0]) / 2, lo[1] + 0.3 * (hi[1] - lo[1]), hi[2]])
    return centre, 0.13 * scale * float(hi[1] - lo[1])


def view_camera(mesh: FaceMesh, view: str = "front", view_angle: float = 30.0) -> Camera:
    """The camera of a preset view (see :data:`VIEWS`).

    front: on +z; three-quarter: 35 degrees toward the subject's left (+x), a little from above;
    side: on +x; mouth: a front close-up of the lips; lower-face: nose to chin, the mouth large
    (the lip-sync panel's view).
    """
    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r} (choose from {', '.join(VIEWS)})")
    if view == "mouth":
        centre, size = _mouth_frame(mesh, 1.9)
        direction = np.array([0.0, 0.0, 1.0])
    elif view == "lower-face":
        centre, size = _mouth_frame(mesh, 3.3)
        centre = centre + np.array([0.0, 0.17 * size, 0.0])  # eyes to chin, the mouth large
        direction = np.array([0.0, 0.08, 1.0])
    else:
        centre, size = _face_frame(mesh)
        if view == "front":
            direction = np.array([0.0, 0.0, 1.0])
        elif view == "three-quarter":
            a = np.radians(35.0)
            direction = np.array([np.sin(a), 0.12, np.cos(a)])
        else:
            direction = np.array([1.0, 0.0, 0.0])
    direction = direction / np.linalg.norm(direction)
    dist = 0.5 * size / np.tan(np.radians(view_angle) / 2)
    pos = centre + direction * dist
    return Camera(_xyz(pos), _xyz(centre), (0.0, 1.0, 0.0), float(view_angle))


def _xyz(v) -> tuple[float, float, float]:
    """A (3,) array as a tuple of three Python floats."""
    x, y, z = (float(c) for c in np.asarray(v, dtype=float).reshape(3))
    return x, y, z


def project(points: np.ndarray, cam: Camera, size: tuple[int, int]) -> np.ndarray:
    """Project (n, 3) model points to (n, 2) image pixels (x right, y down) of an image of
    ``size = (width, height)``, as VTK renders it (vertical view angle, square pixels)."""
    w, h = size
    pos = np.asarray(cam.position, float)
    fwd = np.asarray(cam.focal_point, float) - pos
    fwd /= np.linalg.norm(fwd)
    up = np.asarray(cam.up, float)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    rel = np.asarray(points, float) - pos
    z = rel @ fwd
    f = 0.5 * h / np.tan(np.radians(cam.view_angle) / 2)  # focal length in pixels
    x = (rel @ right) / z * f + w / 2
    y = h / 2 - (rel @ up) / z * f
    return np.stack([x, y], axis=1)
