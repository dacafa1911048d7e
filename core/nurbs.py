"""NURBS curves: vectorised B-spline basis, rational evaluation, derivatives.

Math: docs/method.md section 1 (Piegl & Tiller, *The NURBS Book*).

The design follows the architecture card: the maths is in free, vectorised functions
(:func:`basis_matrix`, :func:`basis_derivatives`, :func:`rational_points`) and
:class:`NurbsCurve` is a thin facade that caches the basis matrices it has computed, so a
curve evaluated again and again at the same parameters (the per-frame muscle path) costs one
matrix product and a division.

Parameters ``u`` given to the public API are always in [0, 1]; they are mapped linearly onto the
valid domain ``[U[p], U[m-p]]`` of the knot vector, and derivatives are taken with respect to
that normalised ``u`` (so ``derivative`` is d C / d u with u in [0, 1]).
"""

from __future__ import annotations

from functools import lru_cache
from math import comb

import numpy as np

__all__ = [
    "NurbsCurve",
    "basis_matrix",
    "basis_derivatives",
    "clamped_knots",
    "periodic_knots",
    "rational_points",
    "rational_derivatives",
]

MIN_DEGREE = 1
MAX_DEGREE = 5


# --------------------------------------------------------------------------- knot vectors
def clamped_knots(n_ctrl: int, degree: int) -> np.ndarray:
    """Clamped, uniform knot vector on [0, 1] (method.md 1.1).

    Returns ``(n_ctrl + degree + 1,)`` float64: ``degree + 1`` zeros, uniform interior knots
    ``j / (n_ctrl - degree)``, ``degree + 1`` ones.
    """
    n_int = n_ctrl - degree - 1
    interior = np.arange(1, n_int + 1, dtype=float) / (n_int + 1)
    return np.concatenate([np.zeros(degree + 1), interior, np.ones(degree + 1)])


def periodic_knots(n_ctrl: int, degree: int) -> np.ndarray:
    """Uniform periodic knot vector for a closed curve of ``n_ctrl`` distinct control points.

    The control polygon is wrapped by ``degree`` points (method.md 1.5), giving
    ``n_ctrl + degree`` basis functions on ``n_ctrl + 2 degree + 1`` integer knots; the valid
    domain is ``[degree, degree + n_ctrl]``.
    """
    return np.arange(n_ctrl + 2 * degree + 1, dtype=float)


# --------------------------------------------------------------------------- basis functions
def _domain(knots: np.ndarray, degree: int) -> tuple[float, float]:
    return float(knots[degree]), float(knots[len(knots) - degree - 1])


def _spans_degree0(knots: np.ndarray, degree: int, x: np.ndarray) -> np.ndarray:
    """Degree-0 basis ``(n_u, len(knots) - 1)``: 1 on the knot interval containing x.

    At the right end of the domain the last non-empty interval is used (Piegl & Tiller A2.1,
    special case u = u_{n+1}).
    """
    n_int = len(knots) - 1
    lo, hi = _domain(knots, degree)
    # index of interval: largest i with knots[i] <= x < knots[i+1]
    idx = np.searchsorted(knots, x, side="right") - 1
    # right end of the domain: last interval with positive length ending at hi
    last = int(np.nonzero((knots[:-1] < hi) & (knots[1:] >= hi))[0][-1])
    first = int(np.nonzero((knots[:-1] <= lo) & (knots[1:] > lo))[0][0])
    idx = np.where(x >= hi, last, idx)
    idx = np.where(x <= lo, first, idx)
    idx = np.clip(idx, 0, n_int - 1)
    n0 = np.zeros((len(x), n_int))
    n0[np.arange(len(x)), idx] = 1.0
    return n0


