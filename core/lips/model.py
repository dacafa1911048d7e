"""Liew's two-curve geometric lip model and its fast fitting to a lip-probability map (method.md §8).

Model (method.md §8.2), in a local frame with the origin at the mouth centre (midpoint of the
corners), ξ along the corner line, y up::

    upper: y_u(ξ) =  h1 · [1 − ((|ξ| − x_off)/(w − x_off))²]_+^(1/δ)   (peak h1 at |ξ| = x_off)
    lower: y_l(ξ) = −h2 · [1 − (ξ/w)²]_+^(1/δ)
    points (x, y) = (ξ + s·y, y);  image [X, Y] = [x_c, y_c] + Rot(θ)·[x, −y]  (image y down)

Fitting (:func:`fit_lip_map`) is analytic rather than a general optimiser: the outer boundary of
the lip region is read per column of the (rotation-normalised) probability map at the p = 0.5
crossing with sub-pixel interpolation; the corners give the centre, angle and w; the shear of
the upper against the lower boundary gives s; for each (δ, x_off) of a small fixed grid the
heights h1, h2 are the closed-form weighted least-squares solutions, and the grid point with the
least residual wins. This maximises the region likelihood of method.md §8.3 up to the boundary
discretisation and costs well under a millisecond. The inner opening (gap) is the run of
non-lip pixels between the lips along the corner-line normal at the centre.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = [
    "LipParams",
    "upper_curve",
    "lower_curve",
    "model_contour",
    "render_lip_mask",
    "fit_lip_map",
    "refine_region",
    "region_indicator",
    "DELTA_GRID",
    "XOFF_GRID",
]


@dataclass
class LipParams:
    """Fitted lip model, all lengths in the units of the map it was fitted on (pixels).

    ``center`` (x, y) midpoint of the corners (y down); ``angle`` radians of the corner line
    (image x axis = 0, positive turns x toward +y); ``w`` half-width; ``h1`` peak of the upper
    lip above the corner line; ``h1_mid`` upper-lip height at the centre line; ``h2`` depth of
    the lower lip; ``x_off`` Cupid's-bow offset; ``delta`` shape exponent; ``skew`` shear s;
    ``gap`` inner opening; ``gap_center`` signed height (up) of the middle of the opening above
    the corner line; ``inner_w`` half-width of the opening; ``score`` fit quality in [0, 1].
    """

    center: tuple[float, float]
    angle: float
    w: float
    h1: float
    h1_mid: float
    h2: float
    x_off: float
    delta: float
    skew: float
    gap: float
    gap_center: float
    inner_w: float
    score: float


def upper_curve(xi, w, h1, x_off, delta) -> np.ndarray:
    """Upper-lip height y_u(ξ) (method.md §8.2); ``xi`` any shape; returns the same shape."""
    xi = np.asarray(xi, dtype=np.float64)
    den = max(w - x_off, 1e-9)
    t = 1.0 - ((np.abs(xi) - x_off) / den) ** 2
    t = np.where(np.abs(xi) <= w, np.maximum(t, 0.0), 0.0)
    return h1 * t ** (1.0 / delta)


def lower_curve(xi, w, h2, delta) -> np.ndarray:
    """Lower-lip height y_l(ξ) = −h2 [1 − (ξ/w)²]_+^{1/δ} (negative: below the corner line)."""
    xi = np.asarray(xi, dtype=np.float64)
    t = np.maximum(1.0 - (xi / max(w, 1e-9)) ** 2, 0.0)
    return -h2 * t ** (1.0 / delta)


def _to_image(x, y, center, angle):
    c, s = np.cos(angle), np.sin(angle)
    # image = centre + Rot(θ)·[x, −y]
    X = center[0] + c * x + s * y
    Y = center[1] + s * x - c * y
    return np.stack([X, Y], axis=-1)


def model_contour(center, angle, w, h1, h2, x_off, delta, skew=0.0, n: int = 24):
    """Outer contour ``(2n, 2)`` in image coordinates: upper curve from the image-left corner to
    the right one, then the lower curve back (clockwise as seen in the image)."""
    xi = np.linspace(-w, w, n)
    yu = upper_curve(xi, w, h1, x_off, delta)
    yl = lower_curve(xi[::-1], w, h2, delta)
    x = np.concatenate([xi + skew * yu, xi[::-1] + skew * yl])
    y = np.concatenate([yu, yl])
    return _to_image(x, y, center, angle)


def inner_contour(center, angle, inner_w, gap, gap_center, delta=2.0, skew=0.0, n: int = 16):
    """Inner (opening) contour ``(2n, 2)`` in image coordinates; a degenerate line when closed."""
    xi = np.linspace(-inner_w, inner_w, n)
    t = np.maximum(1.0 - (xi / max(inner_w, 1e-9)) ** 2, 0.0) ** (1.0 / max(delta, 1.0))
    yu = gap_center + 0.5 * gap * t
    yl = (gap_center - 0.5 * gap * t)[::-1]
    x = np.concatenate([xi + skew * yu, xi[::-1] + skew * yl])
    y = np.concatenate([yu, yl])
    return _to_image(x, y, center, angle)


def render_lip_mask(
    shape,
    center,
    angle,
    w,
    h1,
    h2,
    x_off,
    delta,
    skew=0.0,
    gap=0.0,
    gap_center=0.0,
    inner_w=None,
    supersample: int = 4,
) -> np.ndarray:
    """Area-fraction image ``shape`` (h, w) float64 in [0, 1] of the lip region (outer minus
    inner), by supersampling. For synthetic tests."""
    H, W = shape
    ss = supersample
    ys, xs = np.mgrid[0 : H * ss, 0 : W * ss]
    X = (xs + 0.5) / ss - 0.5
    Y = (ys + 0.5) / ss - 0.5
    c, s = np.cos(angle), np.sin(angle)
    dx, dy = X - center[0], Y - center[1]
    x = c * dx + s * dy  # inverse of image = centre + Rot(θ)[x, −y]
    y = s * dx - c * dy
    xi = x - skew * y
    inside = (
        (y <= upper_curve(xi, w, h1, x_off, delta))
        & (y >= lower_curve(xi, w, h2, delta))
        & (np.abs(xi) <= w)
    )
    if gap > 0:
        iw = w * 0.8 if inner_w is None else inner_w
        t = np.maximum(1.0 - (xi / iw) ** 2, 0.0) ** (1.0 / delta)
        hole = (
            (np.abs(xi) < iw) & (y < gap_center + 0.5 * gap * t) & (y > gap_center - 0.5 * gap * t)
        )
        inside &= ~hole
    return inside.reshape(H, ss, W, ss).mean(axis=(1, 3))


#: Shape-exponent grid (method.md §8.3: 1 ≤ δ ≤ 3) and Cupid's-bow offset grid (fraction of w,
#: 0 ≤ x_off < w/2).
DELTA_GRID = np.array([1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0])
XOFF_GRID = np.array([0.0, 0.06, 0.12, 0.18, 0.24, 0.30, 0.36, 0.42])
_INV_DELTA = 1.0 / DELTA_GRID[:, None, None]  # (nd, 1, 1)


def _crossing_top(p: np.ndarray, idx: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Sub-pixel row of the 0.5 crossing just above row ``idx`` in each column."""
    i1 = idx
    i0 = np.maximum(idx - 1, 0)
    p1 = p[i1, cols]
    p0 = np.where(idx > 0, p[i0, cols], 0.0)
    den = np.maximum(p1 - p0, 1e-6)
    f = np.minimum(np.maximum((p1 - 0.5) / den, 0.0), 1.0)
    return i1 - f


