"""Teeth, gums and tongue of the built-in head: closed analytic meshes inside the mouth cavity.

Build-time code (called by :func:`nurbsface.headgen.build.assemble`). Every part is a
superellipsoid patch (``|x|^p + |y|^p + |z|^p = 1`` on a UV grid, Barr 1981) shaped, placed
along a parabolic dental arch and fitted into the mouth cavity of the SDF
(``PARAMS["mouth"]["cavity_*"]``, evaluated in the same arch-bent coordinates ``z' = z + x^2 /
2R`` as the cut) with a clearance of ``teeth.clearance`` mm: a part that would reach the cavity
wall is shrunk toward its biting edge (teeth, gums) or its floor (tongue) by bisection.

Frame: mm, y up, face toward +z, subject's left = +x. Left-side teeth are built and mirrored, so
the parts are exactly left-right symmetric like the skin.

Groups (face index sets of the head): ``teeth_upper``, ``gums_upper`` (fixed to the skull),
``teeth_lower``, ``gums_lower``, ``tongue`` (ride the jaw: :class:`~nurbsface.core.muscles.
JawControl` rotates them rigidly).
"""

from __future__ import annotations

import numpy as np

__all__ = ["MOUTH_GROUPS", "mouth_parts", "superellipsoid"]

#: Part groups in the order they are appended to the head (after the eyes).
MOUTH_GROUPS = ("teeth_upper", "gums_upper", "teeth_lower", "gums_lower", "tongue")


def _spow(c, e):
    return np.sign(c) * np.abs(c) ** e


def superellipsoid(n_lat: int, n_lon: int, p: float):
    """Unit superellipsoid ``|x|^p + |y|^p + |z|^p = 1`` as a closed UV mesh, poles on +-y.

    Returns (V (n, 3), F (m, 3)) with outward orientation, ``n = 2 + (n_lat - 1) n_lon``.
    ``p = 2`` is the sphere; larger p is boxier.
    """
    th = np.linspace(0.0, np.pi, n_lat + 1)[1:-1]  # from +y down to -y
    ph = np.linspace(0.0, 2.0 * np.pi, n_lon, endpoint=False)
    T, Ph = np.meshgrid(th, ph, indexing="ij")
    e = 2.0 / p
    y = _spow(np.cos(T), e)
    r = _spow(np.sin(T), e)
    x = r * _spow(np.cos(Ph), e)
    z = r * _spow(np.sin(Ph), e)
    V = np.vstack([[0.0, 1.0, 0.0], np.stack([x, y, z], -1).reshape(-1, 3), [0.0, -1.0, 0.0]])
    nl = len(th)
    idx = 1 + np.arange(nl * n_lon).reshape(nl, n_lon)
    nxt = np.roll(idx, -1, axis=1)
    faces = [np.stack([np.zeros(n_lon, np.int64), nxt[0], idx[0]], 1)]
    a, b, c, d = idx[:-1], nxt[:-1], idx[1:], nxt[1:]
    faces.append(np.stack([a, b, c], -1).reshape(-1, 3))
    faces.append(np.stack([b, d, c], -1).reshape(-1, 3))
    last = len(V) - 1
    faces.append(np.stack([np.full(n_lon, last), idx[-1], nxt[-1]], 1))
    F = np.vstack(faces)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        F = F[:, ::-1].copy()
    return V, F


class _Arch:
    """Parabolic arch ``z = z0 - x^2 / (2 R)`` (labial line), parametrised by arc length."""

    def __init__(self, z0: float, R: float):
        self.z0, self.R = float(z0), float(R)
        xs = np.linspace(0.0, 60.0, 6001)
        ds = np.sqrt(1.0 + (xs / self.R) ** 2) * (xs[1] - xs[0])
        self._x = xs
        self._s = np.concatenate([[0.0], np.cumsum(0.5 * (ds[1:] + ds[:-1]))])

    def frame(self, s: float):
        """Point, tangent (toward +x), outward normal at arc length s >= 0."""
        x = float(np.interp(s, self._s, self._x))
        z = self.z0 - x * x / (2.0 * self.R)
        t = np.array([1.0, 0.0, -x / self.R])
        t /= np.linalg.norm(t)
        n = np.array([x / self.R, 0.0, 1.0])
        n /= np.linalg.norm(n)
        return np.array([x, 0.0, z]), t, n


