"""Generator of the built-in default head: an SDF composition meshed with marching cubes.

Build-time code (the result is committed as ``resources/default_head.npz``); regenerate with::

    python -m nurbsface.headgen --out resources/          # 1 mm grid, ~1 min on one core
    python -m nurbsface.headgen --out /tmp/h --grid 3     # coarse, a few seconds
    python -m nurbsface.headgen --out resources/ --reuse-skin resources/default_head.npz
                                      # keep the skin, rebuild the rest (seconds)

Method (docs/HEAD.md): every form derives from the anatomical table :data:`PARAMS` (millimetres,
y up, face toward +z, subject's left = +x, eye line y = 0, eyeball centres at z = 0).

1. A signed distance field is sampled on a regular grid: cranium, one swept face body whose
   cross-section (half-width, front/back depth, superellipse exponent) is a smooth (PCHIP)
   function of y with a jaw-line underside, neck, brow ridge, cheekbones, nose (dorsum, tip
   lobules, alae, columella), lips (cupid's bow), philtrum, chin, ears (plate, helix rim, concha,
   lobule, tragus), eye sockets refilled by a lid shell, combined by polynomial smooth min/max
   (Quilez, "smooth minimum"; primitive distances after Quilez's ellipsoid / round-cone bounds).
2. The field is Gaussian-blurred (sigma ~1.2 mm) to remove the staircase, then the thin cuts are
   applied unblurred: the mouth slit into a mouth cavity and the eye cavities with the almond
   lid openings (an upper arc covering the top of the iris).
3. VTK flying edges extracts the zero level set, windowed-sinc smoothing (Taubin's non-shrinking
   low-pass filter) removes voxel noise; the left half (x >= 0) is cut off, reduced by quadric
   decimation (Garland & Heckbert 1997) with its midline held, long edges are split
   (:func:`split_long_edges`), non-Delaunay edges flipped (:func:`flip_to_delaunay`), and the half
   is mirrored: the skin is exactly left-right symmetric (``mirror`` index). The lip slit is then
   narrowed to the rest gap by moving lip vertices toward the mouth line (no vertex is shared by
   the lips).
4. The eyeballs are separate UV spheres with a corneal bulge, coloured sclera/iris/pupil; the
   teeth, gums and tongue are separate closed superellipsoid meshes fitted into the mouth
   cavity (:mod:`.mouth`).
5. Landmarks are picked by rules over the anatomical constants (never by index).

vtk is imported lazily inside the functions that use it.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..core.progress import ProgressFn, report

__all__ = [
    "PARAMS",
    "assemble",
    "build_skin",
    "derived_constants",
    "generate",
    "main",
    "reassemble",
    "save_head",
    "skin_of",
]

FORMAT = "nurbsface-head-params"
VERSION = 1

# --------------------------------------------------------------------------- anatomical table
#: The anatomical parameter table (mm). Every primitive, cut, colour zone and landmark rule below
#: is derived from these numbers.
PARAMS: dict = {
    "grid_mm": 1.0,
    "bounds": {"x": [-92.0, 92.0], "y": [-178.0, 132.0], "z": [-178.0, 52.0]},
    "blur_sigma_mm": 1.2,
    "target_skin_vertices": 44000,
    "max_edge_mm": 4.5,
    "smooth_iterations": 20,
    "smooth_passband": 0.08,
    "eye": {
        "x": 31.5,
        "y": 0.0,
        "z": 0.0,  # eyeball centre (left eye at +x)
        "radius": 12.0,
        "cornea_bulge": 0.9,
        "iris_radius": 6.0,
        "pupil_radius": 2.1,
        "cavity_radius": 12.75,  # cut, slightly larger than the eyeball
        "cut_round": 1.1,  # smooth-max radius of the lid cut (round margins)
        "lid_radius": [14.3, 14.6, 13.9],  # lid shell ellipsoid (x, y, z semi-axes)
        "socket_centre": [31.0, 0.5, 12.0],
        "socket_radii": [14.5, 11.5, 10.0],
        "fissure_half_width": 14.2,  # almond opening half-width (u)
        "upper_lid_height": 4.2,  # upper arc above the pupil: covers the iris top
        "lower_lid_height": 5.5,
        "canthal_tilt": 1.6,  # lateral canthus higher than medial (mm)
        "upper_peak_shift": -1.2,  # upper arc peak a little medial (mm)
        "crease_height": 4.2,
        "crease_r": 1.3,  # supratarsal fold above the upper arc
    },
    "cranium": {
        "centre": [0.0, 30.0, -68.0],
        "rx_front": 73.0,
        "rx_back": 78.5,
        "ry_top": 85.0,
        "ry_bottom": 88.0,
        "rz_front": 90.0,
        "rz_back": 98.0,
    },
    "face": {
        # y-nodes of the swept face body and, per node: half-width, section centre z,
        # front depth (front z = zc + front), back depth, superellipse exponent.
        "y": [48.0, 22.0, 8.0, -8.0, -28.0, -50.0, -74.0, -95.0, -112.0, -124.0, -136.0],
        "half_w": [70.0, 70.0, 69.5, 69.0, 68.0, 62.0, 55.5, 52.5, 44.0, 32.0, 19.0],
        "zc": [-60.0, -56.0, -54.0, -52.0, -50.0, -48.0, -46.0, -45.0, -42.0, -40.0, -38.0],
        "front": [68.0, 70.0, 73.0, 66.0, 64.0, 66.0, 64.0, 57.0, 56.0, 46.0, 36.0],
        "back": [60.0, 60.0, 60.0, 60.0, 60.0, 56.0, 50.0, 45.0, 42.0, 40.0, 38.0],
        "expo": [2.3, 2.6, 2.9, 3.0, 2.9, 2.6, 2.4, 2.4, 2.3, 2.1, 2.0],
        "top_y": 30.0,
        "top_round": 14.0,
        "blend": 16.0,
        "jaw_menton": [-125.0, 4.0],  # (y, z) of the lowest chin point
        "jaw_gonion": [-93.0, -52.0],  # (y, z) of the jaw angle
        "jaw_round": 7.0,
    },
    "neck": {
        "centre_top": [0.0, -62.0, -64.0],
        "centre_bottom": [0.0, -170.0, -54.0],
        "rx": 52.0,
        "rz": 51.0,
        "bottom_y": -168.0,
        "blend": 22.0,
        "top_above": 40.0,
    },
    "brow": {
        "centre": [27.0, 11.5, 6.0],
        "radii": [21.0, 7.0, 13.5],
        "blend": 8.0,
        "glabella": [0.0, 9.0, 10.0],
        "glabella_radii": [14.0, 9.0, 12.5],
    },
    "cheekbone": {"centre": [46.0, -16.0, -6.5], "radii": [18.0, 10.0, 16.0], "blend": 20.0},
    "cheek": {"centre": [32.0, -38.0, -2.0], "radii": [20.0, 18.0, 15.0], "blend": 20.0},
    "chin": {"centre": [0.0, -111.0, 2.0], "radii": [19.0, 11.0, 14.5], "blend": 10.0},
    "nose": {
        "nasion": [0.0, 1.0, 20.0],
        "dorsum_a": [0.0, -1.0, 13.0],
        "dorsum_ra": 5.0,
        "dorsum_b": [0.0, -36.0, 29.0],
        "dorsum_rb": 6.0,
        "side_a": [0.0, -6.0, 7.0],
        "side_ra": 8.5,
        "side_b": [0.0, -40.0, 14.5],
        "side_rb": 13.0,
        "tip": [0.0, -39.0, 28.0],
        "tip_radii": [5.4, 7.0, 8.0],
        "tip_lobe_x": 3.4,
        "ala": [12.8, -44.5, 17.5],
        "ala_radii": [5.0, 5.2, 9.5],
        "ala_blend": 4.0,
        "columella_a": [0.0, -44.0, 29.0],
        "columella_b": [0.0, -50.5, 20.3],
        "columella_r": 3.3,
        "nostril": [6.4, -48.3, 23.8],
        "nostril_radii": [3.3, 2.8, 6.6],
        "nostril_tilt_deg": 18.0,
        "alar_crease_a": [18.8, -40.0, 15.0],
        "alar_crease_b": [18.5, -48.5, 14.0],
        "alar_crease_r": 1.2,
        "blend": 6.0,
    },
    "mouth": {
        "y": -74.0,
        "corner_x": 25.0,
        "corner_rise": 0.6,
        "arch_radius": 42.0,  # dental-arch bend: z' = z + x^2 / (2 R)
        "slit_gap": 2.4,
        "slit_back_z": 4.0,  # cut gap (>= 2 voxels), slit reaches back to z'
        "cut_round": 0.7,  # smooth-max radius of the slit (round lip edges)
        "rest_gap": 0.6,  # gap after narrowing the slit on the mesh
        "cavity_centre": [0.0, -75.0, -2.0],
        "cavity_radii": [23.0, 11.0, 13.0],
        "upper_lip": [0.0, -70.0, 18.2],
        "upper_lip_radii": [26.5, 4.8, 7.0],
        "lower_lip": [0.0, -78.8, 16.0],
        "lower_lip_radii": [24.5, 5.6, 7.3],
        "lip_blend": 3.5,
        "upper_skin": [0.0, -61.0, 8.0],
        "upper_skin_radii": [24.0, 12.0, 12.5],
        "upper_vermilion": 7.0,  # vermilion height at the midline (upper lip)
        "lower_vermilion": 9.8,
        "bow_peak_x": 5.8,
        "bow_peak": 1.3,
        "bow_dip": 0.9,
        "philtrum_x": [3.4, 5.3],
        "philtrum_y": [-54.0, -66.0],
        "philtrum_z": [17.8, 20.6],
        "philtrum_r": 1.6,
        "mentolabial": [0.0, -93.0, 15.5],
        "mentolabial_radii": [14.0, 2.2, 3.0],
    },
    "ear": {
        "centre": [69.5, -20.0, -77.0],
        "face_yaw_deg": 22.0,  # ear plane turned to face a little forward
        "flare": 0.42,
        "flare_pivot": -9.0,  # behind the pivot the auricle stands off the head
        "tilt_deg": 16.0,  # long axis leaning back
        "plate_radii": [31.0, 17.5, 3.2],
        "rim_radii": [29.0, 15.5],
        "rim_r": 2.6,
        "rim_w": 1.6,
        "concha": [-4.5, -3.0, 2.8],
        "concha_radii": [11.0, 8.5, 6.5],
        "root": [-4.5, -3.0, -7.0],
        "root_radii": [14.0, 11.5, 7.0],
        "scapha_radii": [23.5, 11.0],
        "scapha_r": 2.4,
        "scapha_w": 4.3,
        "lobule": [-23.0, 0.5, 0.5],
        "lobule_radii": [9.0, 8.5, 3.8],
        "tragus": [-5.5, -11.5, 1.5],
        "tragus_radii": [4.2, 3.2, 3.2],
        "canal": [-4.0, -6.5, -2.0],
        "canal_r": 3.0,
        "blend": 4.0,
    },
    "jaw_pivot": [51.0, -24.0, -62.0],  # temporomandibular joint centre (left; mirror)
    # teeth, gums and tongue inside the mouth cavity (headgen/mouth.py): per tooth
    # [kind, width along the arch, height from the biting edge to the neck, depth, biting-edge y]
    "teeth": {
        "n_lat": 14,
        "n_lon": 16,
        "expo": 2.6,
        "gap": 0.25,
        "clearance": 0.8,
        "gum_n_lat": 8,
        "gum_n_lon": 14,
        "gum_expo": 2.4,
        "gum_height": 4.0,
        "gum_overlap": 0.6,
        "gum_thick": 0.8,
        "upper": {
            "labial_z": 8.0,
            "arch_radius": 16.0,
            "teeth": [
                ["incisor", 8.0, 10.5, 5.0, -77.4],
                ["incisor", 6.4, 9.5, 4.6, -76.8],
                ["canine", 7.0, 10.0, 6.0, -77.0],
                ["premolar", 6.4, 8.0, 7.0, -76.2],
            ],
        },
        "lower": {
            "labial_z": 3.8,
            "arch_radius": 14.0,
            "teeth": [
                ["incisor", 5.2, 7.5, 4.4, -75.7],
                ["incisor", 5.8, 7.5, 4.6, -75.8],
                ["canine", 6.6, 8.0, 5.6, -76.0],
                ["premolar", 6.6, 7.0, 6.6, -76.8],
            ],
        },
        "tongue": {
            "centre": [0.0, -80.5, -6.0],
            "radii": [11.0, 3.2, 6.0],
            "expo": 2.3,
            "tip_narrow": 0.35,
            "groove": 0.5,
            "tip_drop": 0.6,
            "n_lat": 16,
            "n_lon": 24,
        },
    },
    "colors": {
        "skin": [226, 178, 152],
        "lip": [196, 112, 108],
        "mouth": [120, 45, 50],
        "mouth_front": [176, 78, 84],
        "tooth": [236, 230, 214],
        "tooth_neck": [214, 200, 172],
        "gum": [200, 104, 112],
        "tongue": [196, 100, 106],
        "tongue_under": [160, 70, 80],
        "brow": [118, 84, 66],
        "conjunctiva": [205, 132, 126],
        "lash": [62, 44, 38],
        "nostril": [140, 82, 78],
        "sclera": [238, 236, 230],
        "iris": [92, 66, 44],
        "iris_ring": [50, 36, 26],
        "pupil": [14, 12, 12],
    },
}


# --------------------------------------------------------------------------- SDF helpers
def _smin(a, b, k):
    """Polynomial smooth minimum (Quilez) with blend radius ``k`` (mm); k <= 0: plain min."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def _smax(a, b, k):
    return -_smin(-a, -b, k)


