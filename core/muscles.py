"""NURBS muscles (Tang, Liew & Yan 2004), the jaw and lip-contact controls, and the muscle set.

Method: docs/method.md sections 2 (Waters 1987 falloff), 4 (linear muscle), 5 (sphincter),
6 (fatty tissue). Every equation of Tang's paper there is a reconstruction [I]; each uncertain
choice is a documented *parameter* of the muscle here, with the most defensible default.

Units: model units (mm on the built-in head; any unit works, every default size is relative).
Arrays: ``vertices (n, 3) float64``; an activation is a float in [0, 1].

The per-frame path (:meth:`MuscleSet.deform`) is a few small array operations per control on just
the vertices it influences; everything constant is precomputed when the set is bound to a mesh
and refreshed lazily after an edit:

* linear muscle / jaw:  ``disp[idx] = F @ M.T`` with ``F = K R D (C - A)`` precomputed ``(m, 3)``
  and ``M = s Rot(n, theta) - I`` a 3x3 matrix computed per frame from the curve (spiral
  similarity, method.md 4.3), resp. ``F = w (C - pivot)``, ``M = Rot(axis, phi) - I`` for the jaw;
* sphincter: ``disp[idx] = f * (e' - e)[j*]`` (motion of the associated curve sample, method.md 5);
* lip seal: ``disp[idx] = a * G`` (precomputed closing field).

Models announce changes with psygnal: ``Control.changed(field)`` and
``MuscleSet.changed(muscle_name, field)``; the undo commands call
:meth:`MuscleSet.set_param` / :meth:`MuscleSet.set_control_point`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
from psygnal import Signal

from .atomic import atomic_write_json
from .errors import FileFormatError
from .jsonio import Reader, check_header, read_json
from .nurbs import NurbsCurve, rational_points, uniform_params

__all__ = [
    "FORMAT",
    "VERSION",
    "radial_factor",
    "angular_factor",
    "sphincter_factor",
    "rodrigues",
    "spiral_similarity",
    "spiral_matrix",
    "spiral_matrices",
    "waters_code_displacement",
    "smoothstep",
    "FaceInfo",
    "Control",
    "LinearMuscle",
    "SphincterMuscle",
    "JawControl",
    "LipSeal",
    "MuscleSet",
    "CONTROL_TYPES",
]

FORMAT = "nurbsface-muscles"
VERSION = 1
_EPS = 1e-12
W_MIN = 1e-3  # weights stay > 0 (method.md 1.2)


# =========================================================================== free functions
def smoothstep(t):
    """C1 ramp 3t^2 - 2t^3 of t clipped to [0, 1] (array in, array out)."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def radial_factor(d, rs: float, rf: float):
    """Radial displacement factor D of Tang eq. (11) = Waters' R (method.md 2.1, 4.4).

    ``D = cos((1 - d/Rs) pi/2)`` for ``0 <= d < Rs`` (0 at the attachment, 1 at Rs),
    ``cos((d - Rs)/(Rf - Rs) pi/2)`` for ``Rs <= d <= Rf`` (1 at Rs, 0 at Rf), 0 beyond Rf.
    d : array of distances |C - A| (model units); 0 < rs < rf.
    """
    d = np.asarray(d, dtype=float)
    inner = np.cos((1.0 - np.clip(d / rs, 0.0, 1.0)) * (np.pi / 2))
    outer = np.cos(np.clip((d - rs) / (rf - rs), 0.0, 1.0) * (np.pi / 2))
    out = np.where(d < rs, inner, outer)
    return np.where(d > rf, 0.0, np.clip(out, 0.0, 1.0))


def angular_factor(mu, omega: float):
    """Angular displacement factor R of Tang eq. (10) = Waters' A with mu/Omega (method.md 2.1, 12.9).

    ``R = cos(mu/Omega pi/2)`` for ``mu <= Omega`` else 0. mu, omega in radians.
    """
    mu = np.asarray(mu, dtype=float)
    return np.where(mu > omega, 0.0, np.cos(np.clip(mu / omega, 0.0, 1.0) * (np.pi / 2)))


def sphincter_factor(a, ra: float, b, rb: float):
    """D = D1 D2 of Tang eq. (12) (method.md 5): ``D1 = cos(min(a/Ra, 1) pi/2)`` (distance to the
    associated curve point), ``D2 = cos(min(b/Rb, 1) pi/2)`` (distance to a driven control point).
    """
    d1 = np.cos(np.clip(np.asarray(a, float) / ra, 0.0, 1.0) * (np.pi / 2))
    d2 = np.cos(np.clip(np.asarray(b, float) / rb, 0.0, 1.0) * (np.pi / 2))
    return np.clip(d1, 0, 1) * np.clip(d2, 0, 1)


def rodrigues(axis, theta: float) -> np.ndarray:
    """3x3 rotation matrix about unit ``axis`` by ``theta`` radians (Rodrigues' formula)."""
    n = np.asarray(axis, dtype=float)
    n = n / max(np.linalg.norm(n), _EPS)
    k = np.array([[0.0, -n[2], n[1]], [n[2], 0.0, -n[0]], [-n[1], n[0], 0.0]])
    return np.eye(3) + math.sin(theta) * k + (1.0 - math.cos(theta)) * (k @ k)


def spiral_similarity(a, b, b2, eps: float = 1e-9) -> tuple[float, np.ndarray, float]:
    """The spiral similarity about A taking B to B' (method.md 4.3, Tang eqs. 7-8).

    Returns ``(s, n, theta)``: scale ``|B'-A|/|B-A|``, unit rotation axis
    ``(B-A) x (B'-A)`` (any unit vector when B, B' and A are collinear) and angle
    ``theta = angle(B-A, B'-A)``. Then ``C' = A + s Rot(n, theta)(C - A)`` makes triangle A C C'
    similar to A B B' (both angle rules hold).
    """
    u = np.asarray(b, float) - np.asarray(a, float)
    v = np.asarray(b2, float) - np.asarray(a, float)
    lu, lv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
    if lu < eps:
        return 1.0, np.array([1.0, 0.0, 0.0]), 0.0
    s = lv / lu
    cr = np.cross(u, v)
    lc = float(np.linalg.norm(cr))
    if lc < eps * lu * max(lv, eps):
        return s, np.array([1.0, 0.0, 0.0]), 0.0
    theta = math.atan2(lc, float(u @ v))
    return s, cr / lc, theta


def spiral_matrix(a, b, b2) -> np.ndarray:
    """3x3 matrix ``M = s Rot(n, theta) - I`` so that ``CC' = M (C - A)`` (method.md 4.3)."""
    s, n, theta = spiral_similarity(a, b, b2)
    return s * rodrigues(n, theta) - np.eye(3)


