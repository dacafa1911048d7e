"""Lip tracking in colour video: Liew's lip model per frame, the LipTrack file (MATH.md §8-§9).

Pipeline per frame (:class:`LipAnalyzer`):

1. Mouth pose (centre, half-width, angle) from the previous frame; when there is none (start,
   or the mouth was lost) from :class:`~nurbsface.core.lips.detect.FaceDetector`.
2. A small rotation-normalised mouth patch (half-width ≈ ``PATCH_W`` patch pixels) is cut with
   one ``cv2.warpAffine`` (area-averaged first when the mouth is large).
3. Spatial fuzzy c-means (:class:`~nurbsface.core.lips.fcm.SpatialFCM`, c = 3) on (L*/4, a*, b*, u*,
   v*), warm-started from the previous frame's prototypes. The lip cluster is the reddest (a*)
   cluster that is denser in the central mouth ellipse than outside it; p = its membership.
4. The connected lip region of p > 0.5 near the predicted mouth; Liew's model is fitted to it
   analytically (:func:`~nurbsface.core.lips.model.fit_lip_map`), and mapped back to the image.
5. Presence checks (cheap, every frame): skin-like surround (Lab hue and chroma), the surround
   colour close to the face's own skin colour recorded at detection, lips redder than skin,
   plausible shape and size, continuity with the previous frame. A failed check reports
   ``found = False`` for that frame (no numbers) and hands over to the face detector.

:func:`analyze_video` runs the analyser over a file and then smooths each parameter with a
centred (zero-lag) filter inside runs of found frames. :class:`LipTrack` is the track model
with JSON (``nurbsface-liptrack`` v1) and CSV I/O.
"""

from __future__ import annotations

import csv
import io
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..atomic import atomic_write_json, atomic_write_text
from ..errors import FileFormatError
from ..jsonio import Reader, check_header, read_json
from ..progress import ProgressFn, report
from .detect import FaceDetector, YuNetDetector, default_detector
from .fcm import SpatialFCM, lip_features_balanced, median_axis0, percentile_f32
from .model import fit_lip_map, inner_contour, model_contour, refine_region
from .shape import annotate_frame

__all__ = ["LipFrame", "LipTrack", "LipAnalyzer", "analyze_video", "lip_contour",
           "draw_lip_overlay", "TRACK_FORMAT", "TRACK_VERSION"]

TRACK_FORMAT = "nurbsface-liptrack"
TRACK_VERSION = 1

#: Patch geometry, in units of the mouth half-width w: x in [-PATCH_X, PATCH_X],
#: y (down) in [-PATCH_UP, PATCH_DOWN]; PATCH_W patch pixels per w.
PATCH_W = 20
PATCH_X, PATCH_UP, PATCH_DOWN = 1.7, 0.8, 1.3
#: Wider patch used right after a detection (the box only roughly predicts the mouth).
INIT_X, INIT_UP, INIT_DOWN = 1.7, 0.8, 1.3

#: Acquisition tries the detector's mouth prior, then the prior moved down by these multiples
#: of its half-width (along the face's vertical axis): the detector's corner points sit high
#: when a moustache hides the upper lip (they were measured 0.45 half-widths above the
#: reference on GRID_swiz3n), never far below the mouth.
ACQUIRE_SHIFTS = (0.0, 0.5)

#: Presence gate: the lip and skin cluster prototypes must differ by at least SEP_MIN feature
#: units (balanced Lab/Luv features; a few CIELAB just-noticeable differences). Below it the
#: "lips" are skin-coloured (a hand, a cheek-coloured cover, heavy blur): not found. Confidence
#: rises from 0 at SEP_MIN to full at SEP_MIN + 10.
SEP_MIN = 4.0

#: Re-detection pacing while the mouth is lost: every roll angle on each of the first
#: REDETECT_FULL lost frames, then one angle on every REDETECT_EVERY-th frame.
REDETECT_FULL, REDETECT_EVERY = 3, 3

#: Face verification while tracking (seconds between checks): the face detector searches only
#: near the face the tracked mouth implies (:meth:`FaceDetector.detect_near`); a mouth that is
#: no longer where that face's mouth is (centre off by more than VERIFY_TOL face sizes along
#: either face axis, or a half-width outside VERIFY_W face sizes) has drifted (onto the nose,
#: the chin, a smile crease) and the tracker restarts from that face.
VERIFY_PERIOD = 0.25
#: A doubtful frame is verified at once, not at the next period: the measured half-width changed
#: by more than the factor DOUBT_W from the tracked one, or the centre moved by more than
#: DOUBT_MOVE half-widths (a real mouth does neither between two frames at video rates).
DOUBT_W, DOUBT_MOVE = 1.25, 0.35
#: The tracked half-width against the detector's mouth-corner half-width (a re-anchoring face
#: box with landmarks): outside this ratio the tracker has grown onto the cheeks or shrunk onto
#: the opening (YuNet's corners were measured within 6-23 % of the reference half-width).
VERIFY_CORNER_W = (0.65, 1.6)
VERIFY_TOL = 0.1
VERIFY_W = (0.11, 0.3)

_NUM_FIELDS = ("w", "h1", "h2", "x_off", "delta", "skew", "angle_deg", "gap", "confidence")
#: every optional number of a stored frame (null or finite)
_FRAME_NUMBERS = _NUM_FIELDS + ("h1_mid", "gap_center", "inner_w", "lift", "thickness")