def _ellipsoid(x, y, z, c, r):
    """Bound of the distance to an axis-aligned ellipsoid (Quilez): k0 (k0 - 1) / k1."""
    px, py, pz = (x - c[0]) / r[0], (y - c[1]) / r[1], (z - c[2]) / r[2]
    k0 = np.sqrt(px * px + py * py + pz * pz)
    k1 = np.sqrt((px / r[0]) ** 2 + (py / r[1]) ** 2 + (pz / r[2]) ** 2)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-6)


def _ellipse2(u, v, ru, rv):
    """Signed distance bound to an ellipse in 2-D (same formula as :func:`_ellipsoid`)."""
    pu, pv = u / ru, v / rv
    k0 = np.sqrt(pu * pu + pv * pv)
    k1 = np.sqrt((pu / ru) ** 2 + (pv / rv) ** 2)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-6)


def _round_cone(x, y, z, a, b, ra, rb):
    """Distance to a capsule from ``a`` to ``b`` whose radius goes linearly from ra to rb."""
    a = np.asarray(a, float)
    ba = np.asarray(b, float) - a
    L2 = float(ba @ ba)
    px, py, pz = x - a[0], y - a[1], z - a[2]
    t = np.clip((px * ba[0] + py * ba[1] + pz * ba[2]) / L2, 0.0, 1.0)
    dx, dy, dz = px - t * ba[0], py - t * ba[1], pz - t * ba[2]
    return np.sqrt(dx * dx + dy * dy + dz * dz) - (ra + (rb - ra) * t)


def _gauss(t, s):
    return np.exp(-((t / s) ** 2))


class _Grid:
    """Regular grid; the field is stored as ``(nz, ny, nx)`` (x fastest, VTK point order)."""

    def __init__(self, h: float, bounds: dict):
        self.h = float(h)
        self.axes = []
        for k in "xyz":
            lo, hi = bounds[k]
            n = int(np.floor((hi - lo) / h + 1e-9)) + 1
            ax = lo + h * np.arange(n)
            self.axes.append(ax.astype(np.float64))
        # symmetric in x about 0 when possible: shift so that the axis is centred
        ax = self.axes[0]
        self.axes[0] = ax - 0.5 * (ax[0] + ax[-1])
        self.shape = (len(self.axes[2]), len(self.axes[1]), len(self.axes[0]))

    @property
    def origin(self):
        return (self.axes[0][0], self.axes[1][0], self.axes[2][0])

    def box(self, lo=None, hi=None):
        """Slices of the field and open coordinate arrays (X (1,1,nx), Y (1,ny,1), Z (nz,1,1))."""
        sl = []
        co = []
        for i, ax in enumerate(self.axes):
            if lo is None:
                i0, i1 = 0, len(ax)
            else:
                i0 = int(np.searchsorted(ax, lo[i], "left"))
                i1 = int(np.searchsorted(ax, hi[i], "right"))
            sl.append(slice(i0, i1))
            co.append(ax[i0:i1])
        X = co[0].reshape(1, 1, -1)
        Y = co[1].reshape(1, -1, 1)
        Z = co[2].reshape(-1, 1, 1)
        return (sl[2], sl[1], sl[0]), X, Y, Z


def _apply(field, grid, fn, op, k, lo=None, hi=None, mirror=False):
    """field[box] = op(field[box], fn(X, Y, Z), k); ``mirror`` also applies fn at (-x, y, z)."""
    sides = [1.0, -1.0] if mirror else [1.0]
    for s in sides:
        if lo is not None and s < 0:
            blo = (-hi[0], lo[1], lo[2])
            bhi = (-lo[0], hi[1], hi[2])
        else:
            blo, bhi = lo, hi
        sl, X, Y, Z = grid.box(blo, bhi)
        if X.size == 0 or Y.size == 0 or Z.size == 0:
            continue
        b = fn(s * X, Y, Z)
        field[sl] = op(field[sl], np.broadcast_to(b, field[sl].shape), k).astype(np.float32)


def _union(a, b, k):
    return _smin(a, b, k)


def _subtract(a, b, k):
    return _smax(a, -b, k)


def _intersect(a, b, k):
    return _smax(a, b, k)


def _box_around(c, r, margin):
    c = np.asarray(c, float)
    r = np.asarray(r, float) + margin
    return tuple(c - r), tuple(c + r)


# --------------------------------------------------------------------------- the forms
def _cranium(P):
    c = P["cranium"]
    cx, cy, cz = c["centre"]

    def fn(x, y, z):
        rx = np.where(z > cz, c["rx_front"], c["rx_back"])
        # width grows smoothly toward the back (parietal eminences): no egg from above
        t = np.clip((cz + 20.0 - z) / 60.0, 0.0, 1.0)
        rx = c["rx_front"] + (c["rx_back"] - c["rx_front"]) * t * t * (3 - 2 * t)
        ry = np.where(y > cy, c["ry_top"], c["ry_bottom"])
        rz = np.where(z > cz, c["rz_front"], c["rz_back"])
        px, py, pz = x / rx, (y - cy) / ry, (z - cz) / rz
        # superellipse exponent 2.3 in the horizontal plane: a fuller, less egg-like vault
        n = 2.3
        q = np.maximum((np.abs(px) ** n + np.abs(pz) ** n) ** (1.0 / n), 1e-3)
        # and 2.5 vertically above the centre: a broad vault from the front, no egg top
        m = np.where(py > 0, 2.5, 2.0)
        ay = np.abs(py)
        k0 = np.maximum((q**m + ay**m) ** (1.0 / m), 1e-3)
        gx = (q ** (1 - n)) * np.abs(px) ** (n - 1) / rx
        gz = (q ** (1 - n)) * np.abs(pz) ** (n - 1) / rz
        gq = np.sqrt(gx * gx + gz * gz)
        dq = k0 ** (1 - m) * q ** (m - 1)
        dy = k0 ** (1 - m) * ay ** (m - 1) / ry
        g = np.sqrt((dq * gq) ** 2 + dy**2)
        return (k0 - 1.0) / np.maximum(g, 1e-6)

    return fn


