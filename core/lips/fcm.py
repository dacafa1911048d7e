"""Colour features and Liew's spatial fuzzy c-means (FCMS) lip segmentation (method.md §9).

* :func:`srgb_to_lab_luv`: sRGB (D65) -> CIE L*a*b* and L*u*v* (CIE 1976 formulas of method.md §9).
* :func:`lip_features`: per-pixel features ``(L*, a*, b*, u*, v*)`` with L* down-weighted.
* :class:`SpatialFCM`: FCMS with the 3x3 adaptive spatial dissimilarity of Liew, Leung & Lau
  (IEE Proc. VISP 147(2), 2000). The dissimilarity

      D_i(x) = (1/n) Σ_l [λ_l |x − v_i|² + (1 − λ_l) |x_l − v_i|²]

  expands exactly to ``D_i = |x̃ − v_i|² + r`` with the per-pixel constants
  ``x̃ = (1/n) Σ_l (λ_l x + (1 − λ_l) x_l)`` and ``r = (1/n) Σ_l (λ_l|x|² + (1 − λ_l)|x_l|²) − |x̃|²``,
  and the prototype update of method.md §9 is the u^m-weighted mean of x̃. So the neighbourhood
  work is done once per image and each iteration costs as much as plain FCM on ``x̃``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "srgb_to_lab_luv",
    "lip_features",
    "lip_features_balanced",
    "SpatialFCM",
    "neighbour_terms",
    "median_rows",
]


def median_rows(a: np.ndarray) -> np.ndarray:
    """The exact median of each row of ``a`` ``(k, n)`` (``np.median(a, axis=1)``, same values
    and dtype) by one single-index ``np.partition`` of a copy: for an even ``n`` the lower middle
    value is the largest of those the partition put below the upper one (a partition at two
    indices, as ``np.median`` does, costs about six times one on a mouth patch's values)."""
    n = a.shape[1]
    h = n // 2
    q = np.partition(a, h, axis=1)
    if n % 2:
        return q[:, h]
    return (q[:, :h].max(axis=1) + q[:, h]) / 2


# sRGB -> XYZ (D65), IEC 61966-2-1.
_M_RGB2XYZ = np.array(
    [
        [0.4124564, 0.3575761, 0.1804375],
        [0.2126729, 0.7151522, 0.0721750],
        [0.0193339, 0.1191920, 0.9503041],
    ]
)
# D65 white from its chromaticity (x, y) = (0.3127, 0.3290), Yn = 1 (as the colour package does)
_WHITE = np.array([0.3127 / 0.3290, 1.0, (1.0 - 0.3127 - 0.3290) / 0.3290])
_UN = 4 * _WHITE[0] / (_WHITE[0] + 15 * _WHITE[1] + 3 * _WHITE[2])
_VN = 9 * _WHITE[1] / (_WHITE[0] + 15 * _WHITE[1] + 3 * _WHITE[2])


def _srgb_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


# Linearisation table for uint8 input (the per-frame path never calls the power function).
_LIN_LUT = _srgb_linear(np.arange(256) / 255.0).astype(np.float32)


def _f(t: np.ndarray) -> np.ndarray:
    d = 6.0 / 29.0
    return np.where(t > d**3, np.cbrt(t), t / (3 * d * d) + 4.0 / 29.0)


def _lin_to_lab_luv(lin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CIE L*a*b* and L*u*v* (D65) of linear sRGB ``(..., 3)`` (R, G, B)."""
    xyz = lin @ _M_RGB2XYZ.T
    fx, fy, fz = (_f(xyz[..., k] / _WHITE[k]) for k in range(3))
    L = 116.0 * fy - 16.0
    lab = np.stack([L, 500.0 * (fx - fy), 200.0 * (fy - fz)], axis=-1)
    den = xyz[..., 0] + 15.0 * xyz[..., 1] + 3.0 * xyz[..., 2]
    safe = np.where(den > 1e-12, den, 1.0)
    up = np.where(den > 1e-12, 4.0 * xyz[..., 0] / safe, _UN)
    vp = np.where(den > 1e-12, 9.0 * xyz[..., 1] / safe, _VN)
    luv = np.stack([L, 13.0 * L * (up - _UN), 13.0 * L * (vp - _VN)], axis=-1)
    return lab, luv


def srgb_to_lab_luv(rgb) -> tuple[np.ndarray, np.ndarray]:
    """CIE L*a*b* and L*u*v* of sRGB colours under D65 (method.md §9).

    ``rgb``: ``(..., 3)`` floats in [0, 1] (R, G, B order) or ``uint8`` in [0, 255].
    Returns ``(lab, luv)``, each ``(..., 3)`` float64; L* in [0, 100].
    sRGB red (1, 0, 0) gives Luv (53.23, 175.06, 37.76).
    """
    a = np.asarray(rgb)
    lin = _LIN_LUT[a].astype(np.float64) if a.dtype == np.uint8 else _srgb_linear(a)
    return _lin_to_lab_luv(lin)


def lip_features(bgr: np.ndarray, l_weight: float = 0.5) -> np.ndarray:
    """Per-pixel colour features ``(h, w, 5)`` float32: ``(l_weight·L*, a*, b*, u*, v*)``.

    ``bgr``: ``(h, w, 3)`` uint8 (OpenCV order). L* is down-weighted for robustness to
    illumination (method.md §9); the four chroma features carry the lip/skin contrast.
    """
    rgb = bgr[..., ::-1]
    lab, luv = srgb_to_lab_luv(rgb)
    out = np.empty(bgr.shape[:2] + (5,), dtype=np.float32)
    out[..., 0] = l_weight * lab[..., 0]
    out[..., 1:3] = lab[..., 1:3]
    out[..., 3:5] = luv[..., 1:3]
    return out


#: Linear-RGB grey the reference skin is mapped to by :func:`lip_features_balanced`
#: (L* ≈ 66, a mid-tone: neither clipped nor dark).
BALANCE_GREY = 0.35


def lip_features_balanced(bgr: np.ndarray, ref_mask: np.ndarray, l_weight: float = 0.5):
    """Colour features of :func:`lip_features` after a skin-referenced white balance.

    A von Kries (diagonal) correction in linear RGB maps the median colour of the reference
    pixels ``ref_mask`` ``(h, w)`` bool (the skin around the mouth) to the neutral grey
    ``BALANCE_GREY``: skin becomes achromatic at a fixed lightness whatever the light's colour
    and level or the person's skin tone, and the lips keep their colour *relative to that skin*
    (the contrast the segmentation needs). Returns ``(x (h, w, 5) float32, ref_lab (3,))`` with
    ``ref_lab`` the CIE L*a*b* of the reference colour before balancing (for presence checks).
    """
    lin_bgr: np.ndarray[Any, np.dtype[np.float32]]  # the LUT is float32
    if bgr.dtype == np.uint8 and bgr.ndim == 3 and bgr.shape[2] == 3 and bgr.flags.c_contiguous:
        import cv2

        lin_bgr = np.asarray(cv2.LUT(bgr, _LIN_LUT), dtype=np.float32)  # (h, w, 3) B G R
    else:
        lin_bgr = _LIN_LUT[bgr]
    lin = lin_bgr[..., ::-1]  # R G B (a view)
    # the per-channel median, gathered from the contiguous B G R array (then put in R G B order)
    px = lin_bgr[ref_mask] if ref_mask.any() else lin_bgr.reshape(-1, 3)
    ref = median_rows(px.T)[::-1].astype(np.float64)
    ref = np.maximum(ref, 1e-4)
    # L*a*b* of the one reference colour (the arithmetic of _lin_to_lab_luv, on scalars)
    f = _f((ref @ _M_RGB2XYZ.T) / _WHITE)
    fx, fy, fz = float(f[0]), float(f[1]), float(f[2])
    ref_lab = np.array([116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)])
    gains = (BALANCE_GREY / ref).astype(np.float32)
    return _features_from_lin(np.minimum(lin * gains, 1.0), l_weight), ref_lab


#: ``_M_RGB2XYZ`` with a fourth row giving X + 15 Y + 3 Z (the denominator of u', v').
_M_RGB2XYZD = np.vstack([_M_RGB2XYZ, np.array([1.0, 15.0, 3.0]) @ _M_RGB2XYZ])
_WHITE_COL = _WHITE[:, None]


def _features_from_lin(lin: np.ndarray, l_weight: float) -> np.ndarray:
    """:func:`lip_features` of linear sRGB ``lin`` ``(h, w, 3)``: ``(h, w, 5)`` float32, the
    arithmetic of :func:`_lin_to_lab_luv` on channel-major rows (contiguous, one matrix
    product for X, Y, Z and the u'v' denominator), transposed once at the end."""
    h, w = lin.shape[:2]
    xyzd = _M_RGB2XYZD @ lin.reshape(-1, 3).T  # (4, N) float64: X, Y, Z, X + 15Y + 3Z
    f = _f(xyzd[:3] / _WHITE_COL)
    fx, fy, fz = f
    out = np.empty((5, h * w), dtype=np.float32)
    L = 116.0 * fy - 16.0
    np.multiply(L, l_weight, out=out[0])
    np.subtract(fx, fy, out=f[0])
    np.multiply(f[0], 500.0, out=out[1])
    np.subtract(fy, fz, out=f[2])
    np.multiply(f[2], 200.0, out=out[2])
    # u', v' (a black pixel has den ~ 0, and L* ~ 0 there, so u*, v* ~ 0 whatever u', v')
    inv = 1.0 / np.maximum(xyzd[3], 1e-12)
    L *= 13.0
    out[3] = L * (4.0 * xyzd[0] * inv - _UN)
    out[4] = L * (9.0 * xyzd[1] * inv - _VN)
    return np.ascontiguousarray(out.T).reshape(h, w, 5)


_SHIFTS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def _shift(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``out[r, s] = a[r + dy, s + dx]`` with edge replication (values at borders are masked)."""
    h, w = a.shape[:2]
    ys = np.clip(np.arange(h) + dy, 0, h - 1)
    xs = np.clip(np.arange(w) + dx, 0, w - 1)
    return a[ys][:, xs]


#: The 4 shifts s whose distances also give those of −s: (s, index of s, index of −s).
_PAIRS = [
    ((dy, dx), _SHIFTS.index((dy, dx)), _SHIFTS.index((-dy, -dx)))
    for dy, dx in [(0, 1), (1, -1), (1, 0), (1, 1)]
]

_VALID_CACHE: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.float32]] = {}