@dataclass
class LipFrame:
    """One frame of a lip track. Lengths in image pixels, y down, angle in degrees.

    ``found`` False means no lips in this frame: then every measurement is None.
    ``h1`` is Liew's upper-lip peak height above the corner line, ``h1_mid`` the upper-lip
    height at the centre line (the reference's h_upper is measured there), ``h2`` the lower-lip
    depth, ``gap`` the inner opening along the corner-line normal. ``lift`` (mouth widths) and
    ``thickness`` (pixels): corner lift and lip thickness (:mod:`.shape`). ``outer``/``inner`` are the
    fitted contours ``[[x, y], ...]`` (optional, for drawing).
    """

    frame: int
    time: float
    found: bool = False
    w: float | None = None
    h1: float | None = None
    h2: float | None = None
    x_off: float | None = None
    delta: float | None = None
    skew: float | None = None
    angle_deg: float | None = None
    center: tuple[float, float] | None = None
    gap: float | None = None
    confidence: float = 0.0
    h1_mid: float | None = None
    gap_center: float | None = None
    inner_w: float | None = None
    lift: float | None = None
    thickness: float | None = None
    outer: list | np.ndarray | None = None
    inner: list | np.ndarray | None = None
    #: Why the frame has no lips (``found`` False): "no face", "error: ...", a gate's name.
    reason: str | None = None

    def to_dict(self) -> dict:
        d = {"frame": int(self.frame), "time": round(float(self.time), 6), "found": bool(self.found)}
        for k in ("w", "h1", "h2", "x_off", "delta", "skew", "angle_deg"):
            v = getattr(self, k)
            d[k] = None if v is None else round(float(v), 4)
        d["center"] = None if self.center is None else [round(float(c), 3) for c in self.center]
        d["gap"] = None if self.gap is None else round(float(self.gap), 4)
        d["confidence"] = round(float(self.confidence), 4)
        for k in ("h1_mid", "gap_center", "inner_w", "lift", "thickness"):
            v = getattr(self, k)
            if v is not None:
                d[k] = round(float(v), 4)
        if self.outer is not None:
            d["outer"] = [[round(float(x), 2), round(float(y), 2)] for x, y in self.outer]
        if self.inner is not None:
            d["inner"] = [[round(float(x), 2), round(float(y), 2)] for x, y in self.inner]
        if self.reason is not None:
            d["reason"] = str(self.reason)
        return d

    @classmethod
    def from_dict(cls, d: dict, path=None, where: str = "frames") -> LipFrame:
        r = Reader(path)
        r.obj(d, where, required=("frame", "time", "found"), opaque=True)
        frame = r.integer(d["frame"], f"{where}.frame")
        t = r.number(d["time"], f"{where}.time")
        found = r.boolean(d["found"], f"{where}.found")
        kw = {k: r.optional(d.get(k), f"{where}.{k}", r.number) for k in _FRAME_NUMBERS}
        if found:
            for k in ("w", "h1", "h2", "gap"):
                if kw[k] is None:
                    raise FileFormatError(path, "is required when found is true", f"{where}.{k}")
                if kw[k] < 0:
                    raise FileFormatError(path, "must not be negative", f"{where}.{k}")
        c = d.get("center")
        if c is not None:
            if (not isinstance(c, (list, tuple)) or len(c) != 2
                    or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in c)):
                raise FileFormatError(path, "must be [x, y]", f"{where}.center")
            c = (float(c[0]), float(c[1]))
        elif found:
            raise FileFormatError(path, "is required when found is true", f"{where}.center")
        contours = {}
        for k in ("outer", "inner"):
            v = d.get(k)
            if v is None:
                contours[k] = None
                continue
            try:
                a = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError):
                raise FileFormatError(path, "must be a list of [x, y]", f"{where}.{k}") from None
            if a.ndim != 2 or a.shape[1] != 2 or not np.isfinite(a).all():
                raise FileFormatError(path, "must be a list of [x, y]", f"{where}.{k}")
            contours[k] = a.tolist()
        conf = kw.pop("confidence")
        reason = d.get("reason")
        if reason is not None and not isinstance(reason, str):
            raise FileFormatError(path, "must be a string", f"{where}.reason")
        # unknown keys (fields added by later versions) are ignored
        return cls(frame=frame, time=t, found=found, center=c,
                   confidence=0.0 if conf is None else conf, reason=reason, **kw, **contours)


@dataclass
class LipTrack:
    """A lip track: per-frame :class:`LipFrame` of one video.

    ``video`` the file name, ``fps``, ``frame_size`` ``(width, height)`` pixels.
    File format (JSON): ``{"format": "nurbsface-liptrack", "version": 1, "video", "fps",
    "frame_size": [w, h], "frames": [...]}``.
    """

    video: str
    fps: float
    frame_size: tuple[int, int]
    frames: list[LipFrame] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def found_fraction(self) -> float:
        return sum(f.found for f in self.frames) / max(len(self.frames), 1)

    #: the fields of a stored track (besides ``format`` and ``version``)
    FIELDS = ("video", "fps", "frame_size", "frames")

    def to_dict(self) -> dict:
        return {"format": TRACK_FORMAT, "version": TRACK_VERSION, "video": self.video,
                "fps": float(self.fps), "frame_size": [int(self.frame_size[0]), int(self.frame_size[1])],
                "frames": [f.to_dict() for f in self.frames]}

    @classmethod
    def from_dict(cls, d, path=None) -> LipTrack:
        check_header(d, path, TRACK_FORMAT, TRACK_VERSION, "lip track")
        r = Reader(path)
        r.obj(d, "", required=cls.FIELDS, opaque=True)
        video = r.string(d["video"], "video", allow_empty=True)
        fps = r.number(d["fps"], "fps", lo=0.0, lo_open=True)
        fs = r.array(d["frame_size"], "frame_size")
        if len(fs) != 2:
            r.fail("frame_size", "must be [width, height] in pixels")
        size = tuple(r.integer(x, f"frame_size[{i}]", lo=1) for i, x in enumerate(fs))
        out = [LipFrame.from_dict(f, path, f"frames[{i}]") for i, f in enumerate(r.array(d["frames"], "frames"))]
        return cls(video=video, fps=fps, frame_size=size, frames=out)

    def save(self, path) -> None:
        """Write the track as JSON, atomically."""
        atomic_write_json(path, self.to_dict(), indent=None)

    @classmethod
    def load(cls, path) -> LipTrack:
        """Read and validate a track file (FileFormatError naming the file and field)."""
        p = Path(path)
        return cls.from_dict(read_json(p, "lip track file"), p)

    def to_csv(self, path=None) -> str:
        """CSV text (one row a frame; empty cells where not found); written atomically if
        ``path`` is given."""
        cols = ["frame", "time", "found", "w", "h1", "h2", "x_off", "delta", "skew", "angle_deg",
                "center_x", "center_y", "gap", "confidence", "h1_mid"]
        buf = io.StringIO()
        wr = csv.writer(buf, lineterminator="\n")
        wr.writerow(cols)
        for f in self.frames:
            d = f.to_dict()
            cx, cy = (d["center"] if d["center"] else (None, None))
            row = [d["frame"], d["time"], int(d["found"])] + [
                d[k] for k in ("w", "h1", "h2", "x_off", "delta", "skew", "angle_deg")
            ] + [cx, cy, d["gap"], d["confidence"], d.get("h1_mid")]
            wr.writerow(["" if v is None else v for v in row])
        text = buf.getvalue()
        if path is not None:
            atomic_write_text(path, text)
        return text