def _crossing_bottom(p: np.ndarray, idx: np.ndarray, cols: np.ndarray) -> np.ndarray:
    H = p.shape[0]
    i1 = idx
    i2 = np.minimum(idx + 1, H - 1)
    p1 = p[i1, cols]
    p2 = np.where(idx < H - 1, p[i2, cols], 0.0)
    den = np.maximum(p1 - p2, 1e-6)
    f = np.minimum(np.maximum((p1 - 0.5) / den, 0.0), 1.0)
    return i1 + f


def fit_lip_map(
    p: np.ndarray, mask: np.ndarray, min_cols: int = 5, corners=None, lip_cols=None
) -> LipParams | None:
    """Fit the model to a lip-probability map ``p`` ``(H, W)`` in [0, 1] whose corner line is
    roughly horizontal; ``mask`` ``(H, W)`` bool: the lip pixels to use (the connected lip
    region, p > 0.5). ``corners``: optional ``(x_left, y_left, x_right, y_right)`` mouth corners
    found by another cue (the dark commissure line); by default the ends of the lip region. Returns
    :class:`LipParams` in the map's pixel units, or None when there are fewer than
    ``min_cols`` lip columns. ``lip_cols``: optionally ``(cols, top, bottom)`` of ``mask``
    already found (the columns holding lip pixels, the first and last lip row in each).
    """
    H, W = p.shape
    if lip_cols is None:
        cols = np.nonzero(mask.any(axis=0))[0]
        m = mask[:, cols]
        top_i = np.argmax(m, axis=0)
        bot_i = H - 1 - np.argmax(m[::-1], axis=0)
    else:
        cols, top_i, bot_i = lip_cols
    if len(cols) < min_cols:
        return None
    yt = _crossing_top(p, top_i, cols)  # image rows (down)
    yb = _crossing_bottom(p, bot_i, cols)
    xl_c, xr_c = cols[0], cols[-1]
    # Sub-pixel horizontal extent from the 0.5 crossing of the column maxima.
    cml = (p[:, xl_c] * mask[:, xl_c]).max()  # lip-pixel maxima of the end columns
    cmr = (p[:, xr_c] * mask[:, xr_c]).max()
    pl = p[:, xl_c - 1].max() if xl_c > 0 else 0.0
    pr = p[:, xr_c + 1].max() if xr_c < W - 1 else 0.0
    fl = min(max((cml - 0.5) / max(cml - min(pl, 0.5), 1e-6), 0.0), 1.0)
    fr = min(max((cmr - 0.5) / max(cmr - min(pr, 0.5), 1e-6), 0.0), 1.0)
    xl = xl_c - fl
    xr = xr_c + fr
    corner_ys = None
    if corners is not None:
        xl, xr = min(xl, float(corners[0])), max(xr, float(corners[2]))
        corner_ys = (float(corners[1]), float(corners[3]))
    # Corner heights: the middle of the lip column near each end (2 outermost columns).
    k = min(2, len(cols))
    yl_c = 0.5 * (yt[:k] + yb[:k]).mean()
    yr_c = 0.5 * (yt[-k:] + yb[-k:]).mean()
    if corner_ys is not None:
        yl_c, yr_c = corner_ys
    cx, cy = 0.5 * (xl + xr), 0.5 * (yl_c + yr_c)
    ang = np.arctan2(yr_c - yl_c, xr - xl)
    w = 0.5 * np.hypot(xr - xl, yr_c - yl_c)
    if w < 2.0:
        return None
    c, s = np.cos(ang), np.sin(ang)
    # Local coordinates (x along the corner line, y up) of the boundary points.
    dx = cols - cx
    ut_x = c * dx + s * (yt - cy)
    ut_y = s * dx - c * (yt - cy)
    ub_x = c * dx + s * (yb - cy)
    ub_y = s * dx - c * (yb - cy)
    up_w = np.maximum(ut_y, 0.0)
    lo_w = np.maximum(-ub_y, 0.0)
    # Skewness: the shear x = ξ + s·y moves the centroid of each lip by s·(its mean height).
    sw_u, sw_l = up_w.sum(), lo_w.sum()
    skew = 0.0
    if sw_u > 1e-6 and sw_l > 1e-6:
        mxu = (ut_x * up_w).sum() / sw_u
        mxl = (ub_x * lo_w).sum() / sw_l
        myu = (ut_y * up_w).sum() / sw_u
        myl = (ub_y * lo_w).sum() / sw_l
        if myu - myl > 1e-6:
            # area centroid height is half the height-weighted mean height
            skew = float(min(max(2.0 * (mxu - mxl) / (myu - myl), -0.5), 0.5))
    xi_u = ut_x - skew * ut_y
    xi_l = ub_x - skew * ub_y
    yu = np.maximum(ut_y, 0.0)
    yl = np.maximum(-ub_y, 0.0)
    # Closed-form heights on the (δ, x_off) grid: y = h·g(ξ) ⇒ h = Σ g y / Σ g².
    inv_d = _INV_DELTA
    xo = XOFF_GRID[None, :, None] * w
    au = np.abs(np.minimum(np.maximum(xi_u, -w), w))[None, None, :]
    gu = np.maximum(1.0 - ((au - xo) / (w - xo)) ** 2, 0.0) ** inv_d  # (nd, nx, n)
    h1g = (gu * yu).sum(-1) / np.maximum((gu * gu).sum(-1), 1e-9)
    ru = ((h1g[..., None] * gu - yu) ** 2).sum(-1)  # (nd, nx)
    tl = (
        np.maximum(1.0 - (np.minimum(np.maximum(xi_l, -w), w) / w) ** 2, 0.0)[None, :]
        ** inv_d[:, 0]
    )
    h2g = (tl * yl).sum(-1) / np.maximum((tl * tl).sum(-1), 1e-9)
    rl = ((h2g[:, None] * tl - yl) ** 2).sum(-1)  # (nd,)
    tot = ru + rl[:, None]
    di, xj = np.unravel_index(int(np.argmin(tot)), tot.shape)
    delta = float(DELTA_GRID[di])
    x_off = float(XOFF_GRID[xj] * w)
    h1 = float(max(h1g[di, xj], 0.0))
    h2 = float(max(h2g[di], 0.0))
    h1_mid = float(upper_curve(0.0, w, h1, x_off, delta))
    rms = float(np.sqrt(tot[di, xj] / (2 * len(cols))))
    # Inner opening: the longest non-lip run inside the outer boundary, central columns
    # (all columns at once: runs of p < 0.5 between the top and bottom lip rows).
    central = np.abs(xi_u) <= 0.25 * w
    n_c = len(cols)
    use = (bot_i - top_i) >= 2  # (n,) columns with room
    rows = np.arange(H)[:, None]
    seg = (p[:, cols] < 0.5) & (rows >= top_i) & (rows <= bot_i) & use
    z = np.zeros((n_c, H + 2), np.int8)
    z[:, 1:-1] = seg.T
    d = np.diff(z, axis=1)  # (n, H + 1)
    jc, st = np.nonzero(d == 1)  # runs in column order, then row order: [st, en)
    en = np.nonzero(d == -1)[1]
    has = np.zeros(n_c, bool)
    has[jc] = True
    gaps_l, gcs_l = [], []
    empty_c = use & ~has & central
    if empty_c.any():
        gaps_l.append(np.zeros(int(empty_c.sum())))
        gcs_l.append(0.5 * (ut_y[empty_c] + ub_y[empty_c]))
    inner_cols = np.nonzero(has)[0]
    if len(jc):
        L = en - st
        lmax = np.zeros(n_c, L.dtype)
        np.maximum.at(lmax, jc, L)
        first = np.nonzero(L == lmax[jc])[0]
        first = first[np.unique(jc[first], return_index=True)[1]]  # first longest run
        jr, a0, a1 = jc[first], st[first], en[first] - 1  # first and last non-lip rows
        cc = cols[jr]
        # sub-pixel: crossing above a0 and below a1
        # (rows clamped: a run touching the patch edge must not wrap or run off it)
        pa, pb = p[np.maximum(a0 - 1, 0), cc], p[a0, cc]
        ya = a0 - 1 + np.minimum(np.maximum((pa - 0.5) / np.maximum(pa - pb, 1e-6), 0), 1)
        pc, pd = p[a1, cc], p[np.minimum(a1 + 1, H - 1), cc]
        yb2 = a1 + np.minimum(np.maximum((0.5 - pc) / np.maximum(pd - pc, 1e-6), 0), 1)
        g = np.maximum(yb2 - ya, 0.0)
        cen = central[jr]
        gaps_l.append(g[cen] * abs(c))  # along the corner-line normal
        ymid = 0.5 * (ya[cen] + yb2[cen])
        gcs_l.append(s * dx[jr[cen]] - c * (ymid - cy))
    gaps = np.concatenate(gaps_l) if gaps_l else np.zeros(0)
    gcs = np.concatenate(gcs_l) if gcs_l else np.zeros(0)
    gap = float(np.median(gaps)) if gaps.size else 0.0
    gap_center = float(np.median(gcs)) if gcs.size else 0.0
    if inner_cols.size:
        xi_in = xi_u[inner_cols]
        inner_w = float(min(max(np.abs(xi_in).max(), 0.3 * w), w))
    else:
        inner_w = 0.8 * w
    if gap <= 0.0:
        inner_w = 0.8 * w
    score = float(min(max(1.0 - rms / max(0.25 * (h1 + h2), 1.0), 0.0), 1.0))
    return LipParams(
        center=(float(cx), float(cy)),
        angle=float(ang),
        w=float(w),
        h1=h1,
        h1_mid=h1_mid,
        h2=h2,
        x_off=x_off,
        delta=delta,
        skew=float(skew),
        gap=gap,
        gap_center=gap_center,
        inner_w=inner_w,
        score=score,
    )


