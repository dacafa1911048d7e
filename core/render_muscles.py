"""Muscle overlays for offscreen renders: curves and control points drawn over the skin.

pyvista is imported lazily (inside functions), like core/render.py. Curves are drawn with the
weights of the given activation (a contracting linear muscle's curve slides towards its
attachment, method.md 1.4). Points under the skin (muscle paths lie on or just under it) are
lifted just above the (deformed) skin along its normal so that they stay visible.
"""

from __future__ import annotations

import numpy as np

from .mesh import vertex_normals
from .muscles import JawControl, LinearMuscle, LipSeal, MuscleSet, SphincterMuscle

__all__ = ["muscle_overlay", "add_muscles"]

#: RGB 0..1 per muscle kind
COLORS = {
    "linear": (0.15, 0.45, 0.95),
    "sphincter": (0.95, 0.35, 0.1),
    "fat": (1.0, 0.85, 0.1),
    "reference": (0.9, 0.1, 0.1),
    "point": (0.1, 0.1, 0.1),
}


def muscle_overlay(
    ms: MuscleSet,
    vertices: np.ndarray,
    faces: np.ndarray,
    activations: dict | None = None,
    samples: int = 48,
    lift: float = 0.012,
) -> dict:
    """Polylines and points to draw, in model units, lifted onto the skin's outside.

    Returns ``{"curves": [(kind, (k, 3) polyline, closed)], "points": [(kind, (3,))]}``.
    ``lift`` is in units of the face size.
    """
    from scipy.spatial import cKDTree

    from .nurbs import uniform_params

    acts = ms.check_activations(activations or {})
    skin = ms._ctx.skin if ms._ctx is not None else np.arange(len(vertices))
    sv = vertices[skin]
    normals = vertex_normals(vertices, faces)[skin]
    tree = cKDTree(sv)
    h = lift * ms.face.scale

    def up(p):
        p = np.atleast_2d(p)
        _, j = tree.query(p)
        off = np.einsum("ij,ij->i", p - sv[j], normals[j])
        lifted = np.where((off < h)[:, None], p + (h - off)[:, None] * normals[j], p)
        return lifted

    curves, points = [], []
    for c in ms.controls.values():
        a = acts.get(c.name, 0.0)
        if isinstance(c, LinearMuscle):
            cv = c.curve().with_weights(c.weights(a))
            curves.append(("linear", up(cv.evaluate(uniform_params(samples))), False))
            fat = {f["index"] for f in c.fat}
            for i, p in enumerate(c.control_points):
                kind = "reference" if i == c.reference else "fat" if i in fat else "point"
                points.append((kind, up(p)[0]))
        elif isinstance(c, SphincterMuscle):
            cv = c.curve().with_weights(c.weights(a))
            curves.append(
                ("sphincter", up(cv.evaluate(uniform_params(samples, closed=True))), True)
            )
            for i, p in enumerate(c.control_points):
                points.append(("fat" if i in c.current else "point", up(p)[0]))
        elif isinstance(c, (JawControl, LipSeal)):
            continue
    return {"curves": curves, "points": points}


def add_muscles(
    plotter, ms: MuscleSet, vertices: np.ndarray, faces: np.ndarray, activations: dict | None = None
) -> list:
    """Add the overlay of :func:`muscle_overlay` to a pyvista plotter; returns the actors.

    Adds with ``render=False``: the caller renders once when the picture is complete."""
    import pyvista as pv

    ov = muscle_overlay(ms, vertices, faces, activations)
    S = ms.face.scale
    actors = []
    for kind, line, closed in ov["curves"]:
        pts = np.vstack([line, line[:1]]) if closed else line
        poly = pv.lines_from_points(pts)
        actors.append(
            plotter.add_mesh(
                poly.tube(radius=0.007 * S),
                color=COLORS[kind],
                smooth_shading=True,
                ambient=0.3,
                render=False,
            )
        )
    for kind in ("point", "reference", "fat"):
        pts = [p for k, p in ov["points"] if k == kind]
        if pts:
            r = 0.016 * S if kind != "point" else 0.012 * S
            glyphs = pv.PolyData(np.array(pts)).glyph(
                geom=pv.Sphere(radius=r), scale=False, orient=False
            )
            actors.append(
                plotter.add_mesh(
                    glyphs, color=COLORS[kind], smooth_shading=True, ambient=0.3, render=False
                )
            )
    return actors