def _cavity_level(P, pts, margin):
    """Normalised cavity ellipsoid value (< 1 inside) with radii shrunk by ``margin`` mm."""
    M = P["mouth"]
    c = np.asarray(M["cavity_centre"], float)
    r = np.asarray(M["cavity_radii"], float) - margin
    zb = pts[:, 2] + pts[:, 0] ** 2 / (2.0 * M["arch_radius"])
    q = np.stack([pts[:, 0], pts[:, 1], zb], 1)
    return np.sqrt((((q - c) / r) ** 2).sum(1))


def _fit(P, make, margin, lo=0.2):
    """Largest s in [lo, 1] with make(s) inside the cavity (bisection); returns make(s)."""
    V = make(1.0)
    if _cavity_level(P, V, margin).max() <= 1.0:
        return V
    a, b = lo, 1.0
    for _ in range(30):
        m = 0.5 * (a + b)
        if _cavity_level(P, make(m), margin).max() <= 1.0:
            a = m
        else:
            b = m
    return make(a)


def _tooth_shape(U, kind: str, upper: bool, width, height, depth):
    """Shape a unit superellipsoid into a crown (+ hidden root stub), local frame.

    Local axes: x along the arch, y toward the root (1 = cervical end), z labial. Returns (n, 3)
    local coordinates in mm with the biting edge at y = 0 and the cervical end at y = height.
    """
    x, y, z = U[:, 0], U[:, 1], U[:, 2]
    t = 0.5 * (y + 1.0)  # 0 at the biting edge, 1 at the root
    if kind == "incisor":
        thick = 0.35 + 0.65 * np.sqrt(t)  # thin biting edge, thick neck
        wide = 1.0 - 0.18 * t * t  # narrower toward the neck
        lab = 0.25 * (1.0 - x * x)  # a slightly convex labial face
    elif kind == "canine":
        thick = 0.55 + 0.45 * np.sqrt(t)
        wide = 1.0 - 0.15 * t * t
        lab = 0.3 * (1.0 - x * x)
    else:  # premolar
        thick = 0.85 + 0.15 * t
        wide = 1.0 - 0.1 * t * t
        lab = 0.15 * (1.0 - x * x)
    X = 0.5 * width * x * wide
    Z = 0.5 * depth * (z * thick + lab * (z > 0) * 0.15)
    Y = height * t
    if kind == "canine":  # a cusp tip at the middle
        Y = Y - 0.9 * (1.0 - np.abs(x)) ** 2 * (1.0 - t) ** 2
    return np.stack([X, Y, Z], 1)


def _place(local, origin, t, n, up):
    """Local (x along t, y along up, z along n) -> head coordinates."""
    return origin + local[:, :1] * t + local[:, 1:2] * up + local[:, 2:3] * n


def _mirror(V, F):
    return V * np.array([-1.0, 1.0, 1.0]), F[:, ::-1].copy()


def _arch_row(P, upper: bool):
    """One jaw's teeth and gum blobs (left side built, mirrored). Returns lists of (V, F)."""
    T = P["teeth"]
    key = "upper" if upper else "lower"
    A = T[key]
    arch = _Arch(A["labial_z"], A["arch_radius"])
    up = np.array([0.0, 1.0, 0.0]) if upper else np.array([0.0, -1.0, 0.0])
    U, Fu = superellipsoid(T["n_lat"], T["n_lon"], T["expo"])
    G, Fg = superellipsoid(T["gum_n_lat"], T["gum_n_lon"], T["gum_expo"])
    if not upper:  # the local frame (along, down, out) is left-handed: keep faces outward
        Fu, Fg = Fu[:, ::-1].copy(), Fg[:, ::-1].copy()
    margin = T["clearance"]
    teeth, gums = [], []
    s = 0.5 * T["gap"]
    for kind, w, h, d, edge in A["teeth"]:
        sc = s + 0.5 * w
        s += w + T["gap"]
        p0, tt, nn = arch.frame(sc)
        # the tooth's centre line sits half its depth behind the labial arch
        base = p0 - 0.5 * d * nn
        base[1] = edge

        def make_tooth(f, kind=kind, w=w, h=h, d=d, base=base, tt=tt, nn=nn):
            loc = _tooth_shape(U, kind, upper, w, h * f, d)
            return _place(loc, base, tt, nn, up)

        Vt = _fit(P, make_tooth, margin)
        teeth.append((Vt, Fu))
        # a gum blob over the tooth's neck, a little wider and deeper than the tooth; a blob
        # that would reach the cavity wall is made lower and thinner about its centre
        neck = float(((Vt - base) @ up).max())
        gh = T["gum_height"]
        gc = base + up * (neck - 0.2 * gh)

        def make_gum(f, w=w, d=d, gc=gc, tt=tt, nn=nn, gh=gh):
            g = 0.5 + 0.5 * f
            loc = G * np.array(
                [0.5 * w + T["gum_overlap"] * g, 0.5 * gh * f, (0.5 * d + T["gum_thick"]) * g]
            )
            return _place(loc, gc, tt, nn, up)

        gums.append((_fit(P, make_gum, margin), Fg))
    out_t = teeth + [_mirror(V, F) for V, F in teeth]
    out_g = gums + [_mirror(V, F) for V, F in gums]
    return out_t, out_g