def _face_body(P):
    from scipy.interpolate import PchipInterpolator

    f = P["face"]
    ys = np.asarray(f["y"])[::-1]
    prof = {
        k: PchipInterpolator(ys, np.asarray(f[k])[::-1], extrapolate=True)
        for k in ("half_w", "zc", "front", "back", "expo")
    }
    (my, mz), (gy, gz) = f["jaw_menton"], f["jaw_gonion"]
    slope = (gy - my) / (mz - gz)

    def fn(x, y, z):
        yy = np.clip(y, ys[0], ys[-1])
        a, zc, fr, bk, n = (prof[k](yy) for k in ("half_w", "zc", "front", "back", "expo"))
        X = np.abs(x) / a
        dz = z - zc
        depth = np.where(dz > 0, fr, bk)
        Z = np.abs(dz) / depth
        q = np.maximum((X**n + Z**n) ** (1.0 / n), 1e-3)
        gx = q ** (1 - n) * X ** (n - 1) / a
        gz_ = q ** (1 - n) * Z ** (n - 1) / depth
        d = (q - 1.0) / np.maximum(np.sqrt(gx * gx + gz_ * gz_), 1e-6)
        # underside: a plane rising from the menton to the jaw angle -> the jaw line
        yb = my + slope * (mz - z)
        d = _smax(d, yb - y, f["jaw_round"])
        d = _smax(d, y - f["top_y"], f["top_round"])
        return d

    return fn


def _neck(P):
    nk = P["neck"]
    (_, y0, z0), (_, y1, z1) = nk["centre_top"], nk["centre_bottom"]

    def fn(x, y, z):
        t = (y - y0) / (y1 - y0)
        zc = z0 + (z1 - z0) * t
        d = _ellipse2(x, z - zc, nk["rx"], nk["rz"])
        d = _smax(d, y - (y0 + nk["top_above"]), 10.0)
        return _smax(d, nk["bottom_y"] - y, 6.0)

    return fn


def _ear_frame(E):
    yaw, tilt = np.radians(E["face_yaw_deg"]), np.radians(E["tilt_deg"])
    n = np.array([np.cos(yaw), 0.0, np.sin(yaw)])
    u0 = np.array([0.0, np.cos(tilt), -np.sin(tilt)])
    u = u0 - (u0 @ n) * n
    u /= np.linalg.norm(u)
    v = np.cross(n, u)  # points backward (-z) for the left ear
    if v[2] > 0:
        v = -v
    return u, v, n


def _ear(P):
    E = P["ear"]
    c = np.asarray(E["centre"])
    u, v, n = _ear_frame(E)

    def fn(x, y, z):
        px, py, pz = x - c[0], y - c[1], z - c[2]
        a = px * u[0] + py * u[1] + pz * u[2]
        b = px * v[0] + py * v[1] + pz * v[2]
        w = px * n[0] + py * n[1] + pz * n[2]
        # flare: the back of the auricle stands off the head
        t = b - E["flare_pivot"]
        w = w - E["flare"] * 0.5 * (t + np.sqrt(t * t + 16.0))
        plate = _ellipsoid(a, b, w, (0, 0, 0), E["plate_radii"])
        ru, rv = E["rim_radii"]
        e2 = _ellipse2(a, b, ru, rv)
        rim = np.sqrt(e2 * e2 + (w - E["rim_w"]) ** 2) - E["rim_r"]
        # no helix rim along the front-lower attachment
        ang = np.arctan2(b, a)  # 0 = up, +pi/2 = back, -pi/2 = front
        front_low = np.clip((-ang - 0.5) / 0.6, 0.0, 1.0) * np.clip(
            (np.pi + 0.9 - (-ang)) / 0.6, 0, 1
        )
        rim = rim + 8.0 * front_low
        d = _smin(plate, rim, 1.5)
        d = _smin(d, _ellipsoid(a, b, w, E["lobule"], E["lobule_radii"]), 2.5)
        su, sv = E["scapha_radii"]
        e3 = _ellipse2(a, b, su, sv)
        scapha = np.sqrt(e3 * e3 + (w - E["scapha_w"]) ** 2) - E["scapha_r"]
        scapha = scapha + 8.0 * front_low
        d = _smax(d, -scapha, 1.0)
        d = _smin(d, _ellipsoid(a, b, w, E["root"], E["root_radii"]), 3.0)
        d = _smax(d, -_ellipsoid(a, b, w, E["concha"], E["concha_radii"]), 1.5)
        d = _smin(d, _ellipsoid(a, b, w, E["tragus"], E["tragus_radii"]), 1.5)
        return d

    return fn, c, max(E["plate_radii"]) + 8.0


def _nostril_field(N, x, y, z, tilt):
    """Distance bound to the left nostril: an ellipsoid tilted up toward the tip, converging."""
    cn, sn = np.cos(tilt), np.sin(tilt)
    c = N["nostril"]
    px, py, pz = x - c[0], y - c[1], z - c[2]
    qy = cn * py - sn * pz
    qz = sn * py + cn * pz
    qx = np.cos(0.35) * px - np.sin(0.35) * qz
    qz2 = np.sin(0.35) * px + np.cos(0.35) * qz
    return _ellipsoid(qx, qy, qz2, (0, 0, 0), N["nostril_radii"])


def _mouth_bend(P, x, z):
    return z + x * x / (2.0 * P["mouth"]["arch_radius"])


def _mouth_line(P, x):
    M = P["mouth"]
    s = np.clip(np.abs(x) / M["corner_x"], 0.0, 1.5)
    return M["y"] + M["corner_rise"] * s * s


def _lips(P):
    M = P["mouth"]

    def fn(x, y, z):
        zb = _mouth_bend(P, x, z)
        ax = np.abs(x)
        c, r = M["upper_lip"], M["upper_lip_radii"]
        # cupid's bow: the top of the upper lip rises at the bow peaks and dips at the midline
        bow = M["bow_peak"] * _gauss(ax - M["bow_peak_x"], 3.2) - M["bow_dip"] * _gauss(x, 2.2)
        ry_top = r[1] + bow
        yc = c[1] + 0.5 * bow
        dy = y - yc
        ry = np.where(dy > 0, ry_top, r[1])
        pu = np.sqrt((x / r[0]) ** 2 + (dy / ry) ** 2 + ((zb - c[2]) / r[2]) ** 2)
        k1 = np.sqrt((x / r[0] ** 2) ** 2 + (dy / ry**2) ** 2 + ((zb - c[2]) / r[2] ** 2) ** 2)
        up = pu * (pu - 1.0) / np.maximum(k1, 1e-6)
        c2, r2 = M["lower_lip"], M["lower_lip_radii"]
        lo = _ellipsoid(x, y, zb, c2, r2)
        return np.minimum(up, lo)

    return fn


def _philtrum(P):
    M = P["mouth"]
    (xa, xb), (ya, yb), (za, zb) = M["philtrum_x"], M["philtrum_y"], M["philtrum_z"]

    def fn(x, y, z):
        return _round_cone(
            x, y, z, (xa, ya, za), (xb, yb, zb), M["philtrum_r"], M["philtrum_r"] * 1.1
        )

    return fn


