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
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "corner_lift",
    "lip_thickness",
    "lift_from_points",
    "lift_from_contours",
    "annotate_frame",
]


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