# ---------------------------------------------------------------------------------------------
# Region fit (method.md §8.3)

#: Parameters refined by :func:`refine_region`, in this order.
REGION_PARAMS = ("cx", "cy", "w", "h1", "h2", "gap", "gap_center", "inner_w")


def _band(d: np.ndarray, tau: float) -> np.ndarray:
    """Logistic CDF of the vertical pixel footprint (soft step) of signed distances ``d`` px."""
    return 1.0 / (1.0 + np.exp(-d / tau))


def region_indicator(
    q: np.ndarray,
    X: np.ndarray,
    Y: np.ndarray,
    angle: float,
    x_off_f: float,
    delta: float,
    skew: float,
    tau: float,
) -> np.ndarray:
    """Soft lip indicator χ ∈ [0, 1] of the pixels ``(X, Y)`` (any shape, patch px, y down) for
    region parameters ``q`` = (cx, cy, w, h1, h2, gap, gap_center, inner_w) (REGION_PARAMS), the
    corner-line angle (radians), the Cupid's-bow offset as a fraction of w, δ and s.

    χ = [F(y_u − y) − F(y_l − y)] · (1 − [F(y_hu − y) − F(y_hl − y)]): the area fraction of a
    pixel with a logistic vertical footprint of scale ``tau`` px lying between the two outer
    curves (method.md §8.2) and outside the inner opening (same δ, half-width inner_w, height gap
    centred gap_center above the corner line). Smooth in q, so the region cost is too.
    """
    cx, cy, w, h1, h2, g, gc, iw = q
    c, s = np.cos(angle), np.sin(angle)
    dx, dy = X - cx, Y - cy
    x = c * dx + s * dy
    y = s * dx - c * dy  # up
    xi = x - skew * y
    w = max(w, 1e-3)
    xo = x_off_f * w
    inv_d = 1.0 / delta
    tu = np.maximum(1.0 - ((np.abs(xi) - xo) / (w - xo)) ** 2, 0.0)
    tu = np.where(np.abs(xi) <= w, tu, 0.0)
    tl = np.maximum(1.0 - (xi / w) ** 2, 0.0)
    yu = h1 * tu**inv_d
    yl = -h2 * tl**inv_d
    chi = _band(yu - y, tau) - _band(yl - y, tau)
    if g > 1e-3:
        th = np.maximum(1.0 - (xi / max(iw, 1e-3)) ** 2, 0.0) ** inv_d
        hh = 0.5 * g * th
        hole = _band(gc + hh - y, tau) - _band(gc - hh - y, tau)
        chi = chi * (1.0 - hole)
    return chi