def _valid(h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.float32]:
    """``(valid (8, h, w), count (h, w), total)`` float32: 1 where neighbour l exists (method.md
    §9: at borders average over the neighbours that exist), the number that do per pixel and in
    all. Cached per shape."""
    key = (h, w)
    vc = _VALID_CACHE.get(key)
    if vc is None:
        v = np.zeros((8, h, w), np.float32)
        r = np.arange(h)[:, None]
        s = np.arange(w)[None, :]
        for k, (dy, dx) in enumerate(_SHIFTS):
            v[k] = (r + dy >= 0) & (r + dy < h) & (s + dx >= 0) & (s + dx < w)
        vc = _VALID_CACHE[key] = (v, v.sum(axis=0), v.sum())
    return vc


def neighbour_terms(x: np.ndarray, sigma_scale: float = 1.0):
    """The per-pixel constants of FCMS for features ``x`` ``(h, w, F)``.

    Returns ``(xt, r, lam_mean)``: ``xt`` ``(h*w, F)`` the adaptive neighbourhood feature x̃,
    ``r`` ``(h*w,)`` the additive dissimilarity term, ``lam_mean`` the mean λ (for diagnostics).
    λ_l = 1/(1 + exp(−(Δ_l − μ)/σ)) with μ the mean per-pixel average neighbour distance and
    σ = (Δ_95 − μ)/ln 4 (λ = 0.8 at the 95th percentile), as in method.md §9 / scfcm.
    ``sigma_scale = inf`` gives λ = 0.5 everywhere (neighbour-smoothed FCM).
    """
    h, w, F = x.shape
    x = np.asarray(x, dtype=np.float32)
    valid, cnt, nvalid = _valid(h, w)
    xp = np.empty((h + 2, w + 2, F), np.float32)  # edge-replicated copy (np.pad "edge")
    xp[1:-1, 1:-1] = x
    xp[0, 1:-1], xp[-1, 1:-1] = x[0], x[-1]
    xp[:, 0], xp[:, -1] = xp[:, 1], xp[:, -2]
    # Δ_l = |x_l − x|, from 4 shifts: the distance to neighbour −s is the one of the pixel
    # there to its neighbour +s (same squares, exactly)
    dist = np.empty((8, h, w), np.float32)
    E = np.empty((h + 2, w + 2), np.float32)
    for (dy, dx), lp, lm in _PAIRS:
        c0, c1 = max(0, -dx), w + 2 - max(0, dx)
        r1 = h + 2 - dy
        d = xp[dy:, c0 + dx : c1 + dx] - xp[:r1, c0:c1]
        e = E[:r1, c0:c1]
        np.einsum("hwf,hwf->hw", d, d, out=e)
        np.sqrt(e, out=e)
        dist[lp] = E[1 : h + 1, 1 : w + 1]
        dist[lm] = E[1 - dy : h + 1 - dy, 1 - dx : w + 1 - dx]
    avg = (dist * valid).sum(axis=0) / cnt
    mu = float(avg.mean())
    flat = avg.ravel()
    k95 = int(0.95 * (flat.size - 1))
    d95 = float(np.partition(flat, k95)[k95])
    if not np.isfinite(sigma_scale):
        lam = np.full_like(dist, 0.5)
    else:
        sigma = max((d95 - mu) / np.log(4.0), 1e-6) * sigma_scale
        lam = dist - mu  # 1/(1 + exp(−(Δ − μ)/σ)), in place
        np.negative(lam, out=lam)
        lam /= np.float32(sigma)
        np.exp(lam, out=lam)
        lam += 1.0
        np.divide(1.0, lam, out=lam)
    lam *= valid
    oml = valid - lam  # (1 − λ_l) for the neighbours that exist
    lsum = lam.sum(axis=0)
    # Σ_l (1 − λ_l) x_l and Σ_l (1 − λ_l)|x_l|² in one pass: |x|² is carried as an extra
    # channel of the padded image, feature-major (long inner loops)
    xpF = np.empty((F + 1, h + 2, w + 2), np.float32)
    xpF[:F] = xp.transpose(2, 0, 1)
    np.einsum("hwf,hwf->hw", xp, xp, out=xpF[F])  # |x|² of the padded image
    acc = oml[0] * xpF[:, :h, :w]
    tmp = np.empty_like(acc)
    for k, (dy, dx) in enumerate(_SHIFTS[1:], 1):
        np.multiply(oml[k], xpF[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w], out=tmp)
        acc += tmp
    acc += lsum * xpF[:, 1:-1, 1:-1]
    acc /= cnt
    xt = np.ascontiguousarray(acc[:F].transpose(1, 2, 0))
    r = np.maximum(acc[F] - np.einsum("hwf,hwf->hw", xt, xt), 0.0)
    return (
        xt.reshape(-1, F).astype(np.float64),
        r.reshape(-1).astype(np.float64),
        float(lam.sum() / nvalid),
    )