def build_field(P: dict, h: float, progress: ProgressFn | None = None):
    """Sample the head's SDF on a grid of spacing ``h`` mm.

    Returns (field (nz, ny, nx) float32, negative inside; grid). Steps follow the module doc.
    """
    from scipy.ndimage import gaussian_filter

    grid = _Grid(h, P["bounds"])
    d = np.full(grid.shape, 100.0, dtype=np.float32)
    steps = 12
    report(progress, 0, steps, "cranium")
    _apply(d, grid, _cranium(P), _union, 0)
    report(progress, 1, steps, "face")
    f = P["face"]
    _apply(d, grid, _face_body(P), _union, f["blend"], lo=(-95, -150, -140), hi=(95, 60, 55))
    report(progress, 2, steps, "neck")
    _apply(d, grid, _neck(P), _union, P["neck"]["blend"], lo=(-95, -180, -150), hi=(95, -20, 40))
    report(progress, 3, steps, "brows")
    B = P["brow"]
    _apply(
        d,
        grid,
        lambda x, y, z: _ellipsoid(x, y, z, B["centre"], B["radii"]),
        _union,
        B["blend"],
        *_box_around(B["centre"], B["radii"], 14),
        mirror=True,
    )
    _apply(
        d,
        grid,
        lambda x, y, z: _ellipsoid(x, y, z, B["glabella"], B["glabella_radii"]),
        _union,
        B["blend"],
        *_box_around(B["glabella"], B["glabella_radii"], 14),
    )
    for key in ("cheekbone", "cheek"):
        C = P[key]
        _apply(
            d,
            grid,
            lambda x, y, z, C=C: _ellipsoid(x, y, z, C["centre"], C["radii"]),
            _union,
            C["blend"],
            *_box_around(C["centre"], C["radii"], 20),
            mirror=True,
        )
    C = P["chin"]
    _apply(
        d,
        grid,
        lambda x, y, z: _ellipsoid(x, y, z, C["centre"], C["radii"]),
        _union,
        C["blend"],
        *_box_around(C["centre"], C["radii"], 16),
    )
    report(progress, 4, steps, "eye sockets")
    Ey = P["eye"]
    ec = (Ey["x"], Ey["y"], Ey["z"])
    _apply(
        d,
        grid,
        lambda x, y, z: _ellipsoid(x, y, z, Ey["socket_centre"], Ey["socket_radii"]),
        _subtract,
        5.0,
        *_box_around(Ey["socket_centre"], Ey["socket_radii"], 10),
        mirror=True,
    )
    _apply(
        d,
        grid,
        lambda x, y, z: _ellipsoid(x, y, z, ec, Ey["lid_radius"]),
        _union,
        5.0,
        *_box_around(ec, Ey["lid_radius"], 10),
        mirror=True,
    )

    def crease(x, y, z):
        u, v = x - ec[0], y - ec[1]
        w = Ey["fissure_half_width"]
        s_ = np.clip(u / (0.95 * w), -1.0, 1.0)
        vcr = (
            0.5 * Ey["canthal_tilt"] * s_
            + (Ey["upper_lid_height"] + Ey["crease_height"]) * (1.0 - s_ * s_) ** 0.5
        )
        rr = np.sqrt(u * u + v * v + (z - ec[2]) ** 2)
        g = np.sqrt((v - vcr) ** 2 + (rr - max(Ey["lid_radius"])) ** 2) - Ey["crease_r"]
        return g + 6.0 * np.clip(np.abs(u) / w - 0.85, 0.0, 1.0) + 6.0 * (z < ec[2])

    _apply(d, grid, crease, _subtract, 1.5, (ec[0] - 16, 0, 0), (ec[0] + 16, 16, 20), mirror=True)
    report(progress, 5, steps, "nose")
    N = P["nose"]
    nlo, nhi = (-40, -62, -10), (40, 14, 50)

    def nose(x, y, z):
        dd = _round_cone(x, y, z, N["dorsum_a"], N["dorsum_b"], N["dorsum_ra"], N["dorsum_rb"])
        side = _round_cone(x, y, z, N["side_a"], N["side_b"], N["side_ra"], N["side_rb"])
        dd = _smin(dd, side, 4.0)
        t = N["tip"]
        lobe = np.minimum(
            _ellipsoid(x, y, z, (N["tip_lobe_x"], t[1], t[2]), N["tip_radii"]),
            _ellipsoid(x, y, z, (-N["tip_lobe_x"], t[1], t[2]), N["tip_radii"]),
        )
        dd = _smin(dd, lobe, 3.0)
        dd = _smin(
            dd,
            _round_cone(
                x, y, z, N["columella_a"], N["columella_b"], N["columella_r"], N["columella_r"]
            ),
            2.5,
        )
        ala = np.minimum(
            _ellipsoid(x, y, z, N["ala"], N["ala_radii"]),
            _ellipsoid(-x, y, z, N["ala"], N["ala_radii"]),
        )
        return _smin(dd, ala, N["ala_blend"] + 2.0)

    _apply(d, grid, nose, _union, N["blend"], nlo, nhi)
    # alar crease: a groove where the ala meets the cheek
    _apply(
        d,
        grid,
        lambda x, y, z: _round_cone(
            x, y, z, N["alar_crease_a"], N["alar_crease_b"], N["alar_crease_r"], N["alar_crease_r"]
        ),
        _subtract,
        1.5,
        (8, -56, 4),
        (28, -32, 28),
        mirror=True,
    )
    # nostrils: tilted ellipsoids opening downward
    tilt = np.radians(N["nostril_tilt_deg"])

    def nostril(x, y, z):
        return _nostril_field(N, x, y, z, tilt)

    _apply(d, grid, nostril, _subtract, 1.0, (0.5, -56, 14), (16, -40, 34), mirror=True)
    report(progress, 6, steps, "lips")
    M = P["mouth"]
    _apply(d, grid, _lips(P), _union, M["lip_blend"], (-40, -92, -5), (40, -58, 40))
    _apply(
        d,
        grid,
        lambda x, y, z: _ellipsoid(x, y, z, M["upper_skin"], M["upper_skin_radii"]),
        _union,
        8.0,
        *_box_around(M["upper_skin"], M["upper_skin_radii"], 10),
    )
    _apply(d, grid, _philtrum(P), _union, 3.0, (-1, -60, 10), (14, -44, 32), mirror=True)
    _apply(
        d,
        grid,
        lambda x, y, z: _ellipsoid(x, y, z, M["mentolabial"], M["mentolabial_radii"]),
        _subtract,
        4.0,
        (-22, -102, 4),
        (22, -84, 28),
    )
    report(progress, 7, steps, "ears")
    ear, ec_, er = _ear(P)
    _apply(d, grid, ear, _union, P["ear"]["blend"], tuple(ec_ - er), tuple(ec_ + er), mirror=True)
    E = P["ear"]
    u, v, n = _ear_frame(E)
    canal_c = ec_ + E["canal"][0] * u + E["canal"][1] * v + E["canal"][2] * n
    _apply(
        d,
        grid,
        lambda x, y, z: _round_cone(
            x, y, z, canal_c + 3.0 * n, canal_c - 6.0 * n, E["canal_r"], E["canal_r"] * 0.6
        ),
        _subtract,
        1.0,
        tuple(canal_c - 12),
        tuple(canal_c + 12),
        mirror=True,
    )
    if not np.all(np.isfinite(d)):
        raise RuntimeError("head field has non-finite samples (a primitive is singular)")
    report(progress, 8, steps, "blur")
    sigma = P["blur_sigma_mm"] / h
    if sigma > 0.3:
        d = gaussian_filter(d, sigma, mode="nearest").astype(np.float32)
    report(progress, 9, steps, "cuts")
    _cuts(P, d, grid)
    report(progress, 10, steps, "field done")
    return d, grid


def _almond(P, u, v):
    """Signed 2-D bound of the lid opening in eye coordinates (u lateral, v up; mm)."""
    Ey = P["eye"]
    w = Ey["fissure_half_width"]
    s = np.clip(u / w, -1.0, 1.0)
    vc = 0.5 * Ey["canthal_tilt"] * s
    su = np.clip(
        (u - Ey["upper_peak_shift"])
        / (w - np.sign(u - Ey["upper_peak_shift"]) * Ey["upper_peak_shift"]),
        -1,
        1,
    )
    upper = vc + Ey["upper_lid_height"] * (1.0 - su * su) ** 0.75
    lower = vc - Ey["lower_lid_height"] * (1.0 - s * s) ** 0.85
    return np.maximum(np.maximum(v - upper, lower - v), np.abs(u) - w)


def _cuts(P, d, grid):
    """Sharp (unblurred) cuts: eye cavities with the almond openings, the mouth slit and cavity."""
    Ey = P["eye"]
    ex, ey, ez = Ey["x"], Ey["y"], Ey["z"]
    rl = max(Ey["lid_radius"]) + 4.0

    def eye_cut(x, y, z):
        r = np.sqrt((x - ex) ** 2 + (y - ey) ** 2 + (z - ez) ** 2)
        cav = r - Ey["cavity_radius"]
        op = _almond(P, x - ex, y - ey)
        op = np.maximum(op, ez - 1.0 - z)
        op = np.maximum(op, r - rl)
        return np.minimum(cav, op)

    _apply(
        d,
        grid,
        eye_cut,
        _subtract,
        Ey["cut_round"],
        (ex - rl, ey - rl, ez - rl),
        (ex + rl, ey + rl, ez + rl),
        mirror=True,
    )

    M = P["mouth"]
    W = M["corner_x"]

    def mouth_cut(x, y, z):
        zb = _mouth_bend(P, x, z)
        ym = _mouth_line(P, x)
        s = np.clip(np.abs(x) / W, 0.0, 1.0)
        half = 0.5 * M["slit_gap"] * np.sqrt(np.clip(1.0 - s**6, 0.0, 1.0))
        slit = np.maximum(np.abs(y - ym) - half, np.abs(x) - W)
        slit = np.maximum(slit, M["slit_back_z"] - zb)
        cav = _ellipsoid(x, y, zb, M["cavity_centre"], M["cavity_radii"])
        return np.minimum(slit, cav)

    _apply(d, grid, mouth_cut, _subtract, M["cut_round"], (-34, -90, -20), (34, -60, 50))


# --------------------------------------------------------------------------- meshing
def _vtk_polydata_arrays(pd):
    from vtk.util.numpy_support import vtk_to_numpy

    V = vtk_to_numpy(pd.GetPoints().GetData()).astype(np.float64)
    polys = vtk_to_numpy(pd.GetPolys().GetConnectivityArray()).astype(np.int64)
    offs = vtk_to_numpy(pd.GetPolys().GetOffsetsArray()).astype(np.int64)
    if len(offs) > 1 and not np.all(np.diff(offs) == 3):
        raise RuntimeError("non-triangle output from VTK")
    return V, polys.reshape(-1, 3)


def _to_vtk(V, F):
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    pts = vtk.vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(V, dtype=np.float64), deep=True))
    cells = vtk.vtkCellArray()
    offs = np.arange(0, 3 * len(F) + 1, 3, dtype=np.int64)
    cells.SetData(
        numpy_to_vtkIdTypeArray(offs, deep=True),
        numpy_to_vtkIdTypeArray(np.ascontiguousarray(F.reshape(-1), dtype=np.int64), deep=True),
    )
    pd = vtk.vtkPolyData()
    pd.SetPoints(pts)
    pd.SetPolys(cells)
    return pd


def mesh_field(d, grid, P, progress: ProgressFn | None = None):
    """Zero level set of the field -> finished skin mesh (V (n,3) float64, F (m,3) int64).

    Flying edges, largest connected component, windowed-sinc smoothing, quadric decimation.
    """
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk

    img = vtk.vtkImageData()
    nz, ny, nx = d.shape
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(grid.h, grid.h, grid.h)
    img.SetOrigin(*grid.origin)
    img.GetPointData().SetScalars(numpy_to_vtk(np.ascontiguousarray(d).reshape(-1), deep=True))
    fe = vtk.vtkFlyingEdges3D()
    fe.SetInputData(img)
    fe.SetValue(0, 0.0)
    fe.ComputeNormalsOff()
    fe.ComputeGradientsOff()
    fe.ComputeScalarsOff()
    fe.Update()
    conn = vtk.vtkPolyDataConnectivityFilter()
    conn.SetInputConnection(fe.GetOutputPort())
    conn.SetExtractionModeToLargestRegion()
    clean = vtk.vtkCleanPolyData()
    clean.SetInputConnection(conn.GetOutputPort())
    clean.Update()
    report(progress, 1, 4, "smoothing")
    sm = vtk.vtkWindowedSincPolyDataFilter()
    sm.SetInputConnection(clean.GetOutputPort())
    sm.SetNumberOfIterations(int(P["smooth_iterations"]))
    sm.SetPassBand(float(P["smooth_passband"]))
    sm.BoundarySmoothingOff()
    sm.FeatureEdgeSmoothingOff()
    sm.NonManifoldSmoothingOn()
    sm.NormalizeCoordinatesOn()
    sm.Update()
    pd = sm.GetOutput()
    # keep the left half (x >= 0), decimate it with its midline boundary held, mirror it
    plane = vtk.vtkPlane()
    plane.SetOrigin(0.0, 0.0, 0.0)
    plane.SetNormal(1.0, 0.0, 0.0)
    clip = vtk.vtkClipPolyData()
    clip.SetInputData(pd)
    clip.SetClipFunction(plane)
    clip.SetValue(0.0)
    tri = vtk.vtkTriangleFilter()
    tri.SetInputConnection(clip.GetOutputPort())
    cl2 = vtk.vtkCleanPolyData()
    cl2.SetInputConnection(tri.GetOutputPort())
    cl2.PointMergingOn()
    cl2.SetTolerance(1e-5)
    cl2.Update()
    half = cl2.GetOutput()
    n0 = half.GetNumberOfPoints()
    target = int(P["target_skin_vertices"]) // 2
    if n0 > target * 1.05:
        report(progress, 2, 4, "decimation")
        dec = vtk.vtkQuadricDecimation()
        dec.SetInputData(half)
        dec.SetTargetReduction(1.0 - target / n0)
        dec.VolumePreservationOn()
        dec.SetBoundaryWeightFactor(1000.0)
        dec.Update()
        half = dec.GetOutput()
    max_edge = float(P["max_edge_mm"]) * max(1.0, grid.h)
    if max_edge > 0:
        # quadric decimation leaves long triangles on flat parts (forehead, cranium); split them
        # so that muscle falloff and bending have vertices everywhere
        V, F = split_long_edges(*_vtk_polydata_arrays(half), max_edge)
    else:
        V, F = _vtk_polydata_arrays(half)
    F = flip_to_delaunay(V, F)
    V, F = _mirror_merge(V, F)
    pd = _to_vtk(V, F)
    sm2 = vtk.vtkWindowedSincPolyDataFilter()
    sm2.SetInputData(pd)
    sm2.SetNumberOfIterations(10)
    sm2.SetPassBand(0.1)
    sm2.NonManifoldSmoothingOn()
    sm2.NormalizeCoordinatesOn()
    sm2.Update()
    V2, F2 = _vtk_polydata_arrays(sm2.GetOutput())
    if len(V2) != len(V) or not np.array_equal(F2, F):
        raise RuntimeError("smoothing changed the mesh connectivity")
    V = _symmetrize(V2)
    # outward orientation: positive signed volume
    if signed_volume(V, F) < 0:
        F = F[:, ::-1].copy()
    report(progress, 3, 4, "mesh done")
    return V, F