def region_indicator_jac(
    q: np.ndarray,
    X: np.ndarray,
    Y: np.ndarray,
    angle: float,
    x_off_f: float,
    delta: float,
    skew: float,
    tau: float,
):
    """:func:`region_indicator` and its analytic Jacobian: ``(chi (N,), J (N, 8))`` for flat
    pixel coordinates ``X, Y`` ``(N,)``; the columns follow :data:`REGION_PARAMS`."""
    cx, cy, w, h1, h2, g, gc, iw = q
    c, s = np.cos(angle), np.sin(angle)
    dx, dy = X - cx, Y - cy
    x = c * dx + s * dy
    y = s * dx - c * dy
    xi = x - skew * y
    w = max(w, 1e-3)
    iw = max(iw, 1e-3)
    f = x_off_f
    inv_d = 1.0 / delta
    ax = np.abs(xi)
    sg = np.sign(xi)
    # d(xi)/d(cx), d(xi)/d(cy); d(y)/d(cx), d(y)/d(cy)
    xi_cx, xi_cy = -c + skew * s, -s - skew * c
    y_cx, y_cy = -s, c
    a = (ax / w - f) / (1.0 - f)
    tu = 1.0 - a * a
    inu = (tu > 0) & (ax <= w)
    tu = np.where(inu, tu, 0.0)
    tuc = np.maximum(tu, 1e-3)
    pu = tu**inv_d
    dpu = np.where(inu, inv_d * tuc ** (inv_d - 1.0), 0.0)  # d(pu)/d(tu)
    tu_xi = -2.0 * a * sg / (w * (1.0 - f))
    tu_w = 2.0 * a * ax / (w * w * (1.0 - f))
    tl = 1.0 - (xi / w) ** 2
    inl = tl > 0
    tl = np.where(inl, tl, 0.0)
    pl = tl**inv_d
    dpl = np.where(inl, inv_d * np.maximum(tl, 1e-3) ** (inv_d - 1.0), 0.0)
    tl_xi = -2.0 * xi / (w * w)
    tl_w = 2.0 * xi * xi / (w * w * w)
    yu = h1 * pu
    yl = -h2 * pl
    Fu = _band(yu - y, tau)
    Fl = _band(yl - y, tau)
    dFu = Fu * (1.0 - Fu) / tau
    dFl = Fl * (1.0 - Fl) / tau
    chi_o = Fu - Fl
    yu_xi = h1 * dpu * tu_xi
    yl_xi = -h2 * dpl * tl_xi
    N = X.shape[0]
    Jo = np.zeros((N, 8))
    Jo[:, 0] = dFu * (yu_xi * xi_cx - y_cx) - dFl * (yl_xi * xi_cx - y_cx)
    Jo[:, 1] = dFu * (yu_xi * xi_cy - y_cy) - dFl * (yl_xi * xi_cy - y_cy)
    Jo[:, 2] = dFu * (h1 * dpu * tu_w) - dFl * (-h2 * dpl * tl_w)
    Jo[:, 3] = dFu * pu
    Jo[:, 4] = dFl * pl
    if g <= 1e-3:
        # opening closed: only its growth matters (d chi / d gap at gap = 0)
        th = np.maximum(1.0 - (xi / iw) ** 2, 0.0)
        ph = th**inv_d
        Fh = _band(gc - y, tau)
        Jo[:, 5] = -chi_o * (Fh * (1.0 - Fh) / tau) * ph
        return chi_o, Jo
    th = 1.0 - (xi / iw) ** 2
    inh = th > 0
    th = np.where(inh, th, 0.0)
    ph = th**inv_d
    dph = np.where(inh, inv_d * np.maximum(th, 1e-3) ** (inv_d - 1.0), 0.0)
    hh = 0.5 * g * ph
    Ea = _band(gc + hh - y, tau)
    Eb = _band(gc - hh - y, tau)
    dEa = Ea * (1.0 - Ea) / tau
    dEb = Eb * (1.0 - Eb) / tau
    hole = Ea - Eb
    hh_xi = 0.5 * g * dph * (-2.0 * xi / (iw * iw))
    hh_iw = 0.5 * g * dph * (2.0 * xi * xi / (iw * iw * iw))
    Jh = np.zeros((N, 8))
    Jh[:, 0] = dEa * (hh_xi * xi_cx - y_cx) - dEb * (-hh_xi * xi_cx - y_cx)
    Jh[:, 1] = dEa * (hh_xi * xi_cy - y_cy) - dEb * (-hh_xi * xi_cy - y_cy)
    Jh[:, 5] = (dEa + dEb) * 0.5 * ph
    Jh[:, 6] = dEa - dEb
    Jh[:, 7] = (dEa + dEb) * hh_iw
    keep = 1.0 - hole
    J = Jo * keep[:, None] - Jh * chi_o[:, None]
    return chi_o * keep, J


