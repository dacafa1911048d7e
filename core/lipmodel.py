"""Liew's two-curve geometric lip model and its fast fitting to a lip-probability map (MATH.md §8).

Model (MATH.md §8.2), in a local frame with the origin at the mouth centre (midpoint of the
corners), ξ along the corner line, y up::

    upper: y_u(ξ) =  h1 · [1 − ((|ξ| − x_off)/(w − x_off))²]_+^(1/δ)   (peak h1 at |ξ| = x_off)
    lower: y_l(ξ) = −h2 · [1 − (ξ/w)²]_+^(1/δ)
    points (x, y) = (ξ + s·y, y);  image [X, Y] = [x_c, y_c] + Rot(θ)·[x, −y]  (image y down)

Fitting (:func:`fit_lip_map`) is analytic rather than a general optimiser: the outer boundary of
the lip region is read per column of the (rotation-normalised) probability map at the p = 0.5
crossing with sub-pixel interpolation; the corners give the centre, angle and w; the shear of
the upper against the lower boundary gives s; for each (δ, x_off) of a small fixed grid the
heights h1, h2 are the closed-form weighted least-squares solutions, and the grid point with the
least residual wins. This maximises the region likelihood of MATH.md §8.3 up to the boundary
discretisation and costs well under a millisecond. The inner opening (gap) is the run of
non-lip pixels between the lips along the corner-line normal at the centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LipParams", "upper_curve", "lower_curve", "model_contour", "render_lip_mask",
           "fit_lip_map", "DELTA_GRID", "XOFF_GRID"]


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
    """Upper-lip height y_u(ξ) (MATH.md §8.2); ``xi`` any shape; returns the same shape."""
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


def render_lip_mask(shape, center, angle, w, h1, h2, x_off, delta, skew=0.0, gap=0.0,
                    gap_center=0.0, inner_w=None, supersample: int = 4) -> np.ndarray:
    """Area-fraction image ``shape`` (h, w) float64 in [0, 1] of the lip region (outer minus
    inner), by supersampling. For synthetic tests."""
    H, W = shape
    ss = supersample
    ys, xs = np.mgrid[0:H * ss, 0:W * ss]
    X = (xs + 0.5) / ss - 0.5
    Y = (ys + 0.5) / ss - 0.5
    c, s = np.cos(angle), np.sin(angle)
    dx, dy = X - center[0], Y - center[1]
    x = c * dx + s * dy          # inverse of image = centre + Rot(θ)[x, −y]
    y = s * dx - c * dy
    xi = x - skew * y
    inside = (y <= upper_curve(xi, w, h1, x_off, delta)) & (y >= lower_curve(xi, w, h2, delta)) \
        & (np.abs(xi) <= w)
    if gap > 0:
        iw = w * 0.8 if inner_w is None else inner_w
        t = np.maximum(1.0 - (xi / iw) ** 2, 0.0) ** (1.0 / delta)
        hole = (np.abs(xi) < iw) & (y < gap_center + 0.5 * gap * t) & (y > gap_center - 0.5 * gap * t)
        inside &= ~hole
    return inside.reshape(H, ss, W, ss).mean(axis=(1, 3))


#: Shape-exponent grid (MATH.md §8.3: 1 ≤ δ ≤ 3) and Cupid's-bow offset grid (fraction of w,
#: 0 ≤ x_off < w/2).
DELTA_GRID = np.array([1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0])
XOFF_GRID = np.array([0.0, 0.06, 0.12, 0.18, 0.24, 0.30, 0.36, 0.42])


def _crossing_top(p: np.ndarray, idx: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Sub-pixel row of the 0.5 crossing just above row ``idx`` in each column."""
    i1 = idx
    i0 = np.maximum(idx - 1, 0)
    p1 = p[i1, cols]
    p0 = np.where(idx > 0, p[i0, cols], 0.0)
    den = np.maximum(p1 - p0, 1e-6)
    f = np.clip((p1 - 0.5) / den, 0.0, 1.0)
    return i1 - f


def _crossing_bottom(p: np.ndarray, idx: np.ndarray, cols: np.ndarray) -> np.ndarray:
    H = p.shape[0]
    i1 = idx
    i2 = np.minimum(idx + 1, H - 1)
    p1 = p[i1, cols]
    p2 = np.where(idx < H - 1, p[i2, cols], 0.0)
    den = np.maximum(p1 - p2, 1e-6)
    f = np.clip((p1 - 0.5) / den, 0.0, 1.0)
    return i1 + f