def spiral_matrices(a, b, b2, eps: float = 1e-9) -> np.ndarray:
    """Batched :func:`spiral_matrix`: ``(m, 3)`` A, B, B' -> ``(m, 3, 3)`` matrices ``s Rot - I``."""
    u = np.asarray(b, float) - a
    v = np.asarray(b2, float) - a
    lu = np.sqrt(np.einsum("ij,ij->i", u, u))
    lv = np.sqrt(np.einsum("ij,ij->i", v, v))
    s = np.where(lu < eps, 1.0, lv / np.maximum(lu, eps))
    cr = np.cross(u, v)
    lc = np.sqrt(np.einsum("ij,ij->i", cr, cr))
    ok = lc >= eps * lu * np.maximum(lv, eps)
    ok &= lu >= eps
    theta = np.where(ok, np.arctan2(lc, np.einsum("ij,ij->i", u, v)), 0.0)
    n = np.where(ok[:, None], cr / np.maximum(lc, 1e-300)[:, None], 0.0)
    k = np.zeros((len(n), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -n[:, 2], n[:, 1], -n[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = n[:, 2], -n[:, 1], n[:, 0]
    rot = (
        np.eye(3)[None]
        + np.sin(theta)[:, None, None] * k
        + (1.0 - np.cos(theta))[:, None, None] * (k @ k)
    )
    return s[:, None, None] * rot - np.eye(3)[None]


def waters_code_displacement(p, head, tail, fs: float, fe: float, zone_deg: float, val: float):
    """Displacement of point(s) ``p`` by Waters' released ``activate_muscle`` (method.md 2.2).

    Reference only (a test oracle; the muscles here use the paper form). ``tail`` is the bony
    attachment vh, ``head`` the insertion vt. Returns ``(k, 3)``.
    """
    p = np.atleast_2d(np.asarray(p, float))
    va = np.asarray(head, float) - np.asarray(tail, float)
    vb = p - np.asarray(tail, float)
    lb = np.linalg.norm(vb, axis=1)
    cosa = (vb @ va) / (np.maximum(lb, _EPS) * np.linalg.norm(va))
    th = math.cos(math.radians(zone_deg))
    inside = (cosa >= th) & (lb <= fe)
    c = val * (1.0 - cosa / th)
    rad = np.where(lb >= fs, np.cos(np.clip((lb - fs) / (fe - fs), 0, 1) * (np.pi / 2)), 1.0)
    return np.where(inside[:, None], (c * rad)[:, None] * vb, 0.0)


# =========================================================================== face frame
class FaceInfo:
    """Facts about the face the controls need: the face frame, its size and the mouth.

    origin : (3,) mid-point between the eyes; axes : (3, 3) rows x (subject's left), y (up),
    z (out of the face); scale : eye-line-to-mouth-line distance (model units);
    upper_lip_bottom / lower_lip_top : (3,) the inner lip edges at the midline (landmarks);
    mouth_corner_l / _r : (3,); jaw_pivot : (3,) a point on the temporomandibular joint axis
    (parallel to x). Derived: mouth_center (mid-point of the inner lip edges), lip_gap (their
    neutral distance).
    """

    FIELDS = (
        "origin",
        "axes",
        "scale",
        "upper_lip_bottom",
        "lower_lip_top",
        "mouth_corner_l",
        "mouth_corner_r",
        "jaw_pivot",
    )

    def __init__(
        self,
        origin,
        axes,
        scale,
        upper_lip_bottom,
        lower_lip_top,
        mouth_corner_l,
        mouth_corner_r,
        jaw_pivot,
    ):
        self.origin = np.asarray(origin, float).reshape(3)
        self.axes = np.asarray(axes, float).reshape(3, 3)
        self.scale = float(scale)
        self.upper_lip_bottom = np.asarray(upper_lip_bottom, float).reshape(3)
        self.lower_lip_top = np.asarray(lower_lip_top, float).reshape(3)
        self.mouth_center = (self.upper_lip_bottom + self.lower_lip_top) / 2
        self.mouth_corner_l = np.asarray(mouth_corner_l, float).reshape(3)
        self.mouth_corner_r = np.asarray(mouth_corner_r, float).reshape(3)
        self.lip_gap = float(np.linalg.norm(self.upper_lip_bottom - self.lower_lip_top))
        self.jaw_pivot = np.asarray(jaw_pivot, float).reshape(3)

    def to_local(self, pts) -> np.ndarray:
        """Face-frame coordinates ``(k, 3)`` of model points."""
        return (np.asarray(pts, float) - self.origin) @ self.axes.T

    def to_dict(self) -> dict:
        out: dict[str, Any] = {}
        for k in self.FIELDS:
            v = getattr(self, k)
            out[k] = v.tolist() if isinstance(v, np.ndarray) else v
        return out

    @classmethod
    def from_dict(cls, d, source="face") -> FaceInfo:
        if not isinstance(d, dict):
            raise FileFormatError(source, "must be an object", "face")
        shapes = {
            "origin": (3,),
            "axes": (3, 3),
            "upper_lip_bottom": (3,),
            "lower_lip_top": (3,),
            "mouth_corner_l": (3,),
            "mouth_corner_r": (3,),
            "jaw_pivot": (3,),
        }
        kw: dict[str, Any] = {}
        for k in cls.FIELDS:
            if k not in d:
                raise FileFormatError(source, "missing", f"face.{k}")
            if k in shapes:
                kw[k] = Reader(source).numbers(d[k], f"face.{k}", shapes[k])
            else:
                kw[k] = Reader(source).number(d[k], f"face.{k}", lo=0.0, lo_open=(k == "scale"))
        return cls(**kw)

    def mirror_x(self, pts) -> np.ndarray:
        """Model points mirrored across the face's midline plane (x -> -x in the face frame)."""
        q = self.to_local(pts)
        q[..., 0] *= -1
        return q @ self.axes + self.origin

    def lower_weight(
        self,
        vertices,
        band_mid: float,
        band_side: float,
        side_start: float = 0.85,
        side_end: float = 1.6,
    ) -> np.ndarray:
        """Smooth 0..1 weight of "below the mouth" (1 = lower lip / jaw side) for ``(k, 3)`` points.

        The dividing surface is the plane through the jaw axis (x through ``jaw_pivot``) and the
        mouth centre, bent in the mouth to pass through both mouth corners (a parabola in x).
        ``w = smoothstep(1/2 + h / band)`` with h the signed distance below it and a band that is
        ``band_mid`` (about the lip gap: the lips are separate) between the corners and widens to
        ``band_side`` over the cheeks (``|x| / half mouth width`` from side_start to side_end).
        """
        q = self.to_local(vertices)
        m = self.to_local(self.mouth_center[None])[0]
        p = self.to_local(self.jaw_pivot[None])[0]
        cl = self.to_local(self.mouth_corner_l[None])[0]
        cr = self.to_local(self.mouth_corner_r[None])[0]
        dyz = m[1:] - p[1:]
        dyz /= max(np.linalg.norm(dyz), _EPS)
        nrm = np.array([-dyz[1], dyz[0]])  # rotate (dy, dz) by -90 deg: points down
        if nrm[0] > 0:
            nrm = -nrm
        h = (q[:, 1:] - p[1:]) @ nrm
        # bend the surface so that it passes through both mouth corners: subtract the parabola
        # in x through (x_r, h(corner_r)), (x_m, 0), (x_l, h(corner_l)), faded out past the corners
        hc = (np.stack([cr, cl])[:, 1:] - p[1:]) @ nrm
        coef = np.polyfit([cr[0], m[0], cl[0]], [hc[0], 0.0, hc[1]], 2)
        half = max(0.5 * abs(cl[0] - cr[0]), _EPS)
        t = np.abs(q[:, 0] - m[0]) / half
        h = h - np.polyval(coef, np.clip(q[:, 0], cr[0], cl[0])) * (
            1.0 - smoothstep((t - 1.0) / 0.6)
        )
        # the band between the lips never exceeds the lips' separation across the surface, so
        # the upper lip edge gets weight 0 and the lower lip edge 1
        lips = self.to_local(np.stack([self.upper_lip_bottom, self.lower_lip_top]))
        hl = (lips[:, 1:] - p[1:]) @ nrm
        sep = hl[1] - hl[0]
        if sep > 0:
            band_mid = min(band_mid, 0.98 * sep)
        band = band_mid + (band_side - band_mid) * smoothstep(
            (t - side_start) / (side_end - side_start)
        )
        return smoothstep(0.5 + h / np.maximum(band, _EPS))


class _Fat(TypedDict):
    """A fat point of a linear muscle: control-point index and its weight coupling kappa."""

    index: int
    coupling: float


class _Binding:
    """What a control precomputed for one mesh: influenced vertex indices and constants."""

    __slots__ = ("idx", "idx3", "data")

    def __init__(self, idx: np.ndarray, **data):
        self.idx = np.asarray(idx, dtype=np.int64)
        #: flat indices into a C-ordered (n, 3) array: 3 idx + (0, 1, 2)
        self.idx3 = (3 * self.idx[:, None] + np.arange(3)).reshape(-1)
        self.data = data

    def add(self, out: np.ndarray, x: np.ndarray) -> None:
        """``out[idx] += x`` for a C-contiguous ``out`` (n, 3) (flat ``np.add.at``: several times
        faster than row fancy indexing, and correct for repeated indices)."""
        np.add.at(out.reshape(-1), self.idx3, x.reshape(-1))

    def take(self, out: np.ndarray) -> np.ndarray:
        """``out[idx]`` as a new (k, 3) array."""
        return out.reshape(-1).take(self.idx3).reshape(-1, 3)


class _Context:
    """The mesh a set is bound to: neutral vertices, skin vertex indices, groups, face info."""

    def __init__(self, vertices, skin, groups, face, normals=None):
        self.vertices = vertices
        self.skin = skin
        self.groups = groups  # name -> vertex indices
        self.face = face
        self.normals = normals


# =========================================================================== controls
class Control:
    """Base of everything a muscle set drives with one activation in [0, 1].

    Subclasses define ``TYPE``, ``PARAMS`` (name -> validator spec), ``_bind(ctx)`` and
    ``_apply(binding, activation, out)`` which adds the displacement of the bound vertices to
    ``out[binding.idx]``. ``changed(field)`` is emitted after every edit.
    """

    TYPE = "control"
    #: constraints run after all other controls, on the summed displacement
    constraint = False
    changed = Signal(str)
    #: parameter name -> (kind, lo, hi); kind in {"float", "int", "str", "bool", "list"}
    PARAMS: dict[str, tuple] = {}
    #: (n, 3) control points (empty for controls without a curve); set by every subclass
    control_points: np.ndarray
    #: set by MuscleSet._accumulate before a constraint's _apply: the face frame, and the neutral
    #: vertices when ``out`` holds positions (None when it holds displacements)
    _face: FaceInfo
    _base: np.ndarray | None

    def __init__(self, name: str):
        self.name = str(name)

    # -- editing
    def get_param(self, param: str):
        if param not in self.PARAMS and param != "control_points":
            raise KeyError(
                f"{self.TYPE} muscle {self.name!r} has no parameter {param!r}; "
                f"parameters: {', '.join(self.PARAMS)}"
            )
        v = getattr(self, param)
        return v.copy() if isinstance(v, np.ndarray) else v

    def set_param(self, param: str, value) -> Any:
        """Set a parameter (validated); returns the old value. Emits ``changed(param)``."""
        if param == "control_points":
            old = self.control_points.copy()
            pts = np.array(value, dtype=float)
            if pts.shape != old.shape or not np.all(np.isfinite(pts)):
                raise ValueError(f"{self.name}: control_points must be finite, shape {old.shape}")
            self.control_points = pts
            self._validate()
            self.changed.emit(param)
            return old
        old = self.get_param(param)
        kind = self.PARAMS[param][0]
        if kind == "float":
            value = float(value)
        elif kind == "int":
            value = int(value)
        elif kind == "bool":
            value = bool(value)
        setattr(self, param, value)
        try:
            self._validate()
        except ValueError:
            setattr(self, param, old)
            raise
        self.changed.emit(param)
        return old

    def _validate(self) -> None:
        d = self.to_dict()
        try:
            type(self).from_dict(d, f"muscle {self.name}")
        except FileFormatError as exc:
            raise ValueError(str(exc)) from None

    # -- (de)serialisation
    def to_dict(self) -> dict:
        raise NotImplementedError

    @classmethod
    def from_dict(cls, d: dict, source="muscles") -> Control:
        raise NotImplementedError

    # -- per frame
    def _bind(self, ctx: _Context) -> _Binding:
        raise NotImplementedError

    def _apply(self, b: _Binding, a: float, out: np.ndarray) -> None:
        raise NotImplementedError

    def curve(self) -> NurbsCurve | None:
        """The neutral NURBS curve (for drawing), or None for controls without one."""
        return None


def _common_fields(d, source, cls) -> dict:
    if not isinstance(d, dict):
        raise FileFormatError(source, "each muscle must be an object", "muscles")
    name = Reader(source).string(d.get("name"), "muscles[].name")
    f = f"muscles.{name}"
    kw: dict[str, Any] = {"name": name}
    for p, spec in cls.PARAMS.items():
        kind = spec[0]
        if p not in d:
            if len(spec) > 3:
                kw[p] = spec[3]
                continue
            raise FileFormatError(source, "missing", f"{f}.{p}")
        v = d[p]
        if kind == "float":
            kw[p] = Reader(source).number(v, f"{f}.{p}", spec[1], spec[2])
        elif kind == "int":
            kw[p] = Reader(source).integer(v, f"{f}.{p}", spec[1], spec[2])
        elif kind == "str":
            kw[p] = (
                Reader(source).string(v, f"{f}.{p}")
                if spec[1] is None
                else Reader(source).choice(v, f"{f}.{p}", spec[1])
            )
        elif kind == "bool":
            if not isinstance(v, bool):
                raise FileFormatError(source, f"must be true or false, got {v!r}", f"{f}.{p}")
            kw[p] = v
        else:
            kw[p] = v
    return kw


class LinearMuscle(Control):
    """Tang's NURBS linear muscle (method.md 4) with optional fatty-tissue points (method.md 6).

    control_points : (n, 3), 3..5 points from the bony attachment to the insertion, on or just
        under the skin; weights start at ``weights0`` (default 1).
    degree : curve degree (< n). reference : index of A, the fixed attachment (default 0).
    current : index of the control point whose weight is driven. Tang: "for the NURBS linear
        muscle, the current and reference control points are the same" (seed paper 3.1), so the
        default is current == reference: a contraction towards the attachment.
    K : contraction factor (gain, eq. 9). zone_angle : Omega, degrees (eq. 10).
    rs, rf : fall start / fall finish radii (eq. 11), model units, measured from A.
    gain : weight change of the current point at activation 1 (``w_k = w0_k + gain * a``).
    fat : list of ``{"index": i, "coupling": kappa}``: fatty-tissue control points whose weights
        follow the muscle, ``w_i = w0_i + kappa * gain * a`` (method.md 6).
    samples : M, number of sampled curve points ("knots" e_j) for B and B' (eq. 4-6).
    zone_axis : "centroid" (mu measured to A->B, method.md 4.4, default) or "insertion" (to
        A->P_n): uncertainty register item 4.
    lip : "both", "upper" or "lower": restrict the influence to one side of the mouth slit with a
        smooth weight (:meth:`FaceInfo.lower_weight`), so a lip raiser does not lift the lower lip.
    lining : 0..1, with ``lip = "upper"``: how much the upper lip's inner surface (the mucosa
        behind the vermilion: the roof of the slit and the lip's back wall in front of the teeth)
        follows the rise of the lip's front edge (:meth:`_lining`). A lip raiser pulls on the
        whole lip, but the falloff from A reaches the lip's back less than its front, which would
        leave the lining behind as a shelf over the teeth. 0 (default): the plain falloff.
    """

    TYPE = "linear"
    PARAMS = {
        "degree": ("int", 1, 4),
        "reference": ("int", 0, 4, 0),
        "current": ("int", 0, 4, 0),
        "K": ("float", 0.0, 10.0, 1.0),
        "zone_angle": ("float", 1.0, 90.0),
        "rs": ("float", 0.0, None),
        "rf": ("float", 0.0, None),
        "gain": ("float", 0.0, 1e3),
        "samples": ("int", 3, 200, 16),
        "zone_axis": ("str", ("centroid", "insertion"), None, "centroid"),
        "lip": ("str", ("both", "upper", "lower"), None, "both"),
        "lining": ("float", 0.0, 1.0, 0.0),
    }

    def __init__(
        self,
        name,
        control_points,
        degree=2,
        reference=0,
        current=0,
        K=1.0,
        zone_angle=45.0,
        rs=1.0,
        rf=2.0,
        gain=2.0,
        samples=16,
        zone_axis="centroid",
        lip="both",
        fat=(),
        weights0=None,
        lining=0.0,
    ):
        super().__init__(name)
        self.control_points = np.array(control_points, dtype=float)
        self.degree = int(degree)
        self.reference = int(reference)
        self.current = int(current)
        self.K = float(K)
        self.zone_angle = float(zone_angle)
        self.rs = float(rs)
        self.rf = float(rf)
        self.gain = float(gain)
        self.samples = int(samples)
        self.zone_axis = zone_axis
        self.lip = lip
        self.lining = float(lining)
        self.fat: list[_Fat] = [
            {"index": int(f["index"]), "coupling": float(f["coupling"])} for f in fat
        ]
        n = len(self.control_points)
        self.weights0 = np.ones(n) if weights0 is None else np.array(weights0, dtype=float)

    @property
    def length(self) -> float:
        """L = |P_n - A| (model units)."""
        return float(np.linalg.norm(self.control_points[-1] - self.control_points[self.reference]))

    def curve(self) -> NurbsCurve:
        return NurbsCurve(self.control_points, self.weights0, self.degree)

    def weights(self, a: float) -> np.ndarray:
        """Control-point weights at activation a (the activation -> weight mapping, method.md 4.5/6)."""
        w = self.weights0.copy()
        dw = self.gain * a
        w[self.current] += dw
        for f in self.fat:
            w[f["index"]] += f["coupling"] * dw
        return np.maximum(w, W_MIN)

    def gain_vector(self) -> np.ndarray:
        """(n,) d w / d activation: ``gain`` at the current point, ``kappa * gain`` at fat points."""
        g = np.zeros(len(self.control_points))
        g[self.current] += self.gain
        for f in self.fat:
            g[f["index"]] += f["coupling"] * self.gain
        return g

    def to_dict(self) -> dict:
        d: dict[str, Any] = {
            "name": self.name,
            "type": self.TYPE,
            "control_points": np.round(self.control_points, 6).tolist(),
        }
        for p in self.PARAMS:
            d[p] = getattr(self, p)
        d["fat"] = [dict(f) for f in self.fat]
        if not np.all(self.weights0 == 1.0):
            d["weights0"] = self.weights0.tolist()
        return d

    @classmethod
    def from_dict(cls, d, source="muscles") -> LinearMuscle:
        kw = _common_fields(d, source, cls)
        f = f"muscles.{kw['name']}"
        pts = Reader(source).numbers(d.get("control_points"), f"{f}.control_points", (None, 3))
        n = len(pts)
        if not 3 <= n <= 5:
            raise FileFormatError(
                source, f"a linear muscle has 3 to 5 control points, got {n}", f"{f}.control_points"
            )
        if kw["degree"] >= n:
            raise FileFormatError(
                source, f"degree {kw['degree']} needs more than {n} control points", f"{f}.degree"
            )
        for k in ("reference", "current"):
            if kw[k] >= n:
                raise FileFormatError(source, f"index {kw[k]} out of range 0..{n - 1}", f"{f}.{k}")
        if not kw["rs"] > 0 or not kw["rf"] > kw["rs"]:
            raise FileFormatError(
                source, f"need 0 < rs < rf, got rs={kw['rs']}, rf={kw['rf']}", f"{f}.rf"
            )
        fat = d.get("fat", [])
        if not isinstance(fat, list):
            raise FileFormatError(source, "must be a list", f"{f}.fat")
        fl = []
        for i, e in enumerate(fat):
            if not isinstance(e, dict):
                raise FileFormatError(
                    source, "must be an object {index, coupling}", f"{f}.fat[{i}]"
                )
            fl.append(
                {
                    "index": Reader(source).integer(
                        e.get("index"), f"{f}.fat[{i}].index", 0, n - 1
                    ),
                    "coupling": Reader(source).number(
                        e.get("coupling"), f"{f}.fat[{i}].coupling", 0.0, 100.0
                    ),
                }
            )
        w0 = None
        if "weights0" in d:
            w0 = Reader(source).numbers(d["weights0"], f"{f}.weights0", (n,))
            if np.any(w0 <= 0):
                raise FileFormatError(source, "weights must be > 0", f"{f}.weights0")
        return cls(control_points=pts, fat=fl, weights0=w0, **kw)

    def _bind(self, ctx: _Context) -> _Binding:
        P = self.control_points
        A = P[self.reference]
        u = uniform_params(self.samples)
        basis = np.array(self.curve().basis(u))
        e0 = rational_points(basis, self.weights0, P)
        B = e0.mean(axis=0)
        axis = (B - A) if self.zone_axis == "centroid" else (P[-1] - A)
        C = ctx.vertices[ctx.skin]
        CA = C - A
        d = np.linalg.norm(CA, axis=1)
        near = d <= self.rf
        cosmu = (CA[near] @ axis) / (np.maximum(d[near], _EPS) * max(np.linalg.norm(axis), _EPS))
        mu = np.arccos(np.clip(cosmu, -1.0, 1.0))
        f = np.zeros(len(C))
        f[near] = (
            self.K
            * angular_factor(mu, math.radians(self.zone_angle))
            * radial_factor(d[near], self.rs, self.rf)
        )
        if self.lip != "both" and np.any(f > 0):
            sel = f > 0
            w = ctx.face.lower_weight(
                C[sel],
                band_mid=max(ctx.face.lip_gap, 1e-3 * ctx.face.scale),
                band_side=0.3 * ctx.face.scale,
            )
            f[sel] *= w if self.lip == "lower" else 1.0 - w
        F = f[:, None] * CA
        G = None
        if self.lining > 0 and self.lip == "upper" and np.any(f > 0):
            t, p1, p2, s = self._lining(ctx, C, f)
            if t is not None:
                # the lining keeps (1 - t) of its own motion and takes t of the front edge's rise
                # (its component along the face's up axis only: the lip's back wall stays in
                # front of the teeth), linearly interpolated between the two nearest edge columns
                G = self.lining * t[:, None] * ((1 - s)[:, None] * F[p1] + s[:, None] * F[p2])
                F = F * (1.0 - self.lining * t)[:, None]
        keep = np.any(F != 0, axis=1) if G is None else np.any((F != 0) | (G != 0), axis=1)
        idx = ctx.skin[keep]
        data = {}
        if G is not None:
            data["G"] = np.ascontiguousarray(G[keep])
            data["up"] = ctx.face.axes[1].copy()
        return _Binding(
            idx, F=np.ascontiguousarray(F[keep]), basis=basis, A=A, B=B, P=P, f=f[keep], **data
        )

    @staticmethod
    def _lining(ctx, C, f, bins: int = 49):
        """Which skin points ``C`` (k, 3) are upper-lip lining, and which front edge they follow.

        Returns ``(t, p1, p2, s)``: t (k,) 0..1 lining weight (1 on the slit's roof and the lip's
        back wall, fading out toward the corners, up the back wall (toward the vestibule) and far
        behind the lips (the palate)); p1, p2 (k,) indices into C of the lip's front-edge points
        in the two x columns around each point, s (k,) the interpolation weight between them.
        The front edge of a column is its most forward point just above the slit line (the
        parabola through the corners and the mouth centre). (None, ...) if no edge is found.
        """
        fc = ctx.face
        S = fc.scale
        q = fc.to_local(C)
        keys = fc.to_local(np.stack([fc.mouth_corner_r, fc.mouth_center, fc.mouth_corner_l]))
        coef = np.polyfit(keys[:, 0], keys[:, 1], 2)
        half = max(0.5 * abs(keys[2, 0] - keys[0, 0]), _EPS)
        xr = (q[:, 0] - keys[1, 0]) / half
        h = q[:, 1] - np.polyval(coef, np.clip(q[:, 0], keys[0, 0], keys[2, 0]))
        # above the slit line (not fc.lower_weight: behind the lips its plane through the jaw
        # axis rises above the slit's roof); in the slit the surface's facing decides
        gap = max(fc.lip_gap, 1e-3 * S)
        upper = smoothstep(0.5 + h / (0.45 * gap))
        ny = nz = None
        if ctx.normals is not None:
            N = np.asarray(ctx.normals, float)[ctx.skin]
            ny, nz = N @ fc.axes[1], N @ fc.axes[2]
            upper = np.where(
                np.abs(h) < 0.5 * gap, smoothstep((-0.1 - ny) / 0.3) * (h > -0.5 * gap), upper
            )
        # front-edge candidates: upper side, within 0.025 S above the slit, between the corners,
        # not far behind the mouth centre, moved by the muscle
        cand = (
            (upper > 0.5)
            & (h >= 0)
            & (h < 0.025 * S)
            & (np.abs(xr) < 1.0)
            & (q[:, 2] > keys[1, 2] - 0.4 * S)
            & (f > 0)
        )
        if not np.any(cand):
            return None, None, None, None
        edges = np.linspace(-1.0, 1.0, bins + 1)  # (an odd count: the midline is a column centre)
        col = np.clip(np.digitize(xr, edges) - 1, 0, bins - 1)
        ci = np.nonzero(cand)[0]
        order = np.lexsort((q[ci, 2], col[ci]))  # by column, then z: the last of a column wins
        ci, cc = ci[order], col[ci[order]]
        last = np.r_[cc[1:] != cc[:-1], True]
        front = np.full(bins, -1, np.int64)
        front[cc[last]] = ci[last]
        have = np.nonzero(front >= 0)[0]
        if len(have) == 0:
            return None, None, None, None
        # empty columns take the nearest filled one
        fill = have[np.abs(np.arange(bins)[:, None] - have[None, :]).argmin(axis=1)]
        front = front[fill]
        centres = 0.5 * (edges[1:] + edges[:-1])
        u = np.clip((xr - centres[0]) / (centres[1] - centres[0]), 0, bins - 1)
        c1 = np.minimum(np.floor(u).astype(np.int64), bins - 2)
        s = u - c1
        p1, p2 = front[c1], front[c1 + 1]
        zf = (1 - s) * q[p1, 2] + s * q[p2, 2]
        depth = zf - q[:, 2]
        t = upper * smoothstep((depth - 0.02 * S) / (0.04 * S))  # behind the front
        t *= 1.0 - smoothstep((depth - 0.28 * S) / (0.1 * S))  # not the palate
        t *= 1.0 - smoothstep((h - 0.08 * S) / (0.26 * S))  # up the back wall
        t *= (h > -0.03 * S) * 1.0
        t *= 1.0 - smoothstep((np.abs(xr) - 0.65) / 0.35)  # not at the corners
        if ny is not None and nz is not None:  # the lining faces down or back, never forward
            t *= smoothstep((np.maximum(-ny, -nz) - 0.2) / 0.4) * smoothstep((0.6 - nz) / 0.3)
        return t, p1, p2, s

    def motion(self, a: float, b: _Binding | None = None):
        """(A, B, B') of the muscle at activation a (method.md 4.2)."""
        P = self.control_points
        if b is None:
            u = uniform_params(self.samples)
            basis = self.curve().basis(u)
            B = rational_points(basis, self.weights0, P).mean(axis=0)
            A = P[self.reference]
        else:
            basis, A, B = b.data["basis"], b.data["A"], b.data["B"]
        B2 = rational_points(basis, self.weights(a), P).mean(axis=0)
        return A, B, B2

    def _apply(self, b, a, out):
        A, B, B2 = self.motion(a, b)
        self._add(b, spiral_matrix(A, B, B2), out)

    @staticmethod
    def _add(b, M, out):
        """Add the displacements for the motion matrix M (3, 3) into ``out``."""
        d = b.data["F"] @ M.T
        G = b.data.get("G")
        if G is not None:
            up = b.data["up"]
            d += ((G @ M.T) @ up)[:, None] * up[None, :]
        b.add(out, d)


class SphincterMuscle(Control):
    """Tang's NURBS sphincter muscle (orbicularis oris), method.md 5, eq. (12).

    A closed NURBS curve (degree ``degree``, periodic) around the mouth. Driven ("current")
    control points ``current`` get weight ``w0 + gain_i * a`` (``gains`` per driven point).
    A vertex C is associated with its nearest neutral curve sample ``e_j*`` (distance a) and
    moves with that sample's motion ``CC' = e'_j* - e_j*`` scaled by ``K D1 D2``:
    ``D1 = cos(min(a/Ra,1) pi/2)``, ``D2 = min(1, sum_k cos(min(b_k/Rb,1) pi/2))`` with b_k the
    distance to driven point k ("with several driven control points, sum over k"; clipped to 1 so
    overlapping points do not double the motion). The functional forms of D1, D2 are not
    recoverable from the paper (register item 5); cosines give a C1 zero at the boundary.
    """

    TYPE = "sphincter"
    PARAMS = {
        "degree": ("int", 2, 4, 3),
        "K": ("float", 0.0, 10.0, 1.0),
        "ra": ("float", 0.0, None),
        "rb": ("float", 0.0, None),
        "samples": ("int", 8, 400, 64),
    }

    def __init__(
        self,
        name,
        control_points,
        current,
        gains,
        degree=3,
        K=1.0,
        ra=1.0,
        rb=1.0,
        samples=64,
        weights0=None,
    ):
        super().__init__(name)
        self.control_points = np.array(control_points, dtype=float)
        self.current = [int(i) for i in current]
        self.gains = [float(g) for g in gains]
        self.degree = int(degree)
        self.K = float(K)
        self.ra = float(ra)
        self.rb = float(rb)
        self.samples = int(samples)
        n = len(self.control_points)
        self.weights0 = np.ones(n) if weights0 is None else np.array(weights0, dtype=float)

    def curve(self) -> NurbsCurve:
        return NurbsCurve(self.control_points, self.weights0, self.degree, closed=True)

    def weights(self, a: float) -> np.ndarray:
        w = self.weights0.copy()
        for i, g in zip(self.current, self.gains):
            w[i] += g * a
        return np.maximum(w, W_MIN)

    def to_dict(self) -> dict:
        d: dict[str, Any] = {
            "name": self.name,
            "type": self.TYPE,
            "control_points": np.round(self.control_points, 6).tolist(),
            "current": list(self.current),
            "gains": list(self.gains),
        }
        for p in self.PARAMS:
            d[p] = getattr(self, p)
        if not np.all(self.weights0 == 1.0):
            d["weights0"] = self.weights0.tolist()
        return d

    @classmethod
    def from_dict(cls, d, source="muscles") -> SphincterMuscle:
        kw = _common_fields(d, source, cls)
        f = f"muscles.{kw['name']}"
        pts = Reader(source).numbers(d.get("control_points"), f"{f}.control_points", (None, 3))
        n = len(pts)
        if n < kw["degree"] + 1 or n < 4:
            raise FileFormatError(
                source,
                f"a closed curve of degree {kw['degree']} needs at least "
                f"{max(4, kw['degree'] + 1)} control points, got {n}",
                f"{f}.control_points",
            )
        cur = d.get("current")
        gains = d.get("gains")
        if not isinstance(cur, list) or not cur:
            raise FileFormatError(
                source, "must be a non-empty list of control point indices", f"{f}.current"
            )
        cur = [Reader(source).integer(c, f"{f}.current", 0, n - 1) for c in cur]
        if not isinstance(gains, list) or len(gains) != len(cur):
            raise FileFormatError(
                source, "must list one gain per current control point", f"{f}.gains"
            )
        gains = [Reader(source).number(g, f"{f}.gains", 0.0, 1e3) for g in gains]
        if not kw["ra"] > 0 or not kw["rb"] > 0:
            raise FileFormatError(source, "ra and rb must be > 0", f"{f}.ra")
        w0 = None
        if "weights0" in d:
            w0 = Reader(source).numbers(d["weights0"], f"{f}.weights0", (n,))
            if np.any(w0 <= 0):
                raise FileFormatError(source, "weights must be > 0", f"{f}.weights0")
        return cls(control_points=pts, current=cur, gains=gains, weights0=w0, **kw)

    def _bind(self, ctx):
        from scipy.spatial import cKDTree

        P = self.control_points
        u = uniform_params(self.samples, closed=True)
        basis = np.array(self.curve().basis(u))
        e0 = rational_points(basis, self.weights0, P)
        C = ctx.vertices[ctx.skin]
        a, j = cKDTree(e0).query(C, distance_upper_bound=self.ra)
        ok = np.isfinite(a)
        d2: np.ndarray = np.zeros(len(C))
        for k in self.current:
            b = np.linalg.norm(C[ok] - P[k], axis=1)
            d2[ok] += np.cos(np.clip(b / self.rb, 0, 1) * (np.pi / 2))
        d2 = np.minimum(d2, 1.0)
        f = np.zeros(len(C))
        f[ok] = self.K * np.cos(np.clip(a[ok] / self.ra, 0, 1) * (np.pi / 2)) * d2[ok]
        keep = f > 1e-12
        return _Binding(ctx.skin[keep], f=f[keep, None], j=j[keep], basis=basis, e0=e0, P=P)

    def _apply(self, b, a, out):
        e1 = rational_points(b.data["basis"], self.weights(a), b.data["P"])
        de = e1 - b.data["e0"]
        b.add(out, b.data["f"] * de[b.data["j"]])


_TEETH_WORDS = ("teeth", "tooth", "gum", "dent")


def split_teeth_groups(mesh, face: FaceInfo) -> dict[str, np.ndarray]:
    """Vertex groups of ``mesh`` with every unsplit teeth group (a name with teeth / tooth /
    gum and neither "upper" nor "lower") divided into ``<name>:upper`` and ``<name>:lower``.

    Each connected piece (a tooth) goes whole to the side of the slit its centroid is on: below
    the slit line (the parabola through the mouth corners and the inner lip mid-point, in the
    face frame) is the lower jaw. Returns {name: vertex indices} of all groups (the split ones added).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    out = {k: mesh.group_vertices(k) for k in mesh.groups}
    for g in list(mesh.groups):
        n = g.lower()
        if not any(k in n for k in _TEETH_WORDS) or "upper" in n or "lower" in n:
            continue
        F = mesh.faces[mesh.groups[g]]
        vid = out[g]
        if len(vid) == 0:
            continue
        loc = np.full(mesh.n_vertices, -1, np.int64)
        loc[vid] = np.arange(len(vid))
        e = np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
        k = len(vid)
        adj = coo_matrix((np.ones(len(e)), (loc[e[:, 0]], loc[e[:, 1]])), shape=(k, k))
        _, lab = connected_components(adj, directed=False)
        cent: np.ndarray = np.stack(
            [np.bincount(lab, weights=mesh.vertices[vid, c]) for c in range(3)], 1
        )
        cent /= np.bincount(lab)[:, None]
        keys = face.to_local(
            np.stack([face.mouth_corner_r, face.mouth_center, face.mouth_corner_l])
        )
        q = face.to_local(cent)
        slit = np.polyval(
            np.polyfit(keys[:, 0], keys[:, 1], 2), np.clip(q[:, 0], keys[0, 0], keys[2, 0])
        )
        low = q[:, 1] < slit
        out[g + ":lower"] = vid[low[lab]]
        out[g + ":upper"] = vid[~low[lab]]
    return out


class JawControl(Control):
    """Jaw opening (AU 26 jaw drop / AU 27 mouth stretch): a rotation about the TMJ axis.

    The axis is the face frame's x axis through ``FaceInfo.jaw_pivot``; activation a rotates by
    ``a * max_angle`` degrees (chin down and back). Vertex weights (precomputed): 1 below the
    mouth slit (lower lip, chin, jaw), 0 above it (the upper lip does not follow), with a narrow
    band ``band_mid * lip_gap`` between the corners and a wide smooth band ``band_side * scale``
    over the cheeks (:meth:`FaceInfo.lower_weight`), fading out behind the pivot
    (``back * scale``) and down the neck (``neck * scale`` below the chin level). Vertices of the
    mesh groups ``rigid_groups`` and those named like lower-jaw parts (:meth:`jaw_groups`:
    lower teeth and gums, tongue) move rigidly with the jaw; the upper teeth stay with the skull.
    Between the mouth corners nothing above the slit follows the jaw (the mouth's roof and the
    upper lip's inner surface stay).
    """

    TYPE = "jaw"
    PARAMS = {
        "max_angle": ("float", 0.0, 45.0, 20.0),
        "band_mid": ("float", 0.0, 10.0, 1.0),
        "band_side": ("float", 0.0, 2.0, 0.45),
        "back": ("float", 0.0, 2.0, 0.35),
        "neck": ("float", 0.0, 3.0, 0.6),
    }

    def __init__(
        self,
        name="jaw",
        max_angle=20.0,
        band_mid=1.0,
        band_side=0.45,
        back=0.35,
        neck=0.6,
        rigid_groups=(),
    ):
        super().__init__(name)
        self.max_angle = float(max_angle)
        self.band_mid = float(band_mid)
        self.band_side = float(band_side)
        self.back = float(back)
        self.neck = float(neck)
        self.rigid_groups = [str(g) for g in rigid_groups]
        self.control_points = np.zeros((0, 3))

    def to_dict(self):
        d = {"name": self.name, "type": self.TYPE, "rigid_groups": list(self.rigid_groups)}
        for p in self.PARAMS:
            d[p] = getattr(self, p)
        return d

    @classmethod
    def from_dict(cls, d, source="muscles"):
        kw = _common_fields(d, source, cls)
        rg = d.get("rigid_groups", [])
        if not isinstance(rg, list) or not all(isinstance(g, str) for g in rg):
            raise FileFormatError(
                source, "must be a list of group names", f"muscles.{kw['name']}.rigid_groups"
            )
        return cls(rigid_groups=rg, **kw)

    def weight_field(self, ctx, pts, normals=None) -> np.ndarray:
        """(k,) jaw weight of ``(k, 3)`` points; ``normals`` (k, 3): their surface normals (the
        override above the slit then applies to downward-facing surfaces only)."""
        fc = ctx.face
        S = fc.scale
        w = fc.lower_weight(
            pts, band_mid=max(self.band_mid * fc.lip_gap, 1e-3 * S), band_side=self.band_side * S
        )
        q = fc.to_local(pts)
        piv = fc.to_local(fc.jaw_pivot[None])[0]
        chin_y = fc.to_local(fc.mouth_center[None])[0][1] - 0.75 * S
        w *= smoothstep((q[:, 2] - (piv[2] - self.back * S)) / max(self.back * S, _EPS))
        w *= 1.0 - smoothstep((chin_y - q[:, 1]) / max(self.neck * S, _EPS))
        # Behind the lips the plane through the jaw axis rises above the slit, so the upper lip's
        # inner surface and the roof of the mouth would follow the jaw (a curtain across an
        # open mouth). Between the mouth corners no downward-facing surface above the slit line
        # (the parabola through the corners and the inner lip mid-point) follows the jaw; an
        # upward-facing one above it (a lower lip's lining curling up behind the teeth, as on
        # MakeHuman heads) belongs to the jaw and keeps its weight.
        keys = fc.to_local(np.stack([fc.mouth_corner_r, fc.mouth_center, fc.mouth_corner_l]))
        coef = np.polyfit(keys[:, 0], keys[:, 1], 2)
        half = max(0.5 * abs(keys[2, 0] - keys[0, 0]), _EPS)
        h_in = np.polyval(coef, np.clip(q[:, 0], keys[0, 0], keys[2, 0])) - q[:, 1]
        w_in = smoothstep(0.5 + h_in / max(0.45 * fc.lip_gap, 1e-3 * S))
        # (fading out before the corners: the corners keep the lips' own weight, 1/2)
        lat = 1.0 - smoothstep((np.abs(q[:, 0] - keys[1, 0]) / half - 0.75) / 0.25)
        if normals is not None:
            ny = np.asarray(normals, float) @ fc.axes[1]
            lat = lat * smoothstep((0.2 - ny) / 0.4)
        return w * (1.0 - lat * (1.0 - w_in))

    def jaw_groups(self, groups) -> list[str]:
        """Names of the mesh groups that ride the jaw rigidly: the listed ``rigid_groups`` and
        any group named like a lower-jaw part (``tongue``; ``teeth``/``tooth``/``gum`` with
        ``lower``, e.g. ``teeth_lower``, ``helper-lower-teeth``, or the ``<name>:lower`` part
        :func:`split_teeth_groups` makes of an unsplit teeth group)."""
        out = [g for g in self.rigid_groups if g in groups]
        for g in groups:
            n = g.lower()
            if g not in out and (
                "tongue" in n or (any(k in n for k in _TEETH_WORDS) and "lower" in n)
            ):
                out.append(g)
        return out

    def _bind(self, ctx):
        C = ctx.vertices[ctx.skin]
        w = np.zeros(len(ctx.vertices))
        nrm = None if ctx.normals is None else ctx.normals[ctx.skin]
        w[ctx.skin] = self.weight_field(ctx, C, nrm)
        for g in self.jaw_groups(ctx.groups):
            w[ctx.groups[g]] = 1.0
        idx = np.nonzero(w > 1e-9)[0]
        F = w[idx, None] * (ctx.vertices[idx] - ctx.face.jaw_pivot)
        return _Binding(idx, F=np.ascontiguousarray(F), axis=ctx.face.axes[0].copy())

    def _apply(self, b, a, out):
        M = rodrigues(b.data["axis"], math.radians(self.max_angle * a)) - np.eye(3)
        b.add(out, b.data["F"] @ M.T)


class LipSeal(Control):
    """Lip contact (orbicularis oris pars marginalis, AU 24 lip presser / "close mouth").

    Tang's sphincter moves lip vertices with the motion of a curve point, which cannot bring two
    lips exactly together on every head without overshooting. This control is a *contact
    constraint* applied after all the muscles (in the deformed state): every vertex near the slit
    moves along the face's up axis by ``-a * alpha(C) * h(C)``, h = its current height above the
    current slit line (a parabola through the current mouth corners and the mid-point of the
    current inner lip edges), ``alpha = cos(min(|h0|/band, 1) pi/2) * lateral`` <= 1 from the
    neutral height h0. The map is monotone in h, so no lip passes through the other, and at a = 1
    the inner lip edges meet (to 1 - alpha(gap/2), about 1% of the gap). band = ``band * scale``;
    the lateral factor fades from the mouth corners (``|x| / half width`` = 1) to ``lateral_end``.
    """

    TYPE = "lip_seal"
    constraint = True
    PARAMS = {
        "band": ("float", 0.0, 1.0, 0.12),
        "lateral_end": ("float", 1.0, 3.0, 1.35),
    }

    def __init__(self, name="lip_seal", band=0.12, lateral_end=1.35):
        super().__init__(name)
        self.band = float(band)
        self.lateral_end = float(lateral_end)
        self.control_points = np.zeros((0, 3))

    def to_dict(self):
        d = {"name": self.name, "type": self.TYPE}
        for p in self.PARAMS:
            d[p] = getattr(self, p)
        return d

    @classmethod
    def from_dict(cls, d, source="muscles"):
        return cls(**_common_fields(d, source, cls))

    @staticmethod
    def _slit(q, ql):
        """Height of local points q above the slit parabola through ql = local (corner_r,
        upper edge, lower edge, corner_l)."""
        cr, ul, ll, cl = ql
        mx, my = (ul[0] + ll[0]) / 2, (ul[1] + ll[1]) / 2
        coef = np.polyfit([cr[0], mx, cl[0]], [cr[1], my, cl[1]], 2)
        return q[:, 1] - np.polyval(coef, np.clip(q[:, 0], cr[0], cl[0]))

    def _bind(self, ctx):
        fc = ctx.face
        V = ctx.vertices
        C = V[ctx.skin]
        keys = np.stack(
            [fc.mouth_corner_r, fc.upper_lip_bottom, fc.lower_lip_top, fc.mouth_corner_l]
        )
        ref = ctx.skin[np.argmin(np.linalg.norm(C[None, :, :] - keys[:, None, :], axis=2), axis=1)]
        q = fc.to_local(C)
        h = self._slit(q, fc.to_local(keys))
        m = fc.to_local(fc.mouth_center[None])[0]
        half = max(0.5 * abs(fc.to_local(keys[3:])[0, 0] - fc.to_local(keys[:1])[0, 0]), _EPS)
        t = np.abs(q[:, 0] - m[0]) / half
        band = self.band * fc.scale
        alpha = np.cos(np.clip(np.abs(h) / band, 0, 1) * (np.pi / 2))
        alpha *= 1.0 - smoothstep((t - 1.0) / (self.lateral_end - 1.0))
        # only the front of the face (not the mouth cavity far behind the lips)
        alpha *= smoothstep((q[:, 2] - (m[2] - 0.25 * fc.scale)) / (0.1 * fc.scale))
        alpha[np.abs(h) >= band] = 0.0
        keep = alpha > 1e-9
        return _Binding(
            ctx.skin[keep], alpha=alpha[keep], ref=ref, V0=V[ctx.skin[keep]], Vref=V[ref]
        )

    def _apply(self, b, a, out):
        fc = self._face
        if getattr(self, "_base", None) is None:  # out holds displacements
            ql = fc.to_local(b.data["Vref"] + out[b.data["ref"]])
            q = fc.to_local(b.data["V0"] + b.take(out))
        else:  # out holds positions
            ql = fc.to_local(out[b.data["ref"]])
            q = fc.to_local(b.take(out))
        h = self._slit(q, ql)
        b.add(out, (-a * b.data["alpha"] * h)[:, None] * fc.axes[1][None, :])


CONTROL_TYPES: dict[str, type[Control]] = {
    c.TYPE: c for c in (LinearMuscle, SphincterMuscle, JawControl, LipSeal)
}


# =========================================================================== the set
class MuscleSet:
    """All muscles and controls of one head, as data, with the per-frame deformation.

    ``MuscleSet(controls, face, skin_groups)``; :meth:`bind` to a mesh, then
    :meth:`deform` ``(activations) -> (n, 3)``. Serialised as ``{"format": "nurbsface-muscles",
    "version": 1, "face": {...}, "skin_groups": [...], "muscles": [...]}``.

    Signals: ``changed(muscle_name, field)`` after any edit of a control.
    """

    changed = Signal(str, str)

    def __init__(self, controls, face: FaceInfo, skin_groups=("skin", "body"), name="muscles"):
        self.controls: dict[str, Control] = {}
        for c in controls:
            if c.name in self.controls:
                raise ValueError(f"duplicate muscle name {c.name!r}")
            self.controls[c.name] = c
            c.changed.connect(self._make_listener(c.name))
        self.face = face
        self.skin_groups = list(skin_groups)
        self.name = name
        self._ctx: _Context | None = None
        self._bound: dict[str, _Binding] = {}
        self._dirty: set[str] = set(self.controls)
        self._out: np.ndarray | None = None
        self._batches: list[dict] = []

    def _make_listener(self, name):
        def on_change(field):
            self._dirty.add(name)
            self.changed.emit(name, field)

        return on_change

    # ---- access
    @property
    def names(self) -> list[str]:
        return list(self.controls)

    @property
    def muscles(self) -> list[Control]:
        """The muscles proper (linear and sphincter), without the jaw and lip-seal controls."""
        return [c for c in self.controls.values() if isinstance(c, (LinearMuscle, SphincterMuscle))]

    def __getitem__(self, name) -> Control:
        try:
            return self.controls[name]
        except KeyError:
            raise KeyError(f"unknown muscle {name!r}") from None

    def __contains__(self, name) -> bool:
        return name in self.controls

    def __len__(self) -> int:
        return len(self.controls)

    def get_param(self, name: str, param: str):
        return self[name].get_param(param)

    def set_param(self, name: str, param: str, value):
        """Set one parameter of one muscle (returns the old value); refreshes lazily."""
        return self[name].set_param(param, value)

    def get_control_point(self, name: str, index: int) -> np.ndarray:
        return self[name].control_points[int(index)].copy()

    def set_control_point(self, name: str, index: int, xyz) -> np.ndarray:
        """Move control point ``index`` of muscle ``name`` (returns the old position)."""
        c = self[name]
        pts = c.control_points.copy()
        if not 0 <= int(index) < len(pts):
            raise IndexError(f"{name}: control point {index} out of range 0..{len(pts) - 1}")
        pts[int(index)] = np.asarray(xyz, dtype=float).reshape(3)
        old = c.control_points[int(index)].copy()
        c.set_param("control_points", pts)
        return old

    # ---- binding
    def bind(self, mesh=None, *, vertices=None, skin=None, groups=None) -> MuscleSet:
        """Bind to a :class:`FaceMesh` (or raw ``vertices`` (n, 3) and ``skin`` indices).

        Skin = vertices of the mesh groups named in ``skin_groups`` (all vertices when the mesh
        has none of them). Returns self.
        """
        normals = None
        if mesh is not None:
            vertices = mesh.vertices
            normals = mesh.vertex_normals()
            grp = split_teeth_groups(mesh, self.face)
            names = [g for g in self.skin_groups if g in mesh.groups]
            if skin is None:
                skin = mesh.group_vertices(*names) if names else np.arange(mesh.n_vertices)
            groups = grp
        v = np.array(vertices, dtype=float, order="C")  # a private copy: views may write theirs
        v.setflags(write=False)
        skin = np.arange(len(v)) if skin is None else np.asarray(skin, dtype=np.int64)
        self._ctx = _Context(v, skin, groups or {}, self.face, normals)
        self._bound.clear()
        self._dirty = set(self.controls)
        self._out = None
        return self

    @property
    def vertices(self) -> np.ndarray:
        return self._need_ctx().vertices

    def _need_ctx(self) -> _Context:
        if self._ctx is None:
            raise RuntimeError("the muscle set is not bound to a mesh: call bind(mesh) first")
        return self._ctx

    def refresh(self) -> None:
        """Recompute the precomputed data of edited controls (done lazily by deform)."""
        ctx = self._need_ctx()
        if not self._dirty:
            return
        for name in list(self._dirty):
            self._bound[name] = self.controls[name]._bind(ctx)
        self._dirty.clear()
        self._build_batches()

    def _build_batches(self) -> None:
        """Stack the linear muscles (grouped by sample count) so that their per-frame curve
        math (B', spiral similarity) is one vectorised computation (method.md 4.5 steps 1-2)."""
        lin = {n: c for n, c in self.controls.items() if isinstance(c, LinearMuscle)}
        groups: dict[int, list[str]] = {}
        for name, c in lin.items():
            groups.setdefault(c.samples, []).append(name)
        self._batches = []
        for names in groups.values():
            k = max(len(lin[n].control_points) for n in names)
            m = len(names)
            basis = np.zeros((m, lin[names[0]].samples, k))
            P = np.zeros((m, k, 3))
            w0 = np.zeros((m, k))
            g = np.zeros((m, k))
            A = np.zeros((m, 3))
            B = np.zeros((m, 3))
            for i, n in enumerate(names):
                c, b = lin[n], self._bound[n]
                nc = len(c.control_points)
                basis[i, :, :nc] = b.data["basis"]
                P[i, :nc] = c.control_points
                w0[i, :nc] = c.weights0
                w0[i, nc:] = 1.0  # padding: zero basis, any positive weight
                g[i, :nc] = c.gain_vector()
                A[i], B[i] = b.data["A"], b.data["B"]
            self._batches.append(
                {
                    "names": names,
                    "pos": {n: i for i, n in enumerate(names)},
                    "basis": basis,
                    "P": P,
                    "w0": w0,
                    "g": g,
                    "A": A,
                    "B": B,
                }
            )

    def influenced(self, name: str) -> np.ndarray:
        """Sorted vertex indices that muscle ``name`` can move (its region)."""
        self.refresh()
        return np.sort(self._bound[name].idx)

    # ---- per frame
    def check_activations(self, activations) -> dict[str, float]:
        if not isinstance(activations, dict):
            raise ValueError("activations must be a dict {muscle name: value in [0, 1]}")
        out = {}
        for k, a in activations.items():
            if k not in self.controls:
                raise ValueError(f"unknown muscle {k!r}; known: {', '.join(self.controls)}")
            try:
                a = float(a)
            except (TypeError, ValueError):
                raise ValueError(f"activation of {k!r} must be a number, got {a!r}") from None
            if not 0.0 <= a <= 1.0:  # also rejects NaN
                raise ValueError(f"activation of {k!r} must be in [0, 1], got {a!r}")
            out[k] = a
        return out

    def displacements(
        self, activations: dict[str, float], out: np.ndarray | None = None
    ) -> np.ndarray:
        """Sum of all control displacements ``(n, 3)`` from the neutral mesh (method.md 4.4)."""
        acts = self.check_activations(activations)
        self.refresh()
        n = len(self._need_ctx().vertices)
        if out is None:
            out = np.zeros((n, 3))
        else:
            self._check_out(out, n)
            out[...] = 0.0
        return self._accumulate(acts, out, None)

    @staticmethod
    def _check_out(out, n):
        if out.shape != (n, 3) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ValueError(f"out must be a C-contiguous float64 array of shape ({n}, 3)")

    def _accumulate(self, acts, out, base):
        """Add every control's displacement into ``out``; ``base`` is None when ``out`` starts at
        zero, or the neutral vertices when ``out`` already holds them (constraints then read the
        current positions from ``out`` directly)."""
        later = []
        linear = {
            k for k, a in acts.items() if a > 0.0 and isinstance(self.controls[k], LinearMuscle)
        }
        if linear:
            for bt in self._batches:
                act = np.array([acts.get(n, 0.0) for n in bt["names"]])
                if not act.any():
                    continue
                w = np.maximum(bt["w0"] + act[:, None] * bt["g"], W_MIN)
                nw = bt["basis"] * w[:, None, :]  # (m, M, k)
                e1 = np.matmul(nw, bt["P"]) / nw.sum(axis=2)[:, :, None]
                M = spiral_matrices(bt["A"], bt["B"], e1.mean(axis=1))
                for i, n in enumerate(bt["names"]):
                    if act[i] > 0.0:
                        LinearMuscle._add(self._bound[n], M[i], out)
        for k, a in acts.items():
            if a > 0.0 and k not in linear:
                c = self.controls[k]
                if c.constraint:
                    later.append((c, a))
                else:
                    c._apply(self._bound[k], a, out)
        for c, a in later:
            c._face = self.face
            c._base = base
            c._apply(self._bound[c.name], a, out)
        return out

    def deform(self, activations: dict[str, float], out: np.ndarray | None = None) -> np.ndarray:
        """Deformed vertices ``(n, 3)`` = neutral + sum of displacements.

        activations : {muscle name: value in [0, 1]} (missing names are 0). Raises ValueError
        on an unknown name or a value outside [0, 1]. ``out`` (n, 3) is reused when given.
        """
        v = self._need_ctx().vertices
        if out is None:
            out = np.empty_like(v)
        acts = self.check_activations(activations)
        self.refresh()
        self._check_out(out, len(v))
        np.copyto(out, v)
        return self._accumulate(acts, out, v)

    # ---- data
    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "name": self.name,
            "face": self.face.to_dict(),
            "skin_groups": list(self.skin_groups),
            "muscles": [c.to_dict() for c in self.controls.values()],
        }

    @classmethod
    def from_dict(cls, d, source="muscles") -> MuscleSet:
        check_header(d, source, FORMAT, VERSION, "muscle set")
        face = FaceInfo.from_dict(d.get("face"), source)
        sg = d.get("skin_groups", ["skin", "body"])
        if not isinstance(sg, list) or not all(isinstance(g, str) for g in sg):
            raise FileFormatError(source, "must be a list of group names", "skin_groups")
        ms = d.get("muscles")
        if not isinstance(ms, list):  # empty is valid: a project on an imported head has none yet
            raise FileFormatError(source, "must be a list of muscles", "muscles")
        controls = []
        seen = set()
        for i, m in enumerate(ms):
            if not isinstance(m, dict):
                raise FileFormatError(source, "must be an object", f"muscles[{i}]")
            t = m.get("type")
            if t not in CONTROL_TYPES:
                raise FileFormatError(
                    source,
                    f"unknown type {t!r} (one of {', '.join(CONTROL_TYPES)})",
                    f"muscles[{i}].type",
                )
            c = CONTROL_TYPES[t].from_dict(m, source)
            if c.name in seen:
                raise FileFormatError(
                    source, f"duplicate muscle name {c.name!r}", f"muscles[{i}].name"
                )
            seen.add(c.name)
            controls.append(c)
        return cls(controls, face, sg, name=str(d.get("name", "muscles")))

    def save(self, path) -> Path:
        path = Path(path)
        atomic_write_json(path, self.to_dict())
        return path

    @classmethod
    def load(cls, path, mesh=None) -> MuscleSet:
        """Read a muscle set file (FileFormatError on any problem); bind to ``mesh`` if given."""
        path = Path(path)
        ms = cls.from_dict(read_json(path, "muscle set file"), path)
        if mesh is not None:
            ms.bind(mesh)
        return ms