class _HoleTerms:
    """The opening's soft indicator on the pixels inside the outer contour, at one footprint
    scale ``tau`` (:func:`_refine_hole`): χ = χ_o · (1 − [F(gc + hh − y) − F(gc − hh − y)])
    with hh = ½ g · max(1 − (ξ/iw)², 0)^(1/δ) and F the logistic of scale tau, and its
    Jacobian in (gap, gap_center, inner_w). The per-pixel constants (ξ², y/tau, χ_o) are made
    once per scale; each evaluation is then a handful of whole-array operations."""

    def __init__(self, xi, y, chi_o, wt, b, delta, tau):
        self.xi = xi
        self.x2 = xi * xi
        self.yt = y / tau
        self.co = chi_o
        self.wt = wt
        self.b = b
        self.inv_d = 1.0 / delta
        self.tau = tau

    def chi(self, q):
        """χ at ``q`` and the state its Jacobian needs (:meth:`jac`)."""
        g, gc, iw = q[5], q[6], max(q[7], 1e-3)
        th = self.xi / iw  # (the arithmetic of region_indicator: the opening's ends exact)
        np.square(th, out=th)
        np.subtract(1.0, th, out=th)
        np.maximum(th, 0.0, out=th)
        ph = th**self.inv_d
        # both logistic bands in one pass: E = 1 / (1 + exp((y − gc ∓ hh) / tau))
        hht = ph * (0.5 * g / self.tau)
        c0 = self.yt - gc / self.tau
        E = np.empty((2, th.shape[0]))
        np.subtract(c0, hht, out=E[0])
        np.add(c0, hht, out=E[1])
        np.exp(E, out=E)
        E += 1.0
        np.divide(1.0, E, out=E)
        hole = E[0] - E[1]
        np.subtract(1.0, hole, out=hole)
        hole *= self.co
        return hole, (g, iw, th, ph, E)

    def jac(self, state) -> np.ndarray:
        """The ``(3, N)`` Jacobian rows (gap, gap_center, inner_w) at :meth:`chi`'s state."""
        g, iw, th, ph, E = state
        dE = E * (1.0 - E)  # tau x the logistic's derivative
        J = np.empty((3, th.shape[0]))
        t = dE[0] + dE[1]
        t *= self.co * (-0.5 / self.tau)
        np.multiply(t, ph, out=J[0])
        np.subtract(dE[1], dE[0], out=J[1])
        J[1] *= self.co
        J[1] *= 1.0 / self.tau
        # d ph / d th, with th held off 0 where the opening's curve ends
        inv_d = self.inv_d
        dph = np.maximum(th, 1e-3) ** (inv_d - 1.0)
        dph[th <= 0.0] = 0.0
        np.multiply(t, dph, out=J[2])
        J[2] *= self.x2
        J[2] *= g * inv_d * 2.0 / (iw * iw * iw)
        return J