def _tongue(P):
    T = P["teeth"]["tongue"]
    U, F = superellipsoid(T["n_lat"], T["n_lon"], T["expo"])
    c = np.asarray(T["centre"], float)
    r = np.asarray(T["radii"], float)

    def make(f):
        x, y, z = U[:, 0], U[:, 1], U[:, 2]
        front = np.clip(z, 0.0, 1.0)
        X = r[0] * x * (1.0 - T["tip_narrow"] * front**2)
        Y = r[1] * f * y
        # a shallow median groove on the top surface and a flatter, lower tip
        Y = Y - T["groove"] * np.exp(-((X / 4.0) ** 2)) * (y > 0) * f
        Y = Y - T["tip_drop"] * front**2 * f
        Z = r[2] * z
        return np.stack([X + c[0], Y + c[1], Z + c[2]], 1)

    def fitted(f):
        # shrink about the centre, flatter first: the tongue lies on the floor of the mouth
        return c + (make(1.0) - c) * np.array([0.6 + 0.4 * f, f, 0.6 + 0.4 * f])

    V = _fit(P, fitted, P["teeth"]["clearance"])
    V[:, 0] = np.where(np.abs(V[:, 0]) < 1e-12, 0.0, V[:, 0])
    return V, F


def _tooth_colors(P, V, base_key, neck_key, y_edge, y_neck):
    C = P["colors"]
    a = np.asarray(C[base_key], float)
    b = np.asarray(C[neck_key], float)
    t = np.clip((V[:, 1] - y_edge) / (y_neck - y_edge + 1e-9), 0.0, 1.0)[:, None]
    return a * (1 - t) + b * t


def mouth_parts(P) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """The mouth parts of the head: ``[(group, V (n,3) mm, F (m,3) local, colours (n,3) uint8)]``
    in the order of :data:`MOUTH_GROUPS`. Each part is a union of closed outward superellipsoids.
    """
    C = P["colors"]
    out = []
    for upper in (True, False):
        teeth, gums = _arch_row(P, upper)
        cols_t, cols_g = [], []
        for V, _ in teeth:
            edge, neck = (V[:, 1].min(), V[:, 1].max()) if upper else (V[:, 1].max(), V[:, 1].min())
            cols_t.append(_tooth_colors(P, V, "tooth", "tooth_neck", edge, neck))
        for V, _ in gums:
            cols_g.append(np.tile(np.asarray(C["gum"], float), (len(V), 1)))
        for name, parts, cols in (
            (("teeth_upper" if upper else "teeth_lower"), teeth, cols_t),
            (("gums_upper" if upper else "gums_lower"), gums, cols_g),
        ):
            Vs, Fs, n = [], [], 0
            for V, F in parts:
                Vs.append(V)
                Fs.append(F + n)
                n += len(V)
            out.append(
                (
                    name,
                    np.vstack(Vs),
                    np.vstack(Fs),
                    np.clip(np.vstack(cols), 0, 255).astype(np.uint8),
                )
            )
    V, F = _tongue(P)
    top = np.clip((V[:, 1] - V[:, 1].min()) / (np.ptp(V[:, 1]) + 1e-9), 0, 1)[:, None]
    col = np.asarray(C["tongue_under"], float) * (1 - top) + np.asarray(C["tongue"], float) * top
    out.append(("tongue", V, F, np.clip(col, 0, 255).astype(np.uint8)))
    order = {g: i for i, g in enumerate(MOUTH_GROUPS)}
    return sorted(out, key=lambda p: order[p[0]])
