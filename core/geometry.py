"""Small geometric kernels shared by the head generator, muscle placement and the tests."""

from __future__ import annotations

import numpy as np


def ray_hits(tri: np.ndarray, origin, direction, bary: bool = False, tol: float = 1e-9):
    """All intersections of the line ``origin + t direction`` with triangles ``(m, 3, 3)``.

    Moller & Trumbore (1997), vectorised over the triangles. ``tol`` widens the triangles a
    little so a ray through a shared edge (the midline) hits at least one side. Returns
    ``(t (k,), triangle index (k,))`` (t may be negative: the whole line); with ``bary=True`` also
    the barycentric coordinates ``(k, 3)`` of the hits.
    """
    origin = np.asarray(origin, float)
    direction = np.asarray(direction, float)
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    p = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-18
    inv = np.zeros_like(det)
    inv[ok] = 1.0 / det[ok]
    s = origin - tri[:, 0]
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ direction) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= -tol) & (v >= -tol) & (u + v <= 1 + tol)
    if bary:
        return t[hit], np.nonzero(hit)[0], np.stack([1 - u[hit] - v[hit], u[hit], v[hit]], 1)
    return t[hit], np.nonzero(hit)[0]