class SpatialFCM:
    """Spatial fuzzy c-means (method.md §9) on an image of features.

    ``fit(x, v0=None)`` with ``x`` ``(h, w, F)``; ``v0`` ``(c, F)`` initial prototypes (a warm
    start from the previous frame), else a deterministic spread along the first principal axis.
    Returns ``(u, v, n_iter)``: memberships ``(c, h, w)`` (sum to 1), prototypes ``(c, F)``.
    Stops when ``max|Δu| < tol`` or after ``max_iter`` iterations. Fuzzifier ``m`` (default 2).
    """

    def __init__(
        self,
        c: int = 2,
        m: float = 2.0,
        tol: float = 5e-3,
        max_iter: int = 100,
        sigma_scale: float = 1.0,
    ):
        if c < 2 or m <= 1.0:
            raise ValueError("SpatialFCM needs c >= 2 and m > 1")
        self.c, self.m, self.tol, self.max_iter = int(c), float(m), float(tol), int(max_iter)
        self.sigma_scale = sigma_scale

    def init_prototypes(self, xt: np.ndarray) -> np.ndarray:
        mean = xt.mean(axis=0)
        d = xt - mean
        cov = d.T @ d / max(len(xt) - 1, 1)
        evals, evecs = np.linalg.eigh(cov)
        axis = evecs[:, -1] * np.sqrt(max(evals[-1], 1e-12))
        t = np.linspace(-1.5, 1.5, self.c)
        return mean[None, :] + t[:, None] * axis[None, :]

    def memberships(self, xt: np.ndarray, r: np.ndarray, v: np.ndarray, aug=None) -> np.ndarray:
        """``u`` ``(c, N)`` from the dissimilarities D_i = |x̃ − v_i|² + r (method.md §9).
        ``aug`` = :meth:`_augmented` of ``(xt, r)`` may be given (it is once per image)."""
        return self._memberships(v, self._augmented(xt, r) if aug is None else aug)

    @staticmethod
    def _augmented(xt: np.ndarray, r: np.ndarray) -> np.ndarray:
        """``(F + 2, N)``: the rows of x̃ᵀ, a row of ones and |x̃|² + r, so that the
        dissimilarities of all prototypes are one matrix product (:meth:`_memberships`)."""
        N, F = xt.shape
        aug = np.empty((F + 2, N))
        aug[:F] = xt.T
        aug[F] = 1.0
        np.einsum("nf,nf->n", xt, xt, out=aug[F + 1])
        aug[F + 1] += r
        return aug

    def _memberships(self, v: np.ndarray, aug: np.ndarray) -> np.ndarray:
        # D = |x̃ − v|² + r = −2 v·x̃ + |v|² + (|x̃|² + r): one (c, F + 2) @ (F + 2, N) product
        # instead of a (c, N, F) array
        c, F = v.shape
        k = np.empty((c, F + 2))
        np.multiply(v, -2.0, out=k[:, :F])
        np.einsum("cf,cf->c", v, v, out=k[:, F])
        k[:, F + 1] = 1.0
        d = k @ aug  # (c, N)
        np.maximum(d, 1e-9, out=d)
        if self.m == 2.0:
            np.divide(1.0, d, out=d)
        else:
            d **= -1.0 / (self.m - 1.0)
        d /= d.sum(axis=0, keepdims=True)
        return d

    def fit_terms(self, xt: np.ndarray, r: np.ndarray, v0=None, max_iter=None):
        v = self.init_prototypes(xt) if v0 is None else np.array(v0, dtype=np.float64)
        aug = self._augmented(xt, r)
        F = xt.shape[1]
        # x̃ with a column of ones: one product gives the u^m-weighted sums and the weights
        xt1 = aug[: F + 1].T
        u = self._memberships(v, aug)
        it = 0
        for it in range(1, (max_iter or self.max_iter) + 1):  # noqa: B007 - the count is returned
            um = u * u if self.m == 2.0 else u**self.m
            s = um @ xt1  # (c, F + 1)
            v = s[:, :F] / np.maximum(s[:, F:], 1e-12)
            un = self._memberships(v, aug)
            np.subtract(un, u, out=u)
            np.abs(u, out=u)
            du = float(u.max())
            u = un
            if du < self.tol:
                break
        return u, v, it

    def fit(self, x: np.ndarray, v0=None, max_iter=None):
        h, w, _ = x.shape
        xt, r, _ = neighbour_terms(x, self.sigma_scale)
        u, v, it = self.fit_terms(xt, r, v0, max_iter)
        return u.reshape(self.c, h, w), v, it