def split_long_edges(V, F, max_len: float, max_rounds: int = 8):
    """Split every edge longer than ``max_len`` (mm) at its midpoint, conformingly.

    Each triangle with 1, 2 or 3 split edges is replaced by 2, 3 or 4 triangles (the quad of
    the 2-split case is cut along its shorter diagonal); orientation is kept; rounds repeat
    until no edge is too long. V (n,3) float, F (m,3) int -> (V', F').
    """
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64)
    for _ in range(max_rounds):
        E = np.sort(np.stack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], 1).reshape(-1, 2), 1)
        uniq, inv = np.unique(E, axis=0, return_inverse=True)
        long_ = np.linalg.norm(V[uniq[:, 0]] - V[uniq[:, 1]], axis=1) > max_len
        if not long_.any():
            break
        mid = np.full(len(uniq), -1, np.int64)
        mid[long_] = len(V) + np.arange(int(long_.sum()))
        V = np.vstack([V, 0.5 * (V[uniq[long_, 0]] + V[uniq[long_, 1]])])
        M = mid[inv.reshape(-1)].reshape(-1, 3)  # M[f, k]: midpoint of edge (v_k, v_k+1)
        cnt = (M >= 0).sum(1)
        out = [F[cnt == 0]]
        r3 = np.arange(3)
        # one split edge: rotate it to k = 0
        rows = np.nonzero(cnt == 1)[0]
        if len(rows):
            k = np.argmax(M[rows] >= 0, axis=1)
            idx = (k[:, None] + r3) % 3
            a, b, c = (F[rows[:, None], idx][:, i] for i in range(3))
            m = M[rows[:, None], idx][:, 0]
            out += [np.stack([a, m, c], 1), np.stack([m, b, c], 1)]
        # two split edges: rotate the unsplit one to k = 2
        rows = np.nonzero(cnt == 2)[0]
        if len(rows):
            j = np.argmin(M[rows] >= 0, axis=1)
            idx = ((j + 1)[:, None] + r3) % 3
            a, b, c = (F[rows[:, None], idx][:, i] for i in range(3))
            Mr = M[rows[:, None], idx]
            m0, m1 = Mr[:, 0], Mr[:, 1]
            out.append(np.stack([m0, b, m1], 1))
            d_am1 = np.linalg.norm(V[a] - V[m1], axis=1)
            d_m0c = np.linalg.norm(V[m0] - V[c], axis=1)
            use = d_am1 <= d_m0c
            out += [
                np.stack([a, m0, m1], 1)[use],
                np.stack([a, m1, c], 1)[use],
                np.stack([a, m0, c], 1)[~use],
                np.stack([m0, m1, c], 1)[~use],
            ]
        rows = np.nonzero(cnt == 3)[0]
        if len(rows):
            a, b, c = F[rows, 0], F[rows, 1], F[rows, 2]
            m0, m1, m2 = M[rows, 0], M[rows, 1], M[rows, 2]
            out += [
                np.stack([a, m0, m2], 1),
                np.stack([m0, b, m1], 1),
                np.stack([m2, m1, c], 1),
                np.stack([m0, m1, m2], 1),
            ]
        F = np.vstack(out)
    return V, F


def _corner_angle(p, q, r):
    """Angle (rad) at p of triangles (p, q, r); arrays (k, 3)."""
    u, v = q - p, r - p
    c = np.einsum("ij,ij->i", u, v) / np.maximum(
        np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-30
    )
    return np.arccos(np.clip(c, -1.0, 1.0))


def flip_to_delaunay(V, F, rounds: int = 6, max_dihedral_deg: float = 12.0):
    """Flip interior edges that are not locally Delaunay (opposite angles sum > pi).

    Only nearly flat edge pairs are flipped (dihedral < ``max_dihedral_deg``) so that ridges such
    as lid margins and lip edges keep their edges; an edge is never created twice; a face takes
    part in at most one flip per round. Boundary edges are never touched. Returns the new F.
    """
    F = np.asarray(F, np.int64).copy()
    n = len(V)
    cos_lim = np.cos(np.radians(max_dihedral_deg))
    for _ in range(rounds):
        m = len(F)
        he = np.stack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], 1).reshape(-1, 2)
        opp = F[:, [2, 0, 1]].reshape(-1)
        key = np.sort(he, 1)
        code = key[:, 0] * n + key[:, 1]
        order = np.argsort(code, kind="stable")
        cs = code[order]
        same = cs[1:] == cs[:-1]
        i1, i2 = order[:-1][same], order[1:][same]
        a, b, c, d = he[i1, 0], he[i1, 1], opp[i1], opp[i2]
        excess = _corner_angle(V[c], V[a], V[b]) + _corner_angle(V[d], V[a], V[b]) - np.pi
        n1 = np.cross(V[b] - V[a], V[c] - V[a])
        n2 = np.cross(V[a] - V[b], V[d] - V[b])
        l1, l2 = np.linalg.norm(n1, axis=1), np.linalg.norm(n2, axis=1)
        flat = np.einsum("ij,ij->i", n1, n2) > cos_lim * l1 * l2
        # the flipped pair (a, d, c), (d, b, c) must face the same way as before
        nn = n1 / np.maximum(l1, 1e-30)[:, None] + n2 / np.maximum(l2, 1e-30)[:, None]
        t1 = np.cross(V[d] - V[a], V[c] - V[a])
        t2 = np.cross(V[b] - V[d], V[c] - V[d])
        ok = (np.einsum("ij,ij->i", t1, nn) > 1e-9) & (np.einsum("ij,ij->i", t2, nn) > 1e-9)
        cand = np.nonzero((excess > 1e-6) & flat & ok & (c != d))[0]
        if len(cand) == 0:
            break
        newcode = np.minimum(c, d)[cand] * n + np.maximum(c, d)[cand]
        cand = cand[~np.isin(newcode, cs)]
        newcode = np.minimum(c, d)[cand] * n + np.maximum(c, d)[cand]
        _, first = np.unique(newcode, return_index=True)
        cand = cand[np.sort(first)]
        cand = cand[np.argsort(-excess[cand], kind="stable")]
        f1, f2 = i1[cand] // 3, i2[cand] // 3
        best = np.full(m, len(cand), np.int64)
        rank = np.arange(len(cand))
        np.minimum.at(best, f1, rank)
        np.minimum.at(best, f2, rank)
        take = (best[f1] == rank) & (best[f2] == rank)
        cand, f1, f2 = cand[take], f1[take], f2[take]
        if len(cand) == 0:
            break
        F[f1] = np.stack([a[cand], d[cand], c[cand]], 1)
        F[f2] = np.stack([d[cand], b[cand], c[cand]], 1)
    return F