def fit_lip_map(p: np.ndarray, mask: np.ndarray, min_cols: int = 5,
                corners=None) -> LipParams | None:
    """Fit the model to a lip-probability map ``p`` ``(H, W)`` in [0, 1] whose corner line is
    roughly horizontal; ``mask`` ``(H, W)`` bool: the lip pixels to use (the connected lip
    region, p > 0.5). ``corners``: optional ``(x_left, y_left, x_right, y_right)`` mouth corners
    found by another cue (the dark commissure line); by default the ends of the lip region. Returns
    :class:`LipParams` in the map's pixel units, or None when there are fewer than
    ``min_cols`` lip columns.
    """
    H, W = p.shape
    colany = mask.any(axis=0)
    cols = np.nonzero(colany)[0]
    if len(cols) < min_cols:
        return None
    m = mask[:, cols]
    top_i = np.argmax(m, axis=0)
    bot_i = H - 1 - np.argmax(m[::-1], axis=0)
    yt = _crossing_top(p, top_i, cols)       # image rows (down)
    yb = _crossing_bottom(p, bot_i, cols)
    xl_c, xr_c = cols[0], cols[-1]
    # Sub-pixel horizontal extent from the 0.5 crossing of the column maxima.
    colmax = np.where(colany, (p * mask).max(axis=0), 0.0)
    pl = p[:, xl_c - 1].max() if xl_c > 0 else 0.0
    pr = p[:, xr_c + 1].max() if xr_c < W - 1 else 0.0
    fl = np.clip((colmax[xl_c] - 0.5) / max(colmax[xl_c] - min(pl, 0.5), 1e-6), 0, 1)
    fr = np.clip((colmax[xr_c] - 0.5) / max(colmax[xr_c] - min(pr, 0.5), 1e-6), 0, 1)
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
    up_w = np.clip(ut_y, 0.0, None)
    lo_w = np.clip(-ub_y, 0.0, None)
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
            skew = float(np.clip(2.0 * (mxu - mxl) / (myu - myl), -0.5, 0.5))
    xi_u = ut_x - skew * ut_y
    xi_l = ub_x - skew * ub_y
    yu = np.clip(ut_y, 0.0, None)
    yl = np.clip(-ub_y, 0.0, None)
    # Closed-form heights on the (δ, x_off) grid: y = h·g(ξ) ⇒ h = Σ g y / Σ g².
    inv_d = 1.0 / DELTA_GRID[:, None, None]
    xo = XOFF_GRID[None, :, None] * w
    au = np.abs(np.clip(xi_u, -w, w))[None, None, :]
    gu = np.maximum(1.0 - ((au - xo) / (w - xo)) ** 2, 0.0) ** inv_d       # (nd, nx, n)
    h1g = (gu * yu).sum(-1) / np.maximum((gu * gu).sum(-1), 1e-9)
    ru = ((h1g[..., None] * gu - yu) ** 2).sum(-1)                           # (nd, nx)
    tl = np.maximum(1.0 - (np.clip(xi_l, -w, w) / w) ** 2, 0.0)[None, :] ** inv_d[:, 0]
    h2g = (tl * yl).sum(-1) / np.maximum((tl * tl).sum(-1), 1e-9)
    rl = ((h2g[:, None] * tl - yl) ** 2).sum(-1)                             # (nd,)
    tot = ru + rl[:, None]
    di, xj = np.unravel_index(int(np.argmin(tot)), tot.shape)
    delta = float(DELTA_GRID[di])
    x_off = float(XOFF_GRID[xj] * w)
    h1 = float(max(h1g[di, xj], 0.0))
    h2 = float(max(h2g[di], 0.0))
    h1_mid = float(upper_curve(0.0, w, h1, x_off, delta))
    rms = float(np.sqrt(tot[di, xj] / (2 * len(cols))))
    # Inner opening: the longest non-lip run inside the outer boundary, central columns.
    central = np.abs(xi_u) <= 0.25 * w
    gaps, gcs = [], []
    inner_cols = []
    for j in range(len(cols)):
        t0, b0 = int(top_i[j]), int(bot_i[j])
        if b0 - t0 < 2:
            continue
        seg = p[t0:b0 + 1, cols[j]] < 0.5
        if not seg.any():
            if central[j]:
                gaps.append(0.0)
                gcs.append(0.5 * (ut_y[j] + ub_y[j]))
            continue
        # longest run of True in seg
        d = np.diff(np.concatenate([[0], seg.astype(np.int8), [0]]))
        st = np.nonzero(d == 1)[0]
        en = np.nonzero(d == -1)[0]
        L = en - st
        r = int(np.argmax(L))
        a0, a1 = t0 + st[r], t0 + en[r] - 1   # first and last non-lip rows
        # sub-pixel: crossing above a0 and below a1
        pa, pb = p[a0 - 1, cols[j]], p[a0, cols[j]]
        ya = a0 - 1 + np.clip((pa - 0.5) / max(pa - pb, 1e-6), 0, 1)
        pc, pd = p[a1, cols[j]], p[a1 + 1, cols[j]]
        yb2 = a1 + np.clip((0.5 - pc) / max(pd - pc, 1e-6), 0, 1)
        g = max(float(yb2 - ya), 0.0)
        inner_cols.append(j)
        if central[j]:
            gaps.append(g * abs(c))  # along the corner-line normal
            ymid = 0.5 * (ya + yb2)
            gcs.append(float(s * dx[j] - c * (ymid - cy)))
    gap = float(np.median(gaps)) if gaps else 0.0
    gap_center = float(np.median(gcs)) if gcs else 0.0
    if inner_cols:
        xi_in = xi_u[inner_cols]
        inner_w = float(min(max(np.abs(xi_in).max(), 0.3 * w), w))
    else:
        inner_w = 0.8 * w
    if gap <= 0.0:
        inner_w = 0.8 * w
    score = float(np.clip(1.0 - rms / max(0.25 * (h1 + h2), 1.0), 0.0, 1.0))
    return LipParams(center=(float(cx), float(cy)), angle=float(ang), w=float(w), h1=h1,
                     h1_mid=h1_mid, h2=h2, x_off=x_off, delta=delta, skew=float(skew), gap=gap,
                     gap_center=gap_center, inner_w=inner_w, score=score)