def lip_contour(frame_record) -> tuple[np.ndarray, np.ndarray]:
    """Fitted ``(outer (k, 2), inner (j, 2))`` contours in image pixels of a frame record
    (a :class:`LipFrame` or its dict). Uses the stored contours if present, else rebuilds them
    from the parameters (MATH.md §8.2). Empty ``(0, 2)`` arrays when the frame has no lips."""
    d = frame_record.to_dict() if isinstance(frame_record, LipFrame) else frame_record
    empty = np.zeros((0, 2))
    if not d.get("found"):
        return empty, empty
    if d.get("outer") is not None:
        outer = np.asarray(d["outer"], dtype=np.float64)
    else:
        outer = model_contour(d["center"], math.radians(d["angle_deg"] or 0.0), d["w"], d["h1"],
                              d["h2"], d.get("x_off") or 0.0, d.get("delta") or 2.0,
                              d.get("skew") or 0.0)
    if d.get("inner") is not None:
        inner = np.asarray(d["inner"], dtype=np.float64)
    else:
        inner = inner_contour(d["center"], math.radians(d["angle_deg"] or 0.0),
                              d.get("inner_w") or 0.8 * d["w"], d["gap"],
                              d.get("gap_center") or 0.0, d.get("delta") or 2.0,
                              d.get("skew") or 0.0)
    return outer, inner


def draw_lip_overlay(frame_bgr: np.ndarray, rec, *, copy: bool = True) -> np.ndarray:
    """The frame with the fitted outer (green) and inner (magenta) contours and a status line."""
    import cv2

    img = frame_bgr.copy() if copy else frame_bgr
    d = rec.to_dict() if isinstance(rec, LipFrame) else rec
    outer, inner = lip_contour(d)
    sc = max(1, int(round(img.shape[0] / 360)))
    if len(outer):
        cv2.polylines(img, [np.round(outer * 4).astype(np.int32)], True, (0, 255, 0), sc,
                      cv2.LINE_AA, shift=2)
        cv2.polylines(img, [np.round(inner * 4).astype(np.int32)], True, (255, 0, 255), sc,
                      cv2.LINE_AA, shift=2)
        txt = (f"#{d['frame']} w {d['w']:.1f} h1 {d['h1']:.1f} h2 {d['h2']:.1f} "
               f"gap {d['gap']:.1f} conf {d['confidence']:.2f}")
    else:
        txt = f"#{d['frame']} no lips"
    cv2.putText(img, txt, (8, 20 * sc), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * sc, (0, 0, 0), 3 * sc,
                cv2.LINE_AA)
    cv2.putText(img, txt, (8, 20 * sc), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * sc, (255, 255, 255), sc,
                cv2.LINE_AA)
    return img


# ---------------------------------------------------------------------------------------------
# Per-frame analysis


@dataclass
class _Pose:
    center: np.ndarray   # (2,) image px
    w: float             # half-width, image px
    angle: float         # radians


def _patch_affine(pose: _Pose, x_ext: float, up: float, down: float):
    """Affine ``A`` (2x3) mapping image -> patch and the patch size (W, H), PATCH_W px per w."""
    S = PATCH_W / max(pose.w, 1e-6)
    PW = int(round(2 * x_ext * PATCH_W))
    PH = int(round((up + down) * PATCH_W))
    c, s = math.cos(pose.angle), math.sin(pose.angle)
    # patch = S * R(-θ) (img - centre) + (PW/2, up*PATCH_W)
    A = np.array([[c * S, s * S, 0.0], [-s * S, c * S, 0.0]])
    A[:, 2] = np.array([PW / 2.0, up * PATCH_W]) - A[:, :2] @ pose.center
    return A, (PW, PH), S


_CENTRAL_CACHE: dict = {}


def _central_ellipse(PH: int, PW: int, up: float) -> np.ndarray:
    """``(PH, PW)`` bool: the central mouth ellipse of a patch (semi-axes w and 0.45 w around
    the predicted mouth centre); cached per patch shape."""
    key = (PH, PW, up)
    m = _CENTRAL_CACHE.get(key)
    if m is None:
        yy, xx = np.mgrid[0:PH, 0:PW]
        ex = (xx - PW / 2.0) / (PATCH_W * 1.0)
        ey = (yy - up * PATCH_W) / (PATCH_W * 0.45)
        m = (ex * ex + ey * ey) <= 1.0
        m = _CENTRAL_CACHE[key] = (m, ~m)
    return m[0]


def _surround(PH: int, PW: int, up: float) -> np.ndarray:
    """``(PH, PW)`` bool: the complement of :func:`_central_ellipse` (cached with it)."""
    _central_ellipse(PH, PW, up)
    return _CENTRAL_CACHE[(PH, PW, up)][1]


#: Floor of the per-feature skin spread in :func:`_feature_scale` (feature units, ~1 CIELAB
#: just-noticeable difference): a flat synthetic surround must not blow a feature up.
SPREAD_FLOOR = 1.0