def _safe_div(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num / den with the NURBS convention 0/0 := 0 (den == 0 -> 0)."""
    out = np.zeros(np.broadcast(num, den).shape)
    nz = den != 0
    np.divide(num, den, out=out, where=np.broadcast_to(nz, out.shape))
    return out


def basis_derivatives(knots, degree: int, x, order: int = 0) -> list[np.ndarray]:
    """All B-spline basis functions and their derivatives at raw knot parameters ``x``.

    Cox-de Boor recursion (method.md 1.1) run on whole arrays at once, with the derivative
    recursion ``N'_{i,p} = p/(u_{i+p}-u_i) N_{i,p-1} - p/(u_{i+p+1}-u_{i+1}) N_{i+1,p-1}``
    (method.md 1.3) applied ``order`` times.

    Parameters
    ----------
    knots : (m+1,) non-decreasing float64
    degree : int, p
    x : (n_u,) parameters in the knot domain ``[knots[p], knots[m-p]]``
    order : highest derivative wanted

    Returns
    -------
    list of ``order + 1`` arrays, each ``(n_u, m - p)``: ``out[k][j, i]`` is
    ``d^k N_{i,p} / dx^k`` at ``x[j]``.
    """
    knots = np.asarray(knots, dtype=float)
    x = np.atleast_1d(np.asarray(x, dtype=float))
    # table[d][k]: k-th derivative of all degree-d basis functions
    table: list[list[np.ndarray]] = [[_spans_degree0(knots, degree, x)]]
    for d in range(1, degree + 1):
        prev = table[d - 1]
        nb = len(knots) - d - 1
        ui = knots[:nb]
        uid = knots[d : d + nb]
        ui1 = knots[1 : nb + 1]
        uid1 = knots[d + 1 : d + 1 + nb]
        left = _safe_div(x[:, None] - ui[None, :], (uid - ui)[None, :])
        right = _safe_div(uid1[None, :] - x[:, None], (uid1 - ui1)[None, :])
        p0 = prev[0]
        cur = [left * p0[:, :nb] + right * p0[:, 1 : nb + 1]]
        a = _safe_div(np.full(nb, float(d)), uid - ui)
        b = _safe_div(np.full(nb, float(d)), uid1 - ui1)
        for k in range(1, order + 1):
            if k - 1 < len(prev):
                pk = prev[k - 1]
                cur.append(a[None, :] * pk[:, :nb] - b[None, :] * pk[:, 1 : nb + 1])
            else:
                cur.append(np.zeros((len(x), nb)))
        table.append(cur)
    out = table[degree]
    while len(out) < order + 1:  # degree 0 asked for derivatives
        out.append(np.zeros_like(out[0]))
    return out[: order + 1]


def basis_matrix(knots, degree: int, x) -> np.ndarray:
    """B-spline basis matrix ``(n_u, n_basis)`` at raw knot parameters ``x`` (see
    :func:`basis_derivatives`)."""
    return basis_derivatives(knots, degree, x, 0)[0]


# --------------------------------------------------------------------------- rational evaluation
def rational_points(basis: np.ndarray, weights: np.ndarray, points: np.ndarray) -> np.ndarray:
    """NURBS points from a precomputed basis: ``C = (N w) P / (N w)`` (method.md 1.2).

    basis : (n_u, n) ; weights : (n,) > 0 ; points : (n, d). Returns (n_u, d).
    This is the per-frame path: one matrix product and a division.
    """
    nw = basis * weights[None, :]
    return (nw @ points) / nw.sum(axis=1)[:, None]


def rational_derivatives(
    basis_ders: list[np.ndarray], weights: np.ndarray, points: np.ndarray
) -> list[np.ndarray]:
    """Curve derivatives of a NURBS from basis derivatives (Piegl & Tiller A4.2).

    ``C^(k) = (A^(k) - sum_{i=1..k} C(k,i) W^(i) C^(k-i)) / W``. Returns ``[C, C', ...]``.
    """
    a = [(b * weights[None, :]) @ points for b in basis_ders]
    w = [(b * weights[None, :]).sum(axis=1)[:, None] for b in basis_ders]
    c: list[np.ndarray] = []
    for k in range(len(basis_ders)):
        v = a[k].copy()
        for i in range(1, k + 1):
            v -= comb(k, i) * w[i] * c[k - i]
        c.append(v / w[0])
    return c


# --------------------------------------------------------------------------- the curve
class NurbsCurve:
    """A NURBS curve of degree 1-5 (open on a clamped knot vector, or closed and periodic).

    Parameters
    ----------
    control_points : (n, d) float, model units (mm for face muscles); d is usually 3
    weights : (n,) float > 0, default all ones
    degree : 1..5, and less than n
    closed : a closed curve on a uniform periodic knot vector (method.md 1.5); the first
        ``degree`` control points are wrapped internally, the caller gives each point once
    knots : optional knot vector for open curves, any non-decreasing sequence of length
        ``n + degree + 1``; default clamped uniform on [0, 1]

    Evaluation takes ``u`` in [0, 1] (mapped onto the valid knot domain; for a closed curve
    u = 0 and u = 1 are the same point). Basis matrices are cached per parameter array, so
    changing weights (:meth:`with_weights`) re-uses them.
    """

    def __init__(
        self, control_points, weights=None, degree: int = 3, closed: bool = False, knots=None
    ):
        pts = np.array(control_points, dtype=float)
        if pts.ndim != 2 or pts.shape[0] < 2:
            raise ValueError(
                f"control_points must be an (n, d) array with n >= 2, got shape {pts.shape}"
            )
        if not np.all(np.isfinite(pts)):
            raise ValueError("control_points contain NaN or infinite values")
        n = pts.shape[0]
        if not isinstance(degree, (int, np.integer)) or not MIN_DEGREE <= degree <= MAX_DEGREE:
            raise ValueError(
                f"degree must be an integer from {MIN_DEGREE} to {MAX_DEGREE}, got {degree!r}"
            )
        degree = int(degree)
        if degree >= n:
            raise ValueError(f"degree {degree} needs at least {degree + 1} control points, got {n}")
        w = np.ones(n) if weights is None else np.array(weights, dtype=float).reshape(-1)
        if w.shape != (n,):
            raise ValueError(
                f"weights must have one value per control point ({n}), got {w.shape[0]}"
            )
        if not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ValueError(f"weights must be finite and > 0, got {w.tolist()}")
        if closed and knots is not None:
            raise ValueError(
                "a closed curve uses a periodic uniform knot vector; knots cannot be given"
            )
        if closed:
            kv = periodic_knots(n, degree)
        elif knots is None:
            kv = clamped_knots(n, degree)
        else:
            kv = np.array(knots, dtype=float).reshape(-1)
            if kv.shape[0] != n + degree + 1:
                raise ValueError(
                    f"knot vector must have n + degree + 1 = {n + degree + 1} entries, got {kv.shape[0]}"
                )
            if not np.all(np.isfinite(kv)) or np.any(np.diff(kv) < 0):
                raise ValueError("knot vector must be finite and non-decreasing")
            lo, hi = kv[degree], kv[n]
            if not hi > lo:
                raise ValueError("knot vector has an empty domain (knots[degree] == knots[n])")
            if np.any(kv[degree + 1 :] - kv[: -degree - 1] <= 0):
                raise ValueError("knot vector has a knot of multiplicity greater than degree + 1")
        self._points = pts
        self._points.setflags(write=False)
        self._weights = w
        self._weights.setflags(write=False)
        self._degree = degree
        self._closed = bool(closed)
        self._knots = kv
        self._knots.setflags(write=False)
        self._cache: dict = {}

    # -- properties
    @property
    def control_points(self) -> np.ndarray:
        """(n, d) read-only control points."""
        return self._points

    @property
    def weights(self) -> np.ndarray:
        """(n,) read-only weights."""
        return self._weights

    @property
    def degree(self) -> int:
        return self._degree

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def knots(self) -> np.ndarray:
        """Knot vector actually used (periodic integer knots for a closed curve)."""
        return self._knots

    @property
    def n_ctrl(self) -> int:
        return self._points.shape[0]

    def __repr__(self) -> str:
        kind = "closed" if self._closed else "open"
        return f"NurbsCurve({kind}, degree={self._degree}, n_ctrl={self.n_ctrl})"

    # -- copies
    def with_weights(self, weights) -> NurbsCurve:
        """A new curve with other weights that shares this curve's basis cache."""
        c = NurbsCurve(
            self._points, weights, self._degree, self._closed, None if self._closed else self._knots
        )
        c._cache = self._cache
        return c

    def with_control_points(self, control_points) -> NurbsCurve:
        """A new curve with other control points (same count) sharing the basis cache."""
        c = NurbsCurve(
            control_points,
            self._weights,
            self._degree,
            self._closed,
            None if self._closed else self._knots,
        )
        if c._points.shape[0] != self.n_ctrl:
            raise ValueError("with_control_points needs the same number of control points")
        c._cache = self._cache
        return c

    # -- basis
    def _to_knot_param(self, u) -> tuple[np.ndarray, float]:
        u = np.atleast_1d(np.asarray(u, dtype=float)).reshape(-1)
        if not np.all(np.isfinite(u)):
            raise ValueError("parameters must be finite")
        if np.any(u < -1e-12) or np.any(u > 1 + 1e-12):
            raise ValueError("parameters must lie in [0, 1]")
        u = np.clip(u, 0.0, 1.0)
        lo, hi = _domain(self._knots, self._degree)
        if self._closed:
            u = np.mod(u, 1.0)  # u = 1 is u = 0
        return lo + u * (hi - lo), hi - lo

    def _fold(self, b: np.ndarray) -> np.ndarray:
        """Sum the columns of wrapped control points back onto the original ones."""
        if not self._closed:
            return b
        n = self.n_ctrl
        out = b[:, :n].copy()
        out[:, : self._degree] += b[:, n:]
        return out

    def basis_ders(self, u, order: int = 0) -> list[np.ndarray]:
        """Basis functions of the n control points and their u-derivatives (u in [0, 1]).

        Returns ``order + 1`` arrays ``(n_u, n)``, cached by parameter values.
        """
        u_arr = np.atleast_1d(np.asarray(u, dtype=float)).reshape(-1)
        key = (order, u_arr.tobytes())
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        x, span = self._to_knot_param(u_arr)
        ders = basis_derivatives(self._knots, self._degree, x, order)
        res = [self._fold(d) * span**k for k, d in enumerate(ders)]
        for r in res:
            r.setflags(write=False)
        if len(self._cache) > 64:
            self._cache.clear()
        self._cache[key] = res
        return res

    def basis(self, u) -> np.ndarray:
        """Basis matrix ``(n_u, n)`` of the control points at u in [0, 1] (cached)."""
        return self.basis_ders(u, 0)[0]

    # -- evaluation
    def evaluate(self, u) -> np.ndarray:
        """Curve points C(u), ``(n_u, d)``, for u in [0, 1]."""
        return rational_points(self.basis(u), self._weights, self._points)

    def derivative(self, u, order: int = 1) -> np.ndarray:
        """d^order C / du^order at u in [0, 1] (u normalised), ``(n_u, d)`` (A4.2)."""
        if order < 0:
            raise ValueError("order must be >= 0")
        if order == 0:
            return self.evaluate(u)
        return rational_derivatives(self.basis_ders(u, order), self._weights, self._points)[order]

    def weight_derivative(self, u, k: int) -> np.ndarray:
        """dC(u)/dw_k = N_k(u) / W(u) * (P_k - C(u)) (method.md 1.4), ``(n_u, d)``."""
        if not 0 <= k < self.n_ctrl:
            raise IndexError(f"control point index {k} out of range 0..{self.n_ctrl - 1}")
        b = self.basis(u)
        wsum = b @ self._weights
        c = rational_points(b, self._weights, self._points)
        return (b[:, k] / wsum)[:, None] * (self._points[k][None, :] - c)

    def sample(self, m: int) -> np.ndarray:
        """m points at uniform parameters (open: u_j = j/(m-1); closed: u_j = j/m)."""
        return self.evaluate(uniform_params(m, self._closed))


@lru_cache(maxsize=64)
def _uniform(m: int, closed: bool) -> np.ndarray:
    u = np.arange(m) / m if closed else np.linspace(0.0, 1.0, m)
    u.setflags(write=False)
    return u


def uniform_params(m: int, closed: bool = False) -> np.ndarray:
    """m uniform parameters in [0, 1] (closed curves exclude u = 1, which repeats u = 0)."""
    if m < 2:
        raise ValueError("need at least 2 samples")
    return _uniform(int(m), bool(closed))