def _solve_small(A: np.ndarray, b: np.ndarray):
    """``np.linalg.solve(A, b)``, or None for a singular system. (A private NumPy gufunc would
    save ~20 us a call; the public API is kept so a NumPy upgrade cannot break the tracker.)"""
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return None


def _clamp_q(q: np.ndarray) -> np.ndarray:
    q = q.copy()
    q[2] = max(q[2], 2.0)
    q[3] = max(q[3], 0.3)
    q[4] = max(q[4], 0.3)
    q[5] = min(max(q[5], 0.0), q[3] + q[4])
    q[7] = min(max(q[7], 0.2 * q[2]), q[2])
    # the opening stays between the outer curves
    q[6] = min(max(q[6], -q[4] + 0.5 * q[5]), q[3] - 0.5 * q[5])
    return q


def refine_region(
    p: np.ndarray,
    init: LipParams,
    n_iter: int = 4,
    taus=(1.0, 0.6, 0.4, 0.4),
    eps: float = 0.02,
    support: np.ndarray | None = None,
    free=None,
) -> LipParams:
    """Refine a fit by minimising the region cost of method.md §8.3 on the probability map ``p``
    ``(H, W)``: E(Θ) = −Σ_in log p − Σ_out log(1 − p).

    For a binary inside-indicator χ, E equals (up to a constant) Σ |ℓ|·(χ − b)² with
    ℓ = log(p/(1 − p)) and b = [p > 0.5]; with the soft indicator of :func:`region_indicator`
    this is a smooth weighted least-squares problem, solved by damped Gauss–Newton steps
    (Jacobian by central differences; the footprint scale ``taus`` shrinks per iteration for a
    wide capture range first, then precision). ``support`` ``(H, W)`` bool optionally restricts
    the pixels counted (the neighbourhood of the lip region). Refines (cx, cy, w, h1, h2, gap,
    gap_center, inner_w) — :data:`REGION_PARAMS` — with the angle, δ, x_off/w and skew of
    ``init`` kept; ``free`` (indices into REGION_PARAMS) limits the refined ones. Returns a new :class:`LipParams` (same units as ``p``).
    """
    H, W = p.shape
    # pixels counted: a box around the initial contour with room for the fit to move
    # (outside it χ stays 0 and the cost does not depend on Θ)
    cx0, cy0 = init.center
    mx_ = 0.35 * init.w + 2.0
    x0, x1 = int(max(cx0 - init.w - mx_, 0)), int(min(cx0 + init.w + mx_ + 1, W))
    y0 = int(max(cy0 - 1.5 * init.h1 - mx_ * 0.6 - abs(init.angle) * init.w, 0))
    y1 = int(min(cy0 + 1.5 * init.h2 + mx_ * 0.6 + abs(init.angle) * init.w + 1, H))
    grid: tuple[np.ndarray, np.ndarray] | None
    X: np.ndarray | None
    Y: np.ndarray | None
    pb: np.ndarray
    if support is None:  # the box itself, in raster order
        rr = np.arange(H, dtype=np.float64)[y0:y1]
        cc = np.arange(W, dtype=np.float64)[x0:x1]
        grid, X, Y = (rr, cc), None, None  # X, Y made only where needed
        pb = p[y0:y1, x0:x1].ravel()
    else:
        grid = None
        box = np.zeros((H, W), bool)
        box[y0:y1, x0:x1] = True
        box &= support
        idx = np.nonzero(box.ravel())[0]
        Y = (idx // W).astype(np.float64)
        X = (idx % W).astype(np.float64)
        pb = p.ravel()[idx]
    pc = np.minimum(np.maximum(pb, eps), 1.0 - eps)
    ell = np.log(pc / (1.0 - pc))
    wt = np.abs(ell)
    b = (ell > 0).astype(np.float64)
    ang, dl, sk = init.angle, init.delta, init.skew
    xof = init.x_off / max(init.w, 1e-6)
    q = np.array(
        [
            init.center[0],
            init.center[1],
            init.w,
            init.h1,
            init.h2,
            init.gap,
            init.gap_center,
            max(init.inner_w, 0.3 * init.w),
        ],
        dtype=np.float64,
    )
    q = _clamp_q(q)
    fidx = None if free is None else np.asarray(free, dtype=np.intp)
    if fidx is not None and set(fidx.tolist()) == {5, 6, 7}:
        return _refine_hole(q, X, Y, wt, b, init, ang, xof, dl, sk, n_iter, taus, grid)
    if X is None:
        assert grid is not None  # X, Y are made from the grid when there is no support
        Y = np.repeat(grid[0], len(grid[1]))
        X = np.tile(grid[1], len(grid[0]))
    assert Y is not None  # made together with X
    n = len(q) if fidx is None else len(fidx)
    for it in range(n_iter):
        tau = taus[min(it, len(taus) - 1)]
        chi0, J = region_indicator_jac(q, X, Y, ang, xof, dl, sk, tau)
        r = chi0 - b
        if fidx is not None:
            J = J[:, fidx]
        Jw = J * wt[:, None]
        A = J.T @ Jw
        g = Jw.T @ r
        lam = 1e-3 * np.trace(A) / n + 1e-6
        try:
            step = -np.linalg.solve(A + lam * np.eye(n), g)
        except np.linalg.LinAlgError:
            break
        # trust region: at most a fraction of the mouth size per iteration
        lim = 0.15 * q[2]
        mx = np.abs(step).max()
        if mx > lim:
            step *= lim / mx
        e0 = float((wt * r * r).sum())
        full = step if fidx is None else np.zeros(len(q))
        if fidx is not None:
            full[fidx] = step
        step = full
        for _ in range(3):
            qn = _clamp_q(q + step)
            rn = region_indicator(qn, X, Y, ang, xof, dl, sk, tau) - b
            if float((wt * rn * rn).sum()) <= e0:
                q = qn
                break
            step *= 0.5
    cx, cy, w, h1, h2, g, gc, iw = q
    h1_mid = float(upper_curve(0.0, w, h1, xof * w, dl))
    return LipParams(
        center=(float(cx), float(cy)),
        angle=float(ang),
        w=float(w),
        h1=float(h1),
        h1_mid=h1_mid,
        h2=float(h2),
        x_off=float(xof * w),
        delta=float(dl),
        skew=float(sk),
        gap=float(g),
        gap_center=float(gc),
        inner_w=float(iw),
        score=init.score,
    )


def _refine_hole(q, X, Y, wt, b, init, ang, xof, dl, sk, n_iter, taus, grid=None) -> LipParams:
    """Fast path of :func:`refine_region` for the inner opening only (gap, gap_center,
    inner_w): the outer indicator is computed once per footprint scale (its geometry once) and
    the pixels outside the outer contour (where the opening cannot act) are dropped.
    ``grid`` ``(rows, cols)``: the pixels are that box in raster order (X, Y unused)."""
    c, s = np.cos(ang), np.sin(ang)
    if grid is not None:  # the same products, once per row / column of the box
        dxr, dyr = grid[1] - q[0], grid[0] - q[1]
        y = ((s * dxr)[None, :] - (c * dyr)[:, None]).ravel()
        xi = ((c * dxr)[None, :] + (s * dyr)[:, None]).ravel() - sk * y
    else:
        dx, dy = X - q[0], Y - q[1]
        y = s * dx - c * dy
        xi = c * dx + s * dy - sk * y
    # the outer indicator's signed distances (region_indicator with the opening closed)
    w = max(q[2], 1e-3)
    xo = xof * w
    inv_d = 1.0 / dl
    axi = np.abs(xi)
    tu = np.maximum(1.0 - ((axi - xo) / (w - xo)) ** 2, 0.0)
    tu = np.where(axi <= w, tu, 0.0)
    tl = np.maximum(1.0 - (xi / w) ** 2, 0.0)
    d_ul = np.stack([q[3] * tu**inv_d - y, -q[4] * tl**inv_d - y])  # (2, N)
    eye3 = np.eye(3)
    terms = None
    for it in range(n_iter):
        tau = taus[min(it, len(taus) - 1)]
        if terms is None or terms.tau != tau:
            F_u, F_l = _band(d_ul, tau)
            chi_o = F_u - F_l
            k = chi_o > 1e-3
            # outside the outer contour χ = χ_o ≈ 0 whatever the opening: constant cost
            terms = _HoleTerms(xi[k], y[k], chi_o[k], wt[k], b[k], dl, tau)
        if terms.co.size == 0:
            break
        chi, st = terms.chi(q)
        J = terms.jac(st)
        r = chi - terms.b
        Jw = J * terms.wt
        A = Jw @ J.T
        g = Jw @ r
        lam = 1e-3 * (A[0, 0] + A[1, 1] + A[2, 2]) / 3 + 1e-6
        step = _solve_small(A + lam * eye3, g)
        if step is None:
            break
        step = -step
        lim = 0.15 * q[2]
        mx = np.abs(step).max()
        if mx > lim:
            step *= lim / mx
        e0 = float(r @ (terms.wt * r))
        for _ in range(3):
            qn = q.copy()
            qn[5:8] += step
            qn = _clamp_q(qn)
            qn[:5] = q[:5]
            rn = terms.chi(qn)[0] - terms.b
            if float(rn @ (terms.wt * rn)) <= e0:
                q = qn
                break
            step *= 0.5
    h1_mid = float(upper_curve(0.0, q[2], q[3], xof * q[2], dl))
    return replace(
        init, h1_mid=h1_mid, gap=float(q[5]), gap_center=float(q[6]), inner_w=float(q[7])
    )