def _feature_scale(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per-feature weights ``(F,)`` float32 that give the surround skin the same spread in every
    feature (contrast normalisation for the clustering).

    ``x`` ``(h, w, F)`` features, ``ref`` ``(h, w)`` bool the surround. Each feature is divided
    by its robust spread over the surround (1.4826 x the median absolute deviation, at least
    ``SPREAD_FLOOR``), so a feature counts by its lip/skin contrast relative to the skin's own
    variation (camera noise, stubble, shading) — in dim or coloured light the white balance
    amplifies the noise of the weak channel (blue under warm light: b*, v*), which would
    otherwise dominate the FCMS distances. The weights are rescaled to a geometric mean of 1
    (FCMS is invariant to a common scale). The skin-referenced white balance
    (:func:`~nurbsface.core.lips.fcm.lip_features_balanced`) has already put skin at the origin.
    """
    d = np.abs(x[:, 1:] - x[:, :-1]).reshape(-1, x.shape[-1])
    mad = np.maximum(1.4826 / math.sqrt(2.0) * median_axis0(d), SPREAD_FLOOR)
    w = 1.0 / mad
    return (w / np.exp(np.log(w).mean())).astype(np.float32)


def _clip01(v: float) -> float:
    """``float(np.clip(v, 0, 1))`` of a scalar, without the array machinery."""
    return float(min(max(v, 0.0), 1.0))


def _hue_chroma(lab_ab: np.ndarray) -> tuple[float, float]:
    a, b = float(lab_ab[0]), float(lab_ab[1])
    return math.degrees(math.atan2(b, a)), math.hypot(a, b)


def _lip_columns(mask: np.ndarray):
    """``(cols, top, bot)`` of a lip mask ``(H, W)``: the columns holding lip pixels and the
    first and last lip row in each."""
    H = mask.shape[0]
    cols = np.nonzero(mask.any(axis=0))[0]
    m = mask[:, cols]
    return cols, np.argmax(m, axis=0), H - 1 - np.argmax(m[::-1], axis=0)


def _mouth_ends(L: np.ndarray, mask: np.ndarray, L_skin: float, p: np.ndarray,
                  drift: int = 2, lip_cols=None):
    """Mouth corners ``(x_left, y_left, x_right, y_right)`` in patch pixels.

    The red lip region often stops short of the true corners, where the lips are thin and the
    commissure is a dark shadow (in smiles, the dark gap beside the teeth). From each end of the
    lip region the mouth is followed outward, one column at a time, allowing the followed row to
    move by ±``drift`` rows a column (the corner line curves up in a smile), while the pixel is
    lip (``p`` > 0.5) or dark: darker than the midpoint between the skin (``L_skin``) and the
    mouth slit (the darkest pixels between the lip ends), adaptive to the face and the light.
    The followed row moves only onto dark pixels (the commissure line). ``L``: L* of the patch
    ``(H, W)``; ``mask`` the lip region; ``p`` the lip probability; ``lip_cols`` optionally
    :func:`_lip_columns` of ``mask``.
    """
    H, W = mask.shape
    cols, top, bot = _lip_columns(mask) if lip_cols is None else lip_cols
    if len(cols) < 4:
        return None
    xl, xr = int(cols[0]), int(cols[-1])
    L_slit = percentile_f32(L[int(top.min()):int(bot.max()) + 1, xl:xr + 1], 5)
    if L_skin - L_slit < 4.0:
        return None
    dk = (L_skin - L) / (L_skin - L_slit)          # 0 at skin, 1 at the slit
    dark = dk > 0.5
    ev = dark | (p > 0.5)
    half = 0.5 * (xr - xl)
    lim = max(int(0.7 * half), 1)
    out = []
    for x0, j, step in ((xl, 0, -1), (xr, -1, 1)):
        r0 = int(top[j])
        col = slice(r0, int(bot[j]) + 1)
        y = r0 + int(np.argmax(dk[col, x0])) if dark[col, x0].any() else \
            int(0.5 * (top[j] + bot[j]))
        x, last, ly, miss = x0, x0, y, 0
        # the columns this walk can reach, as Python lists (a few scalar reads per column)
        a, b = (max(x0 - lim, 0), x0) if step < 0 else (x0 + 1, min(x0 + lim + 1, W))
        dkc, evc = dk[:, a:b].T.tolist(), ev[:, a:b].T.tolist()
        for _ in range(lim):
            x += step
            if x < 0 or x >= W:
                break
            r0 = max(y - drift, 0)
            r1 = min(y + drift + 1, H)
            if any(evc[x - a][r0:r1]):
                seg = dkc[x - a][r0:r1]
                yy = r0 + seg.index(max(seg))          # first maximum, as np.argmax
                if seg[yy - r0] > 0.5:                 # dark
                    y = yy
                last, ly, miss = x, y, 0
            else:
                miss += 1
                if miss > 1:
                    break
        out += [last + 0.5 * step, float(ly)]
    return out[0], out[1], out[2], out[3]


def _line_corners(L: np.ndarray, mask: np.ndarray, L_skin: float, band: int = 2,
                  lip_cols=None):
    """Mouth corners from the dark commissure line, followed straight (``(x_l, y_l, x_r, y_r)``).

    The stable estimate: it drives the tracked pose and the corner heights.

    The red lip region often stops short of the true corners, where the lips are thin and the
    line between them is a dark shadow. From each end of the lip region the corner line is
    followed outward while its darkest pixel (within ±``band`` rows) stays darker than the
    midpoint between the mouth slit (darkest pixels inside the lips) and the skin, adaptive
    to the face and the light. ``L``: L* of the patch ``(H, W)``; ``mask`` the lip region;
    ``lip_cols`` optionally :func:`_lip_columns` of ``mask``.
    """
    H, W = mask.shape
    cols, top, bot = _lip_columns(mask) if lip_cols is None else lip_cols
    if len(cols) < 4:
        return None
    mid = 0.5 * (top + bot)
    k = min(2, len(cols))
    xl, xr = cols[0], cols[-1]
    yl, yr = mid[:k].mean(), mid[-k:].mean()
    xs = np.arange(W)
    ys = np.rint(yl + (yr - yl) * (xs - xl) / max(xr - xl, 1)).astype(int)
    rows = np.minimum(np.maximum(ys[None, :] + np.arange(-band, band + 1)[:, None], 0), H - 1)
    bmin = L[rows, xs[None, :]].min(axis=0)                       # (W,)
    L_slit = float(median_axis0(bmin[cols][:, None])[0])
    if L_skin - L_slit < 4.0:
        return None
    thr = L_slit + 0.5 * (L_skin - L_slit)
    half = 0.5 * (xr - xl)
    lim = max(int(0.8 * half), 1)

    below = (bmin < thr).tolist()      # (float32 comparison, as bmin[x] < thr)

    def walk(start, step):
        x, last, miss = start, start, 0
        for _ in range(lim):
            x += step
            if x < 0 or x >= W:
                break
            if below[x]:
                last, miss = x, 0
            else:
                miss += 1
                if miss > 1:
                    break
        return last

    cl, cr = walk(xl, -1), walk(xr, 1)
    # corner heights: the darkest row near the line, over the 3 columns next to each corner
    reach = max(int(round(0.35 * max(half, 4.0))), 2)

    def corner_y(xc, step):
        cs = [min(max(int(c), 0), W - 1) for c in (xc, xc - step, xc - 2 * step)]
        y0 = int(ys[int(xc)])
        r0 = max(y0 - reach, 0)
        prof = L[r0:max(min(y0 + reach + 1, H), r0), cs].mean(axis=1)
        return float(r0 + int(np.argmin(prof)))

    return float(cl), corner_y(cl, -1), float(cr), corner_y(cr, 1)


class LipAnalyzer:
    """Frame-by-frame lip analysis for live use: ``process(frame_bgr, time) -> LipFrame``.

    Keeps the tracking state (mouth pose, colour prototypes, the face's skin colour) between
    calls. ``smooth=True`` adds a causal One-Euro filter (low lag) for live display;
    :func:`analyze_video` instead smooths offline with a centred filter.
    """

    def __init__(self, smooth: bool = False,
                 detector: YuNetDetector | FaceDetector | None = None,
                 contour_points: int = 20):
        self.detector = detector or default_detector()
        self.fcm = SpatialFCM(c=3, m=2.0, tol=1e-2, max_iter=30)
        self.smooth = smooth
        self.n_contour = contour_points
        self.frame_index = 0
        self._lost = 0   # consecutive frames without lips (paces re-detection)
        self.timings: dict[str, float] = {}
        self.debug: dict | None = None   # a dict: the last patch and clusters are put in it
        self.reset()

    def reset(self) -> None:
        """Forget the tracked mouth (next frame re-detects)."""
        self._pose: _Pose | None = None
        self._proto: np.ndarray | None = None
        self._skin_ab: np.ndarray | None = None
        self._face_w: float | None = None
        self._face_angle: float | None = None
        self._anchor_w: float | None = None   # detector's mouth half-width (patch scale)
        self._mouth_off = np.zeros(2)   # mouth centre - face centre, face axes, face sizes
        self._verified = -math.inf
        self._euro = None

    def _verify(self, frame, pose: _Pose):
        """The face near where the tracked mouth ``pose`` implies it (FaceBox or None)."""
        t0 = time.perf_counter()
        a, size = self._face_angle or 0.0, self._face_w
        c, s = math.cos(a), math.sin(a)
        ox, oy = self._mouth_off * size
        fc = pose.center - np.array([c * ox - s * oy, s * ox + c * oy])
        box = self.detector.detect_near(frame, fc, size, a)
        self._t("verify", t0)
        return box

    @staticmethod
    def _consistent(pose: _Pose, box) -> bool:
        """Is the tracked mouth ``pose`` the mouth of the face ``box``? (VERIFY_TOL, VERIFY_W)"""
        (mc, mw, _) = box.mouth()
        c, s = math.cos(box.angle), math.sin(box.angle)
        d = (pose.center - np.asarray(mc)) / box.size
        dx, dy = c * d[0] + s * d[1], -s * d[0] + c * d[1]
        if box.landmarks is not None and not (
                VERIFY_CORNER_W[0] <= pose.w / max(mw, 1e-6) <= VERIFY_CORNER_W[1]):
            return False
        return (abs(dx) <= VERIFY_TOL and abs(dy) <= VERIFY_TOL
                and VERIFY_W[0] <= pose.w / box.size <= VERIFY_W[1])

    def _doubtful(self, res) -> bool:
        """Is the frame's measurement ``res`` a jump from the tracked pose (DOUBT_W, DOUBT_MOVE)?"""
        rec, pose = res[0], self._pose
        if rec.w is None or pose is None:
            return False
        r = rec.w / max(pose.w, 1e-6)
        move = math.hypot(rec.center[0] - pose.center[0], rec.center[1] - pose.center[1])
        return not (1.0 / DOUBT_W <= r <= DOUBT_W) or move > DOUBT_MOVE * pose.w

    def _t(self, key, t0):
        t1 = time.perf_counter()
        self.timings[key] = self.timings.get(key, 0.0) + (t1 - t0)
        return t1

    # -- main entry -------------------------------------------------------------------------
    def process(self, frame_bgr: np.ndarray, t: float | None = None) -> LipFrame:
        """Analyse one BGR ``uint8`` frame ``(h, w, 3)``; ``t`` its time in seconds.

        Never raises on a frame: a failure inside the analysis becomes a not-found frame whose
        ``reason`` names the exception, and the tracker starts afresh on the next frame."""
        idx = self.frame_index
        self.frame_index += 1
        if t is None:
            t = float(idx)
        self._why = None
        try:
            return self._process(frame_bgr, idx, float(t))
        except Exception as exc:   # issue 10 item 4: never a traceback on a frame
            self.reset()
            self._lost += 1
            msg = str(exc).splitlines()[0] if str(exc) else ""
            return LipFrame(frame=idx, time=float(t),
                            reason=f"error: {type(exc).__name__}: {msg}"[:160])

    def _fail(self, reason: str):
        """Record why the current frame has no lips (first reason wins); returns None."""
        if self._why is None:
            self._why = reason
        return None

    def _process(self, frame_bgr, idx: int, t: float) -> LipFrame:
        if (not isinstance(frame_bgr, np.ndarray) or frame_bgr.dtype != np.uint8
                or frame_bgr.ndim not in (2, 3) or frame_bgr.shape[0] < 16
                or frame_bgr.shape[1] < 16 or (frame_bgr.ndim == 3 and frame_bgr.shape[2] != 3)):
            self.reset()
            return LipFrame(frame=idx, time=t, reason="not a BGR uint8 frame of 16x16 or more")
        if frame_bgr.ndim == 2:
            import cv2

            frame_bgr = cv2.cvtColor(frame_bgr, cv2.COLOR_GRAY2BGR)
        res = None
        box = None
        if self._pose is not None:
            res = self._analyse(frame_bgr, self._pose, initial=False)
            if res is None:
                self.reset()
            elif self._face_w is not None and (t - self._verified >= VERIFY_PERIOD
                                               or self._doubtful(res)):
                box = self._verify(frame_bgr, res[1])
                self._verified = t
                if box is not None and not self._consistent(res[1], box):
                    res = self._fail("the mouth drifted from the face")
                    self.reset()
                else:
                    if box is not None and box.landmarks is not None:
                        self._anchor_w = box.mouth()[1]
                        self._pose.w = res[1].w = self._anchor_w
                    box = None
        if res is None:
            # Re-detection while lost: the first REDETECT_FULL frames try every roll angle;
            # after that a single angle every REDETECT_EVERY-th frame, cycling through the angles, so a
            # scene without a face costs a fraction of a detection per frame and a face that
            # comes back is found within REDETECT_EVERY x (number of angles) frames.
            lost = self._lost - REDETECT_FULL   # < 0: still in the full-search frames
            angles = self.detector.angles
            ran = False
            if box is None and (lost < 0 or lost % REDETECT_EVERY == 0):
                t0 = time.perf_counter()
                box = self.detector.detect(
                    frame_bgr, None if lost < 0 else
                    [angles[(lost // REDETECT_EVERY) % len(angles)]])
                self._t("detect", t0)
                ran = True
            if box is not None:
                self._why = None
                (mc, mw, ma) = box.mouth()
                self._face_w = box.size
                self._face_angle = box.angle
                self._anchor_w = mw if box.landmarks is not None else None
                ca, sa = math.cos(box.angle), math.sin(box.angle)
                d = (np.asarray(mc) - np.asarray(box.center)) / box.size
                self._mouth_off = np.array([ca * d[0] + sa * d[1], -sa * d[0] + ca * d[1]])
                self._verified = t
                self._proto = None
                self._skin_ab = None
                res = None
                for k in ACQUIRE_SHIFTS:   # the prior, then lower (see ACQUIRE_SHIFTS)
                    c0 = np.array(mc, dtype=np.float64) + k * mw * np.array(
                        [-math.sin(ma), math.cos(ma)])
                    res = self._analyse(frame_bgr, _Pose(c0, mw, ma), initial=True)
                    if res is not None:
                        break
                if res is not None:   # refine on a patch centred on the found mouth
                    res2 = self._analyse(frame_bgr, res[1], initial=False)
                    res = res2 if res2 is not None else res
                if res is None:
                    self.reset()
            elif ran:
                self._why = "no face"
        if res is None:
            self._lost += 1
            return LipFrame(frame=idx, time=t, reason=self._why or "lost")
        self._lost = 0
        rec, pose = res
        self._pose = pose
        rec.frame, rec.time = idx, t
        if self.smooth:
            rec = self._one_euro(rec, t)
        return rec

    # -- one frame at a known pose -----------------------------------------------------------
    def _analyse(self, frame, pose: _Pose, initial: bool):
        import cv2

        t0 = time.perf_counter()
        ext = (INIT_X, INIT_UP, INIT_DOWN) if initial else (PATCH_X, PATCH_UP, PATCH_DOWN)
        A, (PW, PH), S = _patch_affine(pose, *ext)
        src = frame
        if S < 0.5:  # area-average first so the warp does not alias
            f = S * 1.6
            # crop the region the patch covers, then downsample it
            Ainv = cv2.invertAffineTransform(A)
            corners = Ainv @ np.array([[0, 0, 1], [PW, 0, 1], [0, PH, 1], [PW, PH, 1]], float).T
            x0 = int(max(math.floor(corners[0].min()) - 2, 0))
            y0 = int(max(math.floor(corners[1].min()) - 2, 0))
            x1 = int(min(math.ceil(corners[0].max()) + 2, frame.shape[1]))
            y1 = int(min(math.ceil(corners[1].max()) + 2, frame.shape[0]))
            if x1 - x0 < 4 or y1 - y0 < 4:
                return self._fail("patch outside the frame")
            crop = frame[y0:y1, x0:x1]
            nw, nh = max(int(round((x1 - x0) * f)), 2), max(int(round((y1 - y0) * f)), 2)
            src = cv2.resize(crop, (nw, nh), interpolation=cv2.INTER_AREA)
            fx, fy = nw / (x1 - x0), nh / (y1 - y0)
            # patch = A (img) and img = (small / f) + (x0, y0)
            B = A.copy()
            B[:, 0] = A[:, 0] / fx
            B[:, 1] = A[:, 1] / fy
            B[:, 2] = A[:, 2] + A[:, :2] @ np.array([x0, y0], float)
            M = B
        else:
            M = A
        patch = cv2.warpAffine(src, M, (PW, PH), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)
        t0 = self._t("warp", t0)
        central, around = _central_ellipse(PH, PW, ext[1]), _surround(PH, PW, ext[1])
        # skin-referenced white balance: the surround of the mouth becomes neutral grey
        x, ref_lab = lip_features_balanced(patch, around, l_weight=0.25)
        sc = _feature_scale(x, around)
        t0 = self._t("features", t0)
        v0 = None if initial or self._proto is None else self._proto * sc
        u, v, _ = self.fcm.fit(x * sc, v0, max_iter=None if v0 is None else 8)
        v = v / sc
        t0 = self._t("fcm", t0)
        # lip cluster: the reddest cluster that is denser in the central ellipse
        inside = u[:, central].mean(axis=1)
        outside = u[:, around].mean(axis=1)
        a_star = v[:, 1]
        if self.debug is not None:
            self.debug.update(patch=patch, u=u, v=v, inside=inside, outside=outside)
        cand = np.nonzero(inside > outside * 1.2)[0]
        if len(cand) == 0:
            return self._fail("no cluster denser at the mouth")
        lip = int(cand[np.argmax(a_star[cand])])
        # skin: the cluster with the most membership outside the central region
        others = [i for i in range(u.shape[0]) if i != lip]
        skin = others[int(np.argmax(outside[others]))]
        p = u[lip]
        skin_ab = ref_lab[1:3]          # the surround's own colour, before balancing
        lip_ab = v[lip, 1:3]
        # presence checks on colour (generic skin, the face's own skin, lips redder)
        hue, chroma = _hue_chroma(skin_ab)
        if not (-5.0 <= hue <= 95.0 and chroma >= 5.0):
            return self._fail("surround is not skin-coloured")
        if lip_ab[0] - v[skin, 1] < 2.0:
            return self._fail("lips not redder than skin")
        if self._skin_ab is not None and not initial:
            if np.hypot(*(skin_ab - self._skin_ab)) > 10.0:
                return self._fail("surround colour left the face's skin")
        mask = p > 0.5
        n, lab_img, stats, cent = cv2.connectedComponentsWithStats(mask.view(np.uint8), 8)
        # lip regions: components whose centroid lies in the predicted mouth box
        cx0, cy0 = PW / 2.0, ext[1] * PATCH_W
        area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
        dxc = np.abs(cent[1:, 0] - cx0) / PATCH_W
        dyc = (cent[1:, 1] - cy0) / PATCH_W
        ok_c = (area >= 6) & (dxc <= 1.0) & (dyc >= -0.7) & (dyc <= 1.0)
        if not ok_c.any():
            return self._fail("no lip region near the mouth")
        ok_c &= area >= 0.08 * area[ok_c].max()
        keep = np.concatenate([[False], ok_c])
        mask = keep[lab_img]
        Lp, Ls = x[..., 0] * 4.0, float(v[skin, 0] * 4.0)
        lip_cols = _lip_columns(mask)
        corners = _line_corners(Lp, mask, Ls, lip_cols=lip_cols)
        ends = _mouth_ends(Lp, mask, Ls, p, lip_cols=lip_cols)
        t0 = self._t("regions", t0)
        fit = fit_lip_map(p, mask, corners=corners)
        t0 = self._t("fit", t0)
        if fit is None:
            return self._fail("lip model fit failed")
        meas = fit
        if ends is not None:
            # The mouth's ends (followed through lip and dark commissure pixels) give w and the
            # height of the corner line; the angle stays the stable fit's, and the tracked pose
            # follows the stable fit (feeding these back makes tracking drift).
            ca = math.cos(fit.angle)
            xl = min(ends[0], fit.center[0] - fit.w * ca)
            xr = max(ends[2], fit.center[0] + fit.w * ca)
            cxn = 0.5 * (xl + xr)
            cyn = fit.center[1] + math.tan(fit.angle) * (cxn - fit.center[0])
            wn = 0.5 * (xr - xl) / max(ca, 1e-6)
            # the corner line's height from the commissure rows at the ends (mean of both:
            # the angle stays the stable one)
            ta = math.tan(fit.angle)
            yl_line = fit.center[1] + ta * (ends[0] - fit.center[0])
            yr_line = fit.center[1] + ta * (ends[2] - fit.center[0])
            dy = 0.5 * ((ends[1] - yl_line) + (ends[3] - yr_line)) * ca   # down, px
            dy = float(min(max(dy, -0.5 * fit.h1), 0.5 * fit.h2))
            cyn += dy / ca
            h1n, h2n = max(fit.h1 + dy, 0.0), max(fit.h2 - dy, 0.0)
            meas = replace(fit, center=(cxn, cyn - dy / ca), w=wn, x_off=fit.x_off * wn / fit.w,
                           inner_w=min(fit.inner_w * wn / fit.w, wn))
        # region fit of the inner opening (MATH.md §8.3) inside the outer model
        t0 = time.perf_counter()
        meas = refine_region(p, meas, free=(5, 6, 7))
        t0 = self._t("region", t0)
        if ends is not None:
            meas = replace(meas, center=(meas.center[0], cyn), h1=h1n, h2=h2n,
                           h1_mid=max(meas.h1_mid + dy, 0.0), gap_center=meas.gap_center + dy)
        # plausibility in patch units (w ≈ PATCH_W when tracking)
        w_p = fit.w
        lo, hi = (0.45, 2.2) if initial else (0.7, 1.45)
        if not (lo * PATCH_W <= w_p <= hi * PATCH_W):
            return self._fail("implausible width")
        if fit.h1 + fit.h2 < 0.12 * w_p or fit.h1 + fit.h2 > 2.0 * w_p:
            return self._fail("implausible height")
        # back to image pixels
        Ainv = cv2.invertAffineTransform(A)
        c_img = Ainv @ np.array([fit.center[0], fit.center[1], 1.0])
        m_img = Ainv @ np.array([meas.center[0], meas.center[1], 1.0])
        ang = pose.angle + fit.angle
        # MATH.md §8.3: |θ| ≤ 30° — the corner line against the face's roll at detection; a
        # larger turn means the fit has left the mouth (hand over to the detector)
        if self._face_angle is not None and abs(ang - self._face_angle) > math.radians(30.0):
            return self._fail("corner line turned from the face")
        k = 1.0 / S
        w_img = fit.w * k
        if self._face_w is not None and not (0.06 * self._face_w <= w_img <= 0.45 * self._face_w):
            return self._fail("width implausible for the face")
        frac = float(mask.mean())
        dv = v[lip] - v[skin]
        sep = math.sqrt(float(dv @ dv))
        if fit.score <= 0.0:   # contour rms error >= a quarter of the lip height: no lip shape
            return self._fail("the lip model does not fit the region")
        if sep < SEP_MIN:   # colour gives no evidence of lips here (a cover, a blur)
            return self._fail("lips indistinguishable from skin")
        conf = _clip01(fit.score) * _clip01((sep - SEP_MIN) / 10.0)
        conf = _clip01(conf * (1.0 if 0.03 < frac < 0.6 else 0.5))
        rec = LipFrame(frame=0, time=0.0, found=True, w=meas.w * k, h1=meas.h1 * k,
                       h2=meas.h2 * k, x_off=meas.x_off * k, delta=meas.delta, skew=meas.skew,
                       angle_deg=math.degrees(ang), center=(float(m_img[0]), float(m_img[1])),
                       gap=meas.gap * k, confidence=conf, h1_mid=meas.h1_mid * k,
                       gap_center=meas.gap_center * k, inner_w=meas.inner_w * k)
        self._attach_contours(rec)
        self._proto = v
        if self._skin_ab is None or initial:
            self._skin_ab = skin_ab.copy()
        else:  # follow slow light changes
            self._skin_ab = 0.95 * self._skin_ab + 0.05 * skin_ab
        # next pose: the mouth found here; the scale follows w but at most 15 % a frame
        if self._anchor_w is not None:
            # The patch scale is the detector's mouth-corner half-width (ANCHOR_SCALE): the
            # geometric cue decides the scale, so a colour boundary that shrinks onto the
            # opening or grows onto the cheeks cannot feed back into the next patch.
            w_next = self._anchor_w
        else:
            w_next = float(min(max(w_img, pose.w / 1.15), pose.w * 1.15)) if not initial \
                else w_img
        if self._face_w is not None:
            w_next = float(min(max(w_next, 0.11 * self._face_w), 0.3 * self._face_w))
        new_pose = _Pose(np.array([c_img[0], c_img[1]]), w_next, ang)
        self._t("finish", t0)
        return rec, new_pose

    def _attach_contours(self, rec: LipFrame) -> None:
        a = math.radians(rec.angle_deg)
        n = self.n_contour // 2
        rec.outer = model_contour(rec.center, a, rec.w, rec.h1, rec.h2, rec.x_off, rec.delta,
                                  rec.skew, n=n + 1).astype(np.float32)
        rec.inner = inner_contour(rec.center, a, rec.inner_w, rec.gap, rec.gap_center,
                                  rec.delta, rec.skew, n=n).astype(np.float32)
        annotate_frame(rec)  # corner lift and lip thickness (shape.py, issue 11)

    def _one_euro(self, rec: LipFrame, t: float) -> LipFrame:
        keys = ("w", "h1", "h2", "gap", "x_off", "h1_mid")
        vals = np.array([getattr(rec, k) for k in keys], dtype=np.float64)
        if self._euro is None:
            self._euro = _OneEuro(vals, t)
            return rec
        sm = self._euro(vals, t)
        for k, v in zip(keys, sm):
            setattr(rec, k, float(v))
        self._attach_contours(rec)
        return rec


class _OneEuro:
    """One-Euro filter (Casiez, Roussel & Vogel, CHI 2012): adaptive low-pass with low lag."""

    def __init__(self, x0: np.ndarray, t0: float, min_cutoff: float = 3.0, beta: float = 0.3,
                 d_cutoff: float = 1.0):
        self.x, self.dx, self.t = x0.copy(), np.zeros_like(x0), t0
        self.min_cutoff, self.beta, self.d_cutoff = min_cutoff, beta, d_cutoff

    @staticmethod
    def _alpha(cutoff, dt):
        tau = 1.0 / (2 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray:
        dt = max(t - self.t, 1e-3)
        dx = (x - self.x) / dt
        ad = self._alpha(self.d_cutoff, dt)
        self.dx = ad * dx + (1 - ad) * self.dx
        cutoff = self.min_cutoff + self.beta * np.abs(self.dx)
        a = np.array([self._alpha(c, dt) for c in cutoff])
        self.x = a * x + (1 - a) * self.x
        self.t = t
        return self.x.copy()


# ---------------------------------------------------------------------------------------------
# Whole video


def _smooth_track(frames: list[LipFrame]) -> None:
    """Centred (zero-lag) smoothing inside runs of found frames: a 3-frame median, then the
    [1, 2, 1]/4 kernel. Contours are rebuilt from the smoothed parameters."""
    keys = ("w", "h1", "h2", "gap", "x_off", "h1_mid", "angle_deg", "skew", "inner_w",
            "gap_center")
    n = len(frames)
    i = 0
    while i < n:
        if not frames[i].found:
            i += 1
            continue
        j = i
        while j < n and frames[j].found:
            j += 1
        run = frames[i:j]
        if len(run) >= 3:
            for k in keys + ("cx", "cy"):
                if k == "cx":
                    a = np.array([f.center[0] for f in run])
                elif k == "cy":
                    a = np.array([f.center[1] for f in run])
                else:
                    a = np.array([getattr(f, k) for f in run], dtype=np.float64)
                ap = np.concatenate([a[:1], a, a[-1:]])
                med = np.median(np.stack([ap[:-2], ap[1:-1], ap[2:]]), axis=0)
                mp = np.concatenate([med[:1], med, med[-1:]])
                sm = 0.25 * mp[:-2] + 0.5 * mp[1:-1] + 0.25 * mp[2:]
                for f, val in zip(run, sm):
                    if k == "cx":
                        f.center = (float(val), f.center[1])
                    elif k == "cy":
                        f.center = (f.center[0], float(val))
                    else:
                        setattr(f, k, float(val))
        i = j


def analyze_video(path, progress: ProgressFn | None = None, *, smooth: bool = True,
                  analyzer: LipAnalyzer | None = None) -> LipTrack:
    """Analyse every frame of the video at ``path``; returns a :class:`LipTrack`.

    Raises :class:`~nurbsface.core.errors.FileFormatError` for a file that is not a readable
    video. ``progress(done, total, label)`` is called now and then (it may raise Cancelled).
    """
    from ..video import open_video

    reader = open_video(path)
    an = analyzer or LipAnalyzer()
    frames: list[LipFrame] = []
    total = max(reader.frame_count, 1)
    report(progress, 0, total, "analysing lips")
    for i, img in enumerate(reader):
        frames.append(an.process(img, i / reader.fps))
        if i % 5 == 0:
            report(progress, min(i + 1, total), total, "analysing lips")
    report(progress, total, total, "analysing lips")
    if not frames:
        raise FileFormatError(path, "holds no decodable frame")
    if smooth:
        _smooth_track(frames)
        for f in frames:
            if f.found:
                an._attach_contours(f)
    track = LipTrack(video=Path(path).name, fps=reader.fps, frame_size=reader.size,
                     frames=frames)
    if reader.truncated:
        track.notes.append(f"{Path(path).name}: decoding stopped after {reader.frames_read} of "
                           f"{reader.frame_count} frames (truncated file?)")
    return track