def _mirror_merge(V, F):
    """Left half (x >= 0, open along x = 0) -> closed mirror-symmetric mesh.

    The half's boundary vertices are put on x = 0 and shared by both halves. Vertex order: the
    left half's vertices (midline included), then the mirror images of the off-midline ones.
    Returns (V, F).
    """

    def boundary(F):
        e = np.sort(np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, cnt = np.unique(e, axis=0, return_counts=True)
        return np.unique(uniq[cnt == 1].reshape(-1))

    # a triangle with all corners on the midline would be its own mirror image: drop it
    for _ in range(5):
        bnd = boundary(F)
        onb = np.zeros(len(V), bool)
        onb[bnd] = True
        own = onb[F].all(axis=1)
        if not own.any():
            break
        F = F[~own]
    used = np.zeros(len(V), bool)
    used[F.reshape(-1)] = True
    remap = np.cumsum(used) - 1
    V, F = V[used], remap[F]
    bnd = boundary(F)
    if len(bnd) and np.abs(V[bnd, 0]).max() > 0.05:
        raise RuntimeError("the half mesh has a boundary off the midline")
    V = V.copy()
    V[bnd, 0] = 0.0
    bad = V[:, 0] < 0.0
    V[bad, 0] = 0.0  # only round-off can leave a vertex behind the midline
    n = len(V)
    is_b = np.zeros(n, bool)
    is_b[bnd] = True
    other = np.nonzero(~is_b)[0]
    new_idx = np.empty(n, np.int64)
    new_idx[bnd] = bnd
    new_idx[other] = n + np.arange(len(other))
    Vr = V[other] * np.array([-1.0, 1.0, 1.0])
    Fr = new_idx[F][:, ::-1]
    return np.vstack([V, Vr]), np.vstack([F, Fr])


def mirror_index(V) -> np.ndarray:
    """(n,) index of each vertex's mirror image (x -> -x) in a mesh made by :func:`_mirror_merge`."""
    from scipy.spatial import cKDTree

    tree = cKDTree(V)
    d, j = tree.query(V * np.array([-1.0, 1.0, 1.0]))
    if d.max() > 1e-3:
        raise RuntimeError(f"mesh is not mirror-symmetric (worst {d.max():.3g} mm)")
    return j.astype(np.int64)


def _symmetrize(V):
    """Average each vertex with its mirror's reflection (removes round-off asymmetry)."""
    j = mirror_index(V)
    W = 0.5 * (V + V[j] * np.array([-1.0, 1.0, 1.0]))
    W[j == np.arange(len(V)), 0] = 0.0
    return W


def signed_volume(V, F) -> float:
    """Signed volume (mm^3) of a closed triangle mesh; positive for outward normals."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _close_slit(P, V, F):
    """Narrow the cut gap of the lips to the rest gap by moving lip vertices toward the mouth line.

    The displacement is monotone in y (it never folds) and fades out 4.5 mm from the slit and
    toward the mouth corners; only the front part of the lips (z' > slit_back_z) moves.
    """
    M = P["mouth"]
    x, y, z = V[:, 0], V[:, 1], V[:, 2]
    zb = _mouth_bend(P, x, z)
    ym = _mouth_line(P, x)
    s = np.clip(np.abs(x) / M["corner_x"], 0.0, 1.0)
    half = 0.5 * M["slit_gap"] * np.sqrt(np.clip(1.0 - s**6, 0.0, 1.0))
    shift = np.maximum(half - 0.5 * M["rest_gap"], 0.0)
    t = np.abs(y - ym)
    fall = np.clip((4.5 - t) / (4.5 - 1.6), 0.0, 1.0)
    fall = fall * fall * (3 - 2 * fall)
    zf = np.clip((zb - M["slit_back_z"]) / 3.0, 0.0, 1.0)
    dy = -np.sign(y - ym) * shift * fall * zf
    dy = np.where(t < 1e-9, 0.0, dy)
    V = V.copy()
    V[:, 1] += dy
    return V


# --------------------------------------------------------------------------- eyes
def eyeball_mesh(P, side: float, n_theta: int = 36, n_phi: int = 48):
    """UV sphere eyeball with the pole toward +z, corneal bulge and colours.

    Returns (V (n,3) mm, F (m,3), colours (n,3) uint8). ``side`` = +1 left eye, -1 right.
    """
    Ey = P["eye"]
    C = P["colors"]
    r0 = Ey["radius"]
    th = np.linspace(0, np.pi, n_theta + 1)[1:-1]
    # denser rings on the front so that iris/pupil edges are crisp
    th = np.pi * (th / np.pi) ** 1.35
    ph = np.linspace(0, 2 * np.pi, n_phi, endpoint=False)
    T, Ph = np.meshgrid(th, ph, indexing="ij")
    arc = r0 * T  # arc length from the front pole
    ri = Ey["iris_radius"] * 1.05
    bulge = Ey["cornea_bulge"] * np.clip(1.0 - (arc / ri) ** 2, 0.0, 1.0)
    R = r0 + bulge
    pts = np.stack([R * np.sin(T) * np.cos(Ph), R * np.sin(T) * np.sin(Ph), R * np.cos(T)], -1)
    pts = pts.reshape(-1, 3)
    V = np.vstack([[0, 0, r0 + Ey["cornea_bulge"]], pts, [0, 0, -r0]])
    nt, nph = len(th), n_phi
    idx = 1 + np.arange(nt * nph).reshape(nt, nph)
    nxt = np.roll(idx, -1, axis=1)
    faces = [np.stack([np.zeros(nph, int), idx[0], nxt[0]], 1)]
    a, b, c, e = idx[:-1], nxt[:-1], idx[1:], nxt[1:]
    faces.append(np.stack([a, c, b], -1).reshape(-1, 3))
    faces.append(np.stack([b, c, e], -1).reshape(-1, 3))
    last = len(V) - 1
    faces.append(np.stack([np.full(nph, last), nxt[-1], idx[-1]], 1))
    F = np.vstack(faces)
    # orientation check: outward
    if signed_volume(V, F) < 0:
        F = F[:, ::-1].copy()
    arcs = np.concatenate([[0.0], arc.reshape(-1), [np.pi * r0]])
    col = np.empty((len(V), 3), float)
    sclera, iris, ring, pupil = (
        np.asarray(C[k], float) for k in ("sclera", "iris", "iris_ring", "pupil")
    )
    rp, rI = Ey["pupil_radius"], Ey["iris_radius"]
    tI = np.clip((arcs - rp) / (rI - rp), 0, 1)[:, None]
    irisc = iris * (1 - 0.35 * tI) + ring * 0.35 * tI
    irisc = np.where(tI > 0.85, ring, irisc)
    col[:] = sclera
    col[arcs < rI] = irisc[arcs < rI]
    col[arcs < rp] = pupil
    # a faint reddish tint of the sclera toward the back
    back = np.clip((arcs - 1.6 * rI) / (0.8 * rI), 0, 1)[:, None]
    col = col * (1 - 0.12 * back) + np.array([220, 170, 160]) * 0.12 * back
    V = V + np.array([side * Ey["x"], Ey["y"], Ey["z"]])
    return V, F, np.clip(col, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- colours, landmarks
def skin_colors(P, V):
    """Skin tone, vermilion of the lips with its border and cupid's bow, inner mouth, brows."""
    C = P["colors"]
    M = P["mouth"]
    x, y, z = V[:, 0], V[:, 1], V[:, 2]
    ax = np.abs(x)
    zb = _mouth_bend(P, x, z)
    ym = _mouth_line(P, x)
    s = np.clip(ax / (M["corner_x"] + 0.5), 0.0, 1.0)
    bow = M["bow_peak"] * _gauss(ax - M["bow_peak_x"], 3.2) - M["bow_dip"] * _gauss(x, 2.2)
    hu = (M["upper_vermilion"] + bow) * (1 - s * s) ** 0.65
    hl = M["lower_vermilion"] * (1 - s * s) ** 0.6
    dv = np.where(y >= ym, (y - ym) - hu, (ym - y) - hl)  # < 0 on the vermilion
    lip = np.clip(0.5 - dv / 2.0, 0.0, 1.0)
    lip = lip * np.clip((zb - (M["slit_back_z"] - 2)) / 2.0, 0, 1)
    lip = lip * np.clip((M["corner_x"] + 1.5 - ax) / 2.0, 0, 1)
    cz, rz = M["cavity_centre"][2], M["cavity_radii"][2]
    inner = (
        np.clip((M["slit_back_z"] + 1 - zb) / 3.0, 0, 1)
        * (np.abs(y - ym) < 14)
        * (ax < 30)
        * (zb > cz - rz - 3.0)
    )
    skin = np.asarray(C["skin"], float)
    col = skin * (1 - lip[:, None]) + np.asarray(C["lip"], float) * lip[:, None]
    # the mouth's inside: moist pink near the lips, darker toward the back and the cheeks (it
    # reads as a mouth, not a hole, and the stretched side walls of an open mouth stay dim)
    depth = np.clip((M["slit_back_z"] + 2.0 - zb) / 16.0, 0.0, 1.0)
    side = np.clip((ax - 0.55 * M["corner_x"]) / (0.4 * M["corner_x"]), 0.0, 1.0)
    shade = (1.0 - 0.45 * depth) * (1.0 - 0.7 * side)
    mouth = np.asarray(C["mouth_front"], float) * shade[:, None]
    col = col * (1 - inner[:, None]) + mouth * inner[:, None]
    # the slit's walls (the lips' inner mucosa, seen when the mouth opens): the vermilion turns
    # into the mouth's colour going in, and darkens toward the corners
    zf = M["lower_lip"][2]
    into = (
        np.clip((zf - 4.0 - zb) / 6.0, 0.0, 1.0)
        * (np.abs(y - ym) < 3.0)
        * (ax < M["corner_x"] + 1.0)
    )
    into = into * (zb > M["slit_back_z"] - 1.0)
    wall = np.asarray(C["mouth_front"], float) * (1.0 - 0.55 * side)[:, None]
    col = col * (1 - into[:, None]) + wall * into[:, None]
    # eyebrows: a soft darker band above the brow ridge
    Ey = P["eye"]
    u = ax - Ey["x"]
    by = 15.0 + 1.8 * _gauss(u - 5.0, 10.0) - 0.12 * np.maximum(u - 12.0, 0.0) ** 1.3
    bw = 4.4 - 2.2 * np.clip((u + 15.0) / 33.0, 0, 1)
    brow = np.clip(1.3 - np.abs(y - by) / bw, 0, 1) ** 0.8
    brow *= np.clip((u + 17.5 - 2.0 * ((y - by) / 4.4) ** 2) / 3.5, 0, 1) * np.clip(
        (20.5 - u) / 4.0, 0, 1
    )
    brow = brow * np.clip((z + 5) / 5, 0, 1) * 0.62
    col = col * (1 - brow[:, None]) + np.asarray(C["brow"], float) * brow[:, None]
    # inside the eye cavities: pink conjunctiva / caruncle instead of skin
    for sx in (1.0, -1.0):
        re_ = np.sqrt((x - sx * Ey["x"]) ** 2 + (y - Ey["y"]) ** 2 + (z - Ey["z"]) ** 2)
        cj = np.clip((Ey["cavity_radius"] + 0.6 - re_) / 0.5, 0, 1)
        col = col * (1 - cj[:, None]) + np.asarray(C["conjunctiva"], float) * cj[:, None]
    # nostril interiors darker (they read as openings from below, not as dots)
    N = P["nose"]
    tilt = np.radians(N["nostril_tilt_deg"])
    dn = _nostril_field(N, np.abs(x), y, z, tilt)
    cy = N["nostril"][1]
    dark = np.clip((1.0 - dn) / 1.6, 0, 1) * np.clip((y - (cy - 1.5)) / 2.0, 0.2, 1.0)
    col = col * (1 - dark[:, None]) + np.asarray(C["nostril"], float) * dark[:, None]
    # lash lines along the lid margins (upper dark, lower faint)
    ue = ax - Ey["x"]
    ve = y - Ey["y"]
    wf = Ey["fissure_half_width"]
    sf = np.clip(ue / wf, -1, 1)
    vc = 0.5 * Ey["canthal_tilt"] * sf
    su = np.clip(
        (ue - Ey["upper_peak_shift"])
        / (wf - np.sign(ue - Ey["upper_peak_shift"]) * Ey["upper_peak_shift"]),
        -1,
        1,
    )
    upper = vc + Ey["upper_lid_height"] * (1.0 - su * su) ** 0.75
    lower = vc - Ey["lower_lid_height"] * (1.0 - sf * sf) ** 0.85
    front = np.clip((z - Ey["z"] - 2.0) / 2.0, 0, 1) * (np.abs(ue) < wf + 1.5)
    lash_u = np.clip(1.0 - (ve - upper) / 1.3, 0, 1) * (ve > upper - 1.0) * front
    lash_u *= np.clip((wf + 1.0 - np.abs(ue)) / 3.0, 0, 1) * (
        1.0 - 0.5 * (ue < 0) * np.clip(-ue / wf, 0, 1)
    )
    lash_l = 0.35 * np.clip(1.0 - (lower - ve) / 0.9, 0, 1) * (ve < lower + 1.0) * front
    lash_l *= np.clip((wf - np.abs(ue)) / 4.0, 0, 1)
    lash = np.clip(0.9 * lash_u + lash_l, 0, 0.9)
    col = col * (1 - lash[:, None]) + np.asarray(C["lash"], float) * lash[:, None]
    # subtle redness on cheeks, nose tip and ears (living skin, not plaster)
    flush = 0.10 * _gauss(np.hypot(ax - 38, y + 38), 14) + 0.10 * _gauss(np.hypot(x, y + 38), 8)
    col = col * (1 - flush[:, None]) + np.array([214, 130, 120]) * flush[:, None]
    return np.clip(col, 0, 255).astype(np.uint8)


def _raycast_vertex(V, F, origin, direction, cand=None):
    """Vertex nearest to the first hit of a ray with the triangles (Moller & Trumbore 1997).

    ``cand``: optional vertex subset to choose from (default: the hit triangle's corners).
    Returns the vertex index, or -1 when the ray misses.
    """
    from ..core.geometry import ray_hits

    o, d = np.asarray(origin, float), np.asarray(direction, float)
    t, idx = ray_hits(V[F], o, d)
    front = t > 0
    if not front.any():
        return -1
    j = int(np.argmin(np.where(front, t, np.inf)))
    k = idx[j]
    x = o + t[j] * d
    tri = F[k] if cand is None else cand
    return int(tri[np.argmin(((V[tri] - x) ** 2).sum(1))])


def _front_vertex(V, x, y, r=1.2, cand=None):
    """Index of the vertex hit first by a ray toward -z through (x, y): max z within radius r."""
    idx = np.arange(len(V)) if cand is None else cand
    d2 = (V[idx, 0] - x) ** 2 + (V[idx, 1] - y) ** 2
    rr = r
    while True:
        m = d2 < rr * rr
        if m.any():
            sub = idx[m]
            return int(sub[np.argmax(V[sub, 2])])
        rr *= 1.5


def _side_vertex(V, y, z, r=1.2, cand=None):
    """Index of the vertex hit first by a ray toward -x from +x through (y, z)."""
    idx = np.arange(len(V)) if cand is None else cand
    d2 = (V[idx, 1] - y) ** 2 + (V[idx, 2] - z) ** 2
    rr = r
    while True:
        m = (d2 < rr * rr) & (V[idx, 0] > 0)
        if m.any():
            sub = idx[m]
            return int(sub[np.argmax(V[sub, 0])])
        rr *= 1.5


def _nearest(V, p, cand=None):
    idx = np.arange(len(V)) if cand is None else cand
    return int(idx[np.argmin(((V[idx] - np.asarray(p)) ** 2).sum(1))])


def pick_landmarks(P, V, F, n_skin: int) -> dict[str, int]:
    """Landmarks by rule over the anatomical constants (docs/HEAD.md). Left = +x = ``_l``.

    The ``_r`` landmark of a pair is the skin vertex nearest the mirror image of the ``_l`` one.
    """
    Vs = V[:n_skin]
    Ey, M, N = P["eye"], P["mouth"], P["nose"]
    ex, ey = Ey["x"], Ey["y"]
    L: dict[str, int] = {}
    h = float(P["grid_mm"])
    rad = max(1.2, 0.6 * h)

    Fs = F[np.all(F < n_skin, axis=1)]

    on_mid = np.nonzero(Vs[:, 0] == 0.0)[0]

    def _fv(x, y):
        i = _raycast_vertex(
            Vs, Fs, (x, y, 400.0), (0.0, 0.0, -1.0), on_mid if x == 0.0 and len(on_mid) else None
        )
        return i if i >= 0 else _front_vertex(Vs, x, y, r=rad)

    def _sv(y, z):
        i = _raycast_vertex(Vs, Fs, (400.0, y, z), (-1.0, 0.0, 0.0))
        return i if i >= 0 else _side_vertex(Vs, y, z, r=rad)

    mid = on_mid if len(on_mid) > 50 else np.nonzero(np.abs(Vs[:, 0]) < max(1.0, 0.7 * h))[0]
    # nose tip: the midline vertex with the greatest z in the nose's y band
    band = mid[(Vs[mid, 1] > N["tip"][1] - 10) & (Vs[mid, 1] < N["tip"][1] + 12)]
    L["nose_tip"] = int(band[np.argmax(Vs[band, 2])])
    L["nasion"] = _fv(0.0, N["nasion"][1])
    L["nose_bridge"] = _fv(0.0, 0.5 * (N["nasion"][1] + N["tip"][1]))
    L["glabella"] = _fv(0.0, P["brow"]["glabella"][1])
    L["forehead"] = _fv(0.0, P["brow"]["glabella"][1] + 38.0)
    L["subnasale"] = _fv(0.0, N["columella_b"][1] - 1.5)
    ym0 = float(_mouth_line(P, 0.0))
    # lip midpoints: greatest z just above / below the mouth line (vermilion border heights)
    L["upper_lip_top"] = _fv(0.0, ym0 + M["upper_vermilion"] - M["bow_dip"])
    L["lower_lip_bottom"] = _fv(0.0, ym0 - M["lower_vermilion"])
    # inner lip edges: the most forward vertices on each side of the slit at the midline
    zb = _mouth_bend(P, Vs[:, 0], Vs[:, 2])
    near = mid[(np.abs(Vs[mid, 1] - ym0) < max(1.6, 1.2 * h)) & (zb[mid] > M["slit_back_z"] + 2)]
    upn, lon = near[Vs[near, 1] > ym0], near[Vs[near, 1] < ym0]
    L["upper_lip_bottom"] = int(upn[np.argmax(Vs[upn, 2] - 2.0 * (Vs[upn, 1] - ym0))])
    L["lower_lip_top"] = int(lon[np.argmax(Vs[lon, 2] - 2.0 * (ym0 - Vs[lon, 1]))])
    L["philtrum"] = _fv(0.0, 0.5 * (N["columella_b"][1] + Vs[L["upper_lip_top"], 1]))
    # chin: greatest z in the chin's y band (the lowest midline point is on the throat)
    C = P["chin"]
    band = mid[(Vs[mid, 1] > C["centre"][1] - 10) & (Vs[mid, 1] < C["centre"][1] + 8)]
    L["chin"] = int(band[np.argmax(Vs[band, 2])])
    L["mentalis"] = _fv(0.0, 0.5 * (Vs[L["lower_lip_bottom"], 1] + Vs[L["chin"], 1]))
    L["menton"] = _nearest(Vs, (0.0, P["face"]["jaw_menton"][0], P["face"]["jaw_menton"][1]), mid)

    left: dict[str, int] = {}
    w = Ey["fissure_half_width"]
    for name, u in (("eye_inner", -w), ("eye_outer", w)):
        vc = 0.5 * Ey["canthal_tilt"] * np.sign(u)
        lr = Ey["lid_radius"]
        zc = Ey["z"] + lr[2] * np.sqrt(max(1.0 - (u / lr[0]) ** 2, 0.05))
        left[name] = _nearest(Vs, (ex + u, ey + vc, zc))
    left["upper_eyelid"] = _fv(ex - Ey["upper_peak_shift"] * 0, ey + Ey["upper_lid_height"] + 1.6)
    left["lower_eyelid"] = _fv(ex, ey - Ey["lower_lid_height"] - 1.6)
    B = P["brow"]
    left["brow_inner"] = _fv(ex - 15.0, B["centre"][1] + 1.0)
    left["brow_mid"] = _fv(ex, B["centre"][1] + 3.0)
    left["brow_outer"] = _fv(ex + 15.0, B["centre"][1])
    left["nostril"] = _fv(N["ala"][0] + N["ala_radii"][0] - 1.5, N["ala"][1] - 2.5)
    left["mouth_corner"] = _fv(M["corner_x"] - 0.6, float(_mouth_line(P, M["corner_x"])))
    cb = P["cheekbone"]["centre"]
    left["cheekbone"] = _fv(cb[0] + 4.0, cb[1])
    ck = P["cheek"]["centre"]
    left["cheek"] = _fv(ck[0], ck[1])
    gy, gz = P["face"]["jaw_gonion"]
    left["jaw_angle"] = _sv(gy + 3.0, gz + 2.0)
    left["temple"] = _sv(22.0, -12.0)
    left["forehead_side"] = _fv(ex, B["centre"][1] + 30.0)
    E = P["ear"]
    u, v, n = _ear_frame(E)
    trag = np.asarray(E["centre"]) + np.asarray(E["tragus"]) @ np.vstack([u, v, n])
    left["tragus"] = _nearest(Vs, trag + 3.0 * n)
    left["modiolus"] = _fv(M["corner_x"] + 6.0, float(_mouth_line(P, M["corner_x"])))
    # muscle origins on the skull, projected to the skin
    left["infraorbital"] = _fv(ex - 5.0, ey - 15.0)  # levator labii superioris
    left["zygomatic"] = _sv(cb[1] - 5.0, cb[2] - 22.0)  # zygomatic arch (zygomaticus major)
    left["mandible"] = _fv(M["corner_x"] - 3.0, P["chin"]["centre"][1] - 2.0)  # depressor anguli
    for k, i in left.items():
        L[k + "_l"] = i
        p = Vs[i] * np.array([-1.0, 1.0, 1.0])
        L[k + "_r"] = _nearest(Vs, p)
    return L


# --------------------------------------------------------------------------- whole build
def derived_constants(P: dict) -> dict:
    """Anatomical constants useful to others (mm): eye centres, jaw pivots, mouth line, ..."""
    Ey = P["eye"]
    jp = P["jaw_pivot"]
    return {
        "units": "mm",
        "up": "+y",
        "forward": "+z",
        "subject_left": "+x",
        "eye_centre_l": [Ey["x"], Ey["y"], Ey["z"]],
        "eye_centre_r": [-Ey["x"], Ey["y"], Ey["z"]],
        "eyeball_radius": Ey["radius"],
        "iris_radius": Ey["iris_radius"],
        "mouth_line_y": P["mouth"]["y"],
        "mouth_corner_rise": P["mouth"]["corner_rise"],
        "mouth_half_width": P["mouth"]["corner_x"],
        "jaw_pivot_l": list(jp),
        "jaw_pivot_r": [-jp[0], jp[1], jp[2]],
        "jaw_pivot_axis": [1.0, 0.0, 0.0],
        # table estimates; generate() replaces them with the points measured on the skin
        "chin": [0.0, P["chin"]["centre"][1], P["chin"]["centre"][2] + P["chin"]["radii"][2]],
        "menton": [0.0] + list(P["face"]["jaw_menton"]),
        "face_width": 2.0 * max(P["face"]["half_w"]),
        "nose_tip": list(P["nose"]["tip"]),
    }


def _prepare(params: dict | None, grid_mm: float | None) -> dict:
    P = copy.deepcopy(PARAMS if params is None else params)
    if grid_mm is not None:
        P["grid_mm"] = float(grid_mm)
    h = P["grid_mm"]
    if h > 1.5:
        # a coarse build keeps the slit at least two voxels wide and fewer vertices
        P["mouth"]["slit_gap"] = max(P["mouth"]["slit_gap"], 2.05 * h)
        P["target_skin_vertices"] = int(P["target_skin_vertices"] / (h * h))
    return P


def build_skin(P: dict, progress: ProgressFn | None = None):
    """The skin surface: SDF, marching cubes, finishing, slit narrowed (the slow part).

    Returns (V (n, 3) float64 mm, rounded to float32 as it is stored; F (m, 3) int64; timings).
    """
    t0 = time.perf_counter()
    d, grid = build_field(P, P["grid_mm"], progress)
    t1 = time.perf_counter()
    V, F = mesh_field(d, grid, P, progress)
    del d
    V = _close_slit(P, V, F)
    # the head is stored in float32: everything after this point works on the stored skin, so
    # that :func:`assemble` on a shipped skin reproduces the shipped head bit for bit
    V = V.astype(np.float32).astype(np.float64)
    t2 = time.perf_counter()
    return V, np.asarray(F, np.int64), {"field_s": round(t1 - t0, 2), "mesh_s": round(t2 - t1, 2)}


def assemble(P: dict, V: np.ndarray, F: np.ndarray) -> dict:
    """Everything after the skin mesh (fast, deterministic): skin colours, eyeballs, teeth, gums
    and tongue (:mod:`.mouth`), landmarks, mirror index, constants. Returns the head dict of
    :func:`generate` (without timings).
    """
    from .mouth import mouth_parts

    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    col = skin_colors(P, V)
    n_skin = len(V)
    parts_V, parts_F, parts_C = [V], [F], [col]
    groups = {"skin": np.arange(len(F))}
    nf = len(F)
    nv = n_skin
    extra = [(name, *eyeball_mesh(P, side)) for name, side in (("eye_l", 1.0), ("eye_r", -1.0))]
    extra += mouth_parts(P)
    for name, ev, ef, ecol in extra:
        parts_V.append(ev)
        parts_F.append(ef + nv)
        parts_C.append(ecol)
        groups[name] = np.arange(nf, nf + len(ef))
        nv += len(ev)
        nf += len(ef)
    Vall = np.vstack(parts_V)
    Fall = np.vstack(parts_F)
    landmarks = pick_landmarks(P, Vall, Fall, n_skin)
    mirror = mirror_index(Vall)
    consts = derived_constants(P)
    # surface points measured on the built skin (mm)
    for k in ("nose_tip", "chin", "menton"):
        consts[k] = [round(float(c), 3) for c in Vall[landmarks[k]]]
    sel = (V[:, 2] > -40.0) & (V[:, 1] > -45.0) & (V[:, 1] < 5.0)
    consts["face_width"] = round(2.0 * float(np.abs(V[sel, 0]).max()), 3)
    return {
        "vertices": Vall.astype(np.float32),
        "faces": Fall.astype(np.int32),
        "colors": np.vstack(parts_C).astype(np.uint8),
        **{f"group_{k}": v.astype(np.int32) for k, v in groups.items()},
        "mirror": mirror.astype(np.int32),
        "n_skin_vertices": n_skin,
        "landmarks": landmarks,
        "params": P,
        "constants": consts,
        "stats": {
            "vertices": int(len(Vall)),
            "faces": int(len(Fall)),
            "skin_vertices": n_skin,
            "grid_mm": P["grid_mm"],
        },
    }


def generate(
    params: dict | None = None, grid_mm: float | None = None, progress: ProgressFn | None = None
) -> dict:
    """Build the head. Returns a dict of arrays and metadata.

    Keys: vertices (n,3) float32 mm, faces (m,3) int32, colors (n,3) uint8, group_skin /
    group_eye_l / group_eye_r / group_teeth_upper / group_gums_upper / group_teeth_lower /
    group_gums_lower / group_tongue (k,) int32 face indices, mirror (n,) int32 index of each
    vertex's mirror image (x -> -x; the mesh is exactly symmetric), landmarks {name: vertex
    index}, params (the table used), constants (see :func:`derived_constants`), stats.
    """
    P = _prepare(params, grid_mm)
    t0 = time.perf_counter()
    V, F, times = build_skin(P, progress)
    head = assemble(P, V, F)
    head["stats"] = {**times, "total_s": round(time.perf_counter() - t0, 2), **head["stats"]}
    return head


def skin_of(npz_path) -> tuple[np.ndarray, np.ndarray]:
    """(V float64, F int64) of the skin group of a saved head (``save_head``'s npz)."""
    with np.load(npz_path, allow_pickle=False) as z:
        F = z["faces"][z["group_skin"]].astype(np.int64)
        n = int(F.max()) + 1
        return z["vertices"][:n].astype(np.float64), F


def reassemble(npz_path, params: dict | None = None) -> dict:
    """Fast path: rebuild every part but the skin on the skin of a saved head (seconds).

    Gives the same head as :func:`generate` when the skin-shaping parameters are unchanged.
    """
    P = _prepare(params, None)
    V, F = skin_of(npz_path)
    head = assemble(P, V, F)
    head["stats"]["reused_skin"] = True
    return head


def save_head(head: dict, out_dir, stem: str = "default_head") -> list[Path]:
    """Write ``stem.npz`` (compressed), ``stem.landmarks.json`` and ``stem.params.json``."""
    from ..core.atomic import atomic_path, atomic_write_json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    npz = out / f"{stem}.npz"
    arrays = {k: v for k, v in head.items() if isinstance(v, np.ndarray)}
    arrays["format_version"] = np.array([VERSION], dtype=np.int32)
    with atomic_path(npz) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    lm = out / f"{stem}.landmarks.json"
    atomic_write_json(
        lm,
        {
            "format": "nurbsface-landmarks",
            "version": 1,
            "landmarks": {k: int(v) for k, v in sorted(head["landmarks"].items())},
        },
    )
    pj = out / f"{stem}.params.json"
    atomic_write_json(
        pj,
        {
            "format": FORMAT,
            "version": VERSION,
            "generator": "nurbsface.headgen",
            "constants": head["constants"],
            "stats": head["stats"],
            "params": head["params"],
        },
    )
    return [npz, lm, pj]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m nurbsface.headgen", description="Generate the built-in default head."
    )
    ap.add_argument("--out", default=None, help="output folder (default: the package resources)")
    ap.add_argument(
        "--grid",
        type=float,
        default=None,
        metavar="MM",
        help=f"grid spacing in mm (default {PARAMS['grid_mm']}; 3 for a fast coarse build)",
    )
    ap.add_argument(
        "--reuse-skin",
        default=None,
        metavar="NPZ",
        help="fast path: keep the skin of this saved head (e.g. resources/"
        "default_head.npz) and rebuild the colours, eyes, teeth, gums, tongue, "
        "landmarks (valid while the skin's parameters are unchanged)",
    )
    args = ap.parse_args(argv)
    if args.grid is not None and not (0.3 <= args.grid <= 6.0):
        print("error: --grid must be between 0.3 and 6 mm", file=sys.stderr)
        return 2
    if args.reuse_skin is not None and args.grid is not None:
        print(
            "error: --reuse-skin keeps the saved skin's grid: do not give --grid", file=sys.stderr
        )
        return 2
    if args.out is None:
        from ..resources import RESOURCES

        out = RESOURCES
    else:
        out = Path(args.out)

    def prog(done, total, label):
        print(f"  [{done}/{total}] {label}", file=sys.stderr, flush=True)

    if args.reuse_skin is not None:
        try:
            head = reassemble(args.reuse_skin)
        except (OSError, KeyError, ValueError) as exc:
            print(
                f"error: {args.reuse_skin}: cannot read the saved head's skin ({exc})",
                file=sys.stderr,
            )
            return 2
    else:
        head = generate(grid_mm=args.grid, progress=prog)
    paths = save_head(head, out)
    st = head["stats"]
    print(
        f"{st['vertices']} vertices ({st['skin_vertices']} skin), {st['faces']} faces, "
        f"{st.get('total_s', '-')} s; wrote " + ", ".join(str(p) for p in paths)
    )
    print(json.dumps({k: int(v) for k, v in head["landmarks"].items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
