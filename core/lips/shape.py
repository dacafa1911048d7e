"""Mouth-shape measures beyond Liew's parameters: corner lift and lip thickness (issue 11 item 2).

Both are read off what the tracker fits (:class:`~nurbsface.core.lips.track.LipFrame`), in the
model frame of the corner line: ``x`` along the line from the mouth centre, ``y`` up (image y
points down); the corners sit at ``(±w, 0)``, the inner opening is centred at height
``gap_center`` with half-height ``gap / 2`` at the midline (:func:`..model.inner_contour`), the
upper lip's outer edge at the midline is at ``h1_mid``, the lower lip's at ``-h2``.

**Corner lift** (the issue's definition, the same as the fidelity benchmark's on MediaPipe
landmarks): the mean height of the two mouth corners minus the height of the inner edge of the
upper lip at the midline, divided by the mouth width (corner to corner)::

    lift = (0 - (gap_center + gap / 2)) / (2 w)

Positive when the corners are above the upper lip's inner midline (a smile, closed or open),
negative when they are below it (a frown, or the corners pulled down as the jaw drops). With the
mouth closed ``gap = 0`` and ``gap_center`` is the height of the lip line at the midline, so a
closed smile (lip line curving up to the corners) has a positive lift too.

**Lip thickness** (for rounding): the vermilion height at the midline, upper plus lower lip::

    thickness = (h1_mid - (gap_center + gap/2)) + ((gap_center - gap/2) + h2) = h1_mid + h2 - gap

(``h1`` stands in for ``h1_mid`` in old tracks without it). Rounding is the mouth width falling
while the lips stay thick or protrude, i.e. the thickness-to-width ratio rising; it is a change
from the speaker's neutral mouth, so it is formed in :func:`nurbsface.core.lipsync.normalise`
from the per-frame ``thickness`` and ``w`` stored here.

All functions take scalars or equal-shaped arrays (pixels) and return float64 of that shape.

**The lip line of a closed mouth** (:func:`lip_line_height`): with the mouth closed the inner
upper-lip midline is the line where the lips meet. The opening fit has no opening to centre
there and gives the middle of the lip region, which lies below the lip line wherever the upper
lip is thinner than the lower one (nearly every face: on face5 the tracked midline sat 0.046
mouth widths below MediaPipe's on the closed frames, 0.011 on the open ones), so the lift
jumped as the lips parted. The lip line is the dark crease between the lips: in each central
column the darkest row strictly inside the outer contour, with lip above and below it, located
to a fraction of a pixel by the parabola through it and its two neighbours, the median over
the columns (the same rule for any face and light: only the order of lightness within the
column counts). The tracker uses it when the opening fit is under CLOSED_GAP_PX and no teeth
joined the lip region (track.py, stage *opening*).

**Temporal smoothing of the lift** (:func:`smooth_lift`): the lift is a difference of two
heights of a few pixels each, divided by the width, and a single frame where the fit loses a
corner gives a spike far larger than the corners' real motion. The lip-sync driver takes a
centred running median over ``LIFT_MEDIAN_S`` seconds inside each run of frames with lips: a
median removes isolated spikes but keeps a step (a smile's onset) where it is, without the lag
or the rounding of a mean, and frames without lips are never mixed in.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

__all__ = [
    "corner_lift",
    "lip_thickness",
    "lift_from_points",
    "lift_from_contours",
    "annotate_frame",
    "smooth_lift",
    "lip_line_height",
    "LIFT_MEDIAN_S",
    "CLOSED_GAP_PX",
    "LINE_HALF_W",
    "LINE_MIN_CONTRAST",
]

#: The opening of a closed mouth (:func:`lip_line_height`): an opening fitted narrower than this
#: (patch pixels, 1/32 of the mouth width) is not resolved by the colour segmentation, and the
#: mouth counts as closed, its lip line the dark crease between the lips.
CLOSED_GAP_PX = 1.0
#: The lip line is read in the central columns, ``|xi| <= LINE_HALF_W * w`` (the same central
#: quarter either side of the midline that the opening's gap is measured in).
LINE_HALF_W = 0.25
#: A column's lip line counts only where its darkest pixel is this much darker (L*) than the
#: mean of the column's searched rows: the contrast the commissure line needs too (track.py).
LINE_MIN_CONTRAST = 4.0
#: ... and where the pixels LINE_LIP_PX rows above and below its darkest one are both lip
#: (probability > 0.5): a crease between two lips, not the edge of one lip against teeth, a
#: moustache or the shadow under the lower lip (patch pixels: 1/16 of the mouth width).
LINE_LIP_PX = 2
#: Length of the centred running median of the corner lift (seconds; 5 frames at 25-30 fps)
LIFT_MEDIAN_S = 0.17


def corner_lift(w, gap, gap_center):
    """Corner lift in mouth widths from the fitted half-width ``w``, opening ``gap`` and its
    centre height ``gap_center`` above the corner line (pixels; module docstring). NaN where
    ``w <= 0`` or an input is missing (NaN)."""
    w = np.asarray(w, np.float64)
    top = np.asarray(gap_center, np.float64) + 0.5 * np.asarray(gap, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(w > 0, -top / (2.0 * w), np.nan)


def lip_thickness(h1_mid, h2, gap):
    """Upper plus lower vermilion height at the midline, ``h1_mid + h2 - gap`` (pixels, >= 0)."""
    t = np.asarray(h1_mid, np.float64) + np.asarray(h2, np.float64) - np.asarray(gap, np.float64)
    return np.maximum(t, 0.0)


def lift_from_points(corner_a, corner_b, inner_mid):
    """Corner lift from image points (pixels, y down): the two mouth corners and the inner
    upper-lip midline point, ``(..., 2)`` arrays. Heights are taken along the corner line's
    normal pointing up the picture, so a rolled head measures as an upright one. Returns
    ``(lift, width)``: (...,) mouth widths and pixels."""
    a, b, m = (np.asarray(x, np.float64) for x in (corner_a, corner_b, inner_mid))
    axis = b - a
    width = np.linalg.norm(axis, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ax = axis / width[..., None]
    up = np.stack([ax[..., 1], -ax[..., 0]], axis=-1)
    up = np.where((up[..., 1:2] > 0), -up, up)  # per point: the normal pointing up (y down)
    h_mid = np.einsum("...i,...i->...", m - 0.5 * (a + b), up)
    with np.errstate(invalid="ignore", divide="ignore"):
        return -h_mid / width, width


def lift_from_contours(outer, inner):
    """Corner lift from a frame's drawn contours (``LipFrame.outer`` / ``.inner``, image
    pixels): corners = the outer contour's first point and the end of its upper half, inner
    midline point = the middle of the inner contour's upper half (interpolated). The contours
    of :func:`..model.model_contour` / :func:`..model.inner_contour` give the same value as
    :func:`corner_lift` on the fitted numbers (a cross-check of the two paths)."""
    o = np.asarray(outer, np.float64)
    i = np.asarray(inner, np.float64)
    n_o, n_i = len(o) // 2, len(i) // 2
    upper = i[:n_i]
    k = (n_i - 1) / 2.0
    k0 = int(np.floor(k))
    k1 = min(k0 + 1, n_i - 1)
    mid = upper[k0] + (k - k0) * (upper[k1] - upper[k0])
    lift, _ = lift_from_points(o[0], o[n_o - 1], mid)
    return float(lift)


def annotate_frame(frame) -> None:
    """Set ``frame.lift`` and ``frame.thickness`` of a found LipFrame from its fitted values
    (in place; frames without lips or without an opening fit get None)."""
    if not frame.found or frame.w is None or frame.gap is None or frame.gap_center is None:
        frame.lift = frame.thickness = None
        return
    frame.lift = float(corner_lift(frame.w, frame.gap, frame.gap_center))
    h1 = frame.h1_mid if frame.h1_mid is not None else frame.h1
    frame.thickness = float(lip_thickness(h1, frame.h2, frame.gap))


def smooth_lift(lift, found, times, span: float = LIFT_MEDIAN_S):
    """Centred running median of a per-frame lift ``(T,)`` over ``span`` seconds (an odd number
    of frames, from the median frame interval of ``times``), inside each run of ``found``
    frames; near a run's ends the window shrinks symmetrically, so a frame is only mixed with
    frames of its own run. NaN stays NaN (ignored by the median). Returns float64 ``(T,)``."""
    x = np.asarray(lift, np.float64).copy()
    found = np.asarray(found, bool) & np.isfinite(x)
    t = np.asarray(times, np.float64)
    n = len(x)
    dt = float(np.median(np.diff(t))) if n > 1 else 1.0
    half = int(round(0.5 * span / dt)) if dt > 0 else 0
    if half < 1 or n < 3:
        return x
    # run boundaries: for each frame, the first and last index of its run of found frames
    idx = np.arange(n)
    start = np.maximum.accumulate(np.where(~found, idx + 1, 0))
    end = (n - 1) - np.maximum.accumulate(np.where(~found[::-1], idx + 1, 0))[::-1]
    k = np.minimum(np.minimum(idx - start, end - idx), half)  # symmetric reach in the run
    pad = np.concatenate([np.full(half, np.nan), np.where(found, x, np.nan), np.full(half, np.nan)])
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1)  # (T, 2h+1), centred
    off = np.arange(-half, half + 1)
    masked = np.where(np.abs(off)[None, :] <= k[:, None], win, np.nan)
    out = x.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN window: stays NaN
        out[found] = np.nanmedian(masked[found], axis=1)
    return out


def lip_line_height(L, fit, p=None, min_cols: int = 3):
    """Height (patch px, up) of a closed mouth's lip line above the corner line of ``fit``.

    ``L`` ``(H, W)``: the patch's lightness (L*, any monotone lightness works); ``fit``: a
    :class:`~nurbsface.core.lips.model.LipParams` in the same patch pixels (its centre, angle,
    w and outer curves); ``p`` ``(H, W)`` optionally the lip probability. In every column with
    ``|xi| <= LINE_HALF_W * w`` the rows strictly inside the outer contour (one pixel in from
    the fitted boundaries where they are closest to the corner line over those columns) are
    searched for the darkest one; a column counts when it is LINE_MIN_CONTRAST darker than the
    mean of the searched rows and (with ``p``) lip lies LINE_LIP_PX above and below it; its
    minimum is refined by a parabola through its neighbours (at most half a pixel). Returns the
    median height over the counted columns, in the convention of ``LipParams.gap_center``
    (``s dx - c (y - cy)``), or None with fewer than ``min_cols`` (a few dozen small array
    operations: it runs on every closed-mouth frame).
    """
    H, W = L.shape
    cx, cy = fit.center
    c, s = math.cos(fit.angle), math.sin(fit.angle)
    c = max(abs(c), 1e-6)
    half = LINE_HALF_W * fit.w * c
    x0, x1 = max(int(math.ceil(cx - half)), 0), min(int(math.floor(cx + half)), W - 1)
    if x1 - x0 + 1 < min_cols:
        return None
    # the outer curves (model.upper_curve / lower_curve) where they come nearest the corner
    # line over these columns: the midline or the band's edge (Cupid's bow), the band's edge
    w, inv_d = max(fit.w, 1e-9), 1.0 / fit.delta
    xo = fit.x_off

    def up(xi):
        return fit.h1 * max(1.0 - ((xi - xo) / max(w - xo, 1e-9)) ** 2, 0.0) ** inv_d

    yu = min(up(0.0), up(LINE_HALF_W * w)) / c
    yl = fit.h2 * max(1.0 - LINE_HALF_W**2, 0.0) ** inv_d / c
    tilt = abs(s / c) * half  # the corner line's rise across the columns
    r0 = max(int(math.ceil(cy - yu + 1.0 + tilt)), 1)  # first searched row
    r1 = min(int(math.floor(cy + yl - 1.0 - tilt)), H - 2)  # last searched row
    if r1 - r0 < 2:
        return None
    band = np.asarray(L[r0 - 1 : r1 + 2, x0 : x1 + 1], np.float64)  # one row either side
    inner = band[1:-1]
    k = np.argmin(inner, axis=0) + 1  # band row of each column's minimum
    j = np.arange(band.shape[1])
    lo, mid, hi = band[k - 1, j], band[k, j], band[k + 1, j]
    deep = inner.mean(axis=0) - mid >= LINE_MIN_CONTRAST
    rows = k + (r0 - 1)  # patch rows
    xs = j + x0
    if p is not None:
        deep &= (p[np.maximum(rows - LINE_LIP_PX, 0), xs] > 0.5) & (
            p[np.minimum(rows + LINE_LIP_PX, H - 1), xs] > 0.5
        )
    if int(deep.sum()) < min_cols:
        return None
    curv = np.maximum(lo - 2.0 * mid + hi, 1e-9)  # >= 0 at a minimum
    off = np.minimum(np.maximum(0.5 * (lo - hi) / curv, -0.5), 0.5)
    h = s * (xs - cx) - c * (rows + off - cy)
    return float(np.median(h[deep]))
