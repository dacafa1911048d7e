"""Lip tracking in colour video: Liew's lip model per frame, the LipTrack file (method.md §8-§9).

Pipeline per frame (:class:`LipAnalyzer`; each stage a method passing a small dataclass, its
thresholds named constants below, its time in ``LipAnalyzer.timings`` by :meth:`LipAnalyzer._timed`):

1. *Locate*: the mouth pose (centre, half-width, angle) from the previous frame; on acquisition,
   when the track is doubtful (a jump in width or centre: DOUBT_W, DOUBT_MOVE) and every
   VERIFY_PERIOD seconds, from the YuNet face detector
   (:class:`~nurbsface.core.lips.detect.YuNetDetector`): its eye line gives the roll, its two
   mouth corners the centre and the patch scale (the geometric cue decides the scale; colour
   decides the contour). Acquisition also tries the prior moved down (ACQUIRE_SHIFTS).
2. *Patch*: a rotation-normalised mouth patch (half-width = ``PATCH_W`` patch pixels), one
   ``cv2.warpAffine`` (area-averaged first when the mouth is large).
3. *Segment*: spatial fuzzy c-means (:class:`~nurbsface.core.lips.fcm.SpatialFCM`, c = 3) on
   (L*/4, a*, b*, u*, v*) after a skin-referenced white balance (the mouth's own surround is the
   neutral point, so the model adapts to each face and light), contrast-normalised by the
   skin's own spread, warm-started from the previous frame.
4. *Choose clusters*: position decides which clusters can be lips (denser in the central
   ellipse), colour which of them (the reddest); teeth (light and neutral) are opening.
5. *Presence gates* (colour): skin-like surround, lips redder than skin, the surround still the
   face's own skin colour.
6. *Regions* and *fit*: the connected lip region near the predicted mouth; Liew's model fitted
   analytically (:func:`~nurbsface.core.lips.model.fit_lip_map`), widened to the mouth's ends.
7. *Opening*: region fit of the inner opening (:func:`~nurbsface.core.lips.model.refine_region`).
8. *Presence gates* (shape): plausible size and turn, a model that fits, lips that differ
   from skin (SEP_MIN: a hand or a cheek-coloured cover over the mouth fails here or in 4-5).
9. *To image*: the measurement in image pixels, its confidence, the state for the next frame.

A failed gate, or any exception inside the analysis, gives ``found = False`` with a ``reason``
(never a traceback) and hands over to the detector.

:func:`analyze_video` runs the analyser over a file and then smooths each parameter with a
centred (zero-lag) filter inside runs of found frames. :class:`LipTrack` is the track model
with JSON (``nurbsface-liptrack`` v1) and CSV I/O.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import lru_cache, partial
from pathlib import Path

import numpy as np

from ..atomic import atomic_write_text
from ..errors import FileFormatError
from ..jsonio import Reader, check_header, read_json
from ..progress import ProgressFn, report
from .detect import FaceDetector, YuNetDetector, default_detector
from .fcm import SpatialFCM, lip_features_balanced, median_rows
from .model import (
    LipParams,
    _crossing_bottom,
    fit_lip_map,
    inner_contour,
    model_contour,
    refine_region,
)
from .shape import CLOSED_GAP_PX, annotate_frame, lip_line_height

__all__ = [
    "LipFrame",
    "LipTrack",
    "LipAnalyzer",
    "analyze_video",
    "lip_contour",
    "draw_lip_overlay",
    "TRACK_FORMAT",
    "TRACK_VERSION",
]

TRACK_FORMAT = "nurbsface-liptrack"
TRACK_VERSION = 1

#: Patch geometry, in units of the mouth half-width w: x in [-PATCH_X, PATCH_X],
#: y (down) in [-PATCH_UP, PATCH_DOWN]; PATCH_W patch pixels per w. The patch is a fixed size
#: in mouth widths (a big face is no more work than a small one); 16 px per half-width (down
#: from 20: 0.64x the pixels of every per-pixel stage) kept every clip that met the accuracy
#: bars within them (benchmarks/lips_accuracy.py; the sub-pixel boundary crossings carry the
#: precision).
PATCH_W = 16
PATCH_X, PATCH_UP, PATCH_DOWN = 1.7, 0.8, 1.3
#: Wider patch used right after a detection (the box only roughly predicts the mouth).
INIT_X, INIT_UP, INIT_DOWN = 1.7, 0.8, 1.3

#: Acquisition tries the detector's mouth prior, then the prior moved down by these multiples
#: of its half-width (along the face's vertical axis): the detector's corner points sit high
#: when a moustache hides the upper lip (they were measured 0.45 half-widths above the
#: reference on GRID_swiz3n), never far below the mouth.
ACQUIRE_SHIFTS = (0.0, 0.5)
#: Confidence factor of an acquisition fit that the refinement on a patch centred on it did not
#: confirm (no shift confirmed): reported, as the best guess there is, but as a doubtful one.
UNCONFIRMED_CONF = 0.5
#: The shape gates that test the width (:meth:`LipAnalyzer._shape_gates`): a refinement lost to
#: one of them is not moved to another acquisition shift (see :meth:`LipAnalyzer._process`).
SCALE_GATES = ("implausible width", "width implausible for the face")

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
#: ... and the tracked corner line has drifted in angle when it turned by more than VERIFY_TURN
#: degrees from the face's roll (YuNet's eye line) relative to the two at acquisition. Only the
#: change is compared: YuNet's roll has a bias of its own for each face and pose (measured
#: against the reference mouth line: -1 to +20 degrees on the shared clips, +20 on the picture
#: turned 18 degrees, whose roll YuNet barely follows), but scatters little around it (within
#: 4.8 degrees of its median on every clip, 95 % within 1.8). What the tolerance must cover is
#: the tracker's own frame-to-frame angle noise at the two moments (its raw corner line is
#: within 10.7 degrees of the reference on 99 % of the frames): the change measured at every
#: verification of the shared clips reached 11.2 degrees where the tracker was right, 13-23
#: where it had drifted (face_noface 47-51, 70); 15 still re-started the tracker on GRID_swiz3n
#: without cause, 18 on none. (YuNet's mouth-corner line scatters more: 6.2 degrees, 95 % 3.2.)
VERIFY_TURN = 18.0
#: Confidence: the detector's mouth points scatter by about this much around the mouth (face
#: sizes; half the drift tolerance VERIFY_TOL); a tracked mouth farther from the last detected
#: mouth than this loses confidence (:meth:`LipAnalyzer._process`).
AGREE_TOL = 0.5 * VERIFY_TOL
VERIFY_W = (0.11, 0.3)

#: Stage *patch*: area-average the frame first when the patch samples it more coarsely than
#: this (patch px per image px), so the warp does not alias.
AREA_AVERAGE_BELOW = 0.5
#: Stage *segment*: weight of L* in the features (lightness varies with shading more than the
#: chromatic channels), and the FCM iterations of a warm start from the last frame.
L_WEIGHT = 0.25
FCM_WARM_ITER = 8
#: Stage *opening*: Gauss-Newton iterations of the opening's region fit (footprint scales
#: 1, 0.6, 0.4 px: wide capture first, then precision; a fourth at 0.4 px moved the opening by
#: less than the run-to-run noise of the benchmark).
OPENING_ITER = 3
#: Stage *choose clusters*: a lip cluster's mean membership inside the central mouth ellipse
#: must exceed DENSER_INSIDE x its mean membership around it.
DENSER_INSIDE = 1.2
#: Teeth (opening, not lips): L* at least TEETH_DL above the skin prototype's and chroma at most
#: TEETH_CHROMA after the skin-referenced white balance.
TEETH_DL, TEETH_CHROMA = 15.0, 8.0
#: Teeth join the lip region when they touch it and this share of their pixels lies inside the
#: lip region's bounding box.
TEETH_INSIDE = 0.8
#: Colour gates: the mouth's surround must look like skin (CIELAB hue in SKIN_HUE degrees,
#: chroma >= SKIN_CHROMA_MIN: every human skin tone is a warm hue between red and yellow), the
#: lip prototype redder than the skin's by LIP_REDDER a* units, and the surround within
#: SKIN_DRIFT (a*, b*) of the face's skin colour recorded at acquisition (followed slowly, by
#: SKIN_FOLLOW a frame, for changes of light).
SKIN_HUE, SKIN_CHROMA_MIN = (-5.0, 95.0), 5.0
LIP_REDDER = 2.0
SKIN_DRIFT, SKIN_FOLLOW = 10.0, 0.05
#: Stage *regions*: lip components must have their centroid in the box |x| <= REGION_BOX[0],
#: REGION_BOX[1] <= y <= REGION_BOX[2] (half-widths around the predicted centre, y down), at
#: least REGION_MIN_AREA patch px and REGION_MIN_SHARE of the largest such component.
REGION_BOX = (1.0, -0.7, 1.0)
REGION_MIN_AREA, REGION_MIN_SHARE = 6, 0.08
#: Stage *regions*, an upper lip without colour of its own (pigmented like the skin, or under a
#: moustache): in the central columns where the mouth is open, the red above the opening is
#: compared with the red below it. A whole upper lip is about 0.85 of the lower lip's height
#: (vermilion heights ls-sto against sto-li, Farkas 1994); red above the opening thinner than
#: UPPER_MIN_SHARE of the red below it is not an upper lip but the mouth's inside (gums, the
#: inside of the lip) seen through the opening, and the upper lip is then placed from the
#: population's upper vermilion height, UPPER_VERMILION mouth widths at the midline (ls-sto /
#: ch-ch, Farkas 1994: 8.9 / 54.5 mm for men, 7.8 / 50.2 mm for women). The share is a property
#: of the face: it is followed from frame to frame (UPPER_FOLLOW a frame), so that the frames
#: of a closed mouth, which do not measure it, keep the face's. (A closed mouth's share, from
#: its lip line's crease, is an indirect cue: it counts only until the face's first open mouth;
#: on a moustached face the crease moves inside the red on some closed frames, 0.0 -> 8, and
#: would switch the placement off and on within a few frames.)
UPPER_MIN_SHARE = 0.5
UPPER_VERMILION = 0.16
UPPER_FOLLOW = 0.2
#: The share a face is taken to have before its first open-mouth frame: the population's.
#: A measured share is counted up to UPPER_SHARE_MAX (one frame's outlier cannot hide a face's
#: colourless upper lip for long).
UPPER_PRIOR = 0.85
UPPER_SHARE_MAX = 1.5
#: A face's first measured share decides alone (the face's share starts there, not at the
#: prior) only when it is under UPPER_SURE, half of UPPER_MIN_SHARE: one frame's share is
#: noisy (one patch pixel of a lower lip ~6 px high is 0.17 of it), and a red upper lip,
#: however thin, keeps its crease inside the red; a colourless one puts it at the red's top
#: (a share near 0), from the first frame on.
UPPER_SURE = 0.25
#: ... and on such a face the red is the lower lip and the mouth's inside between the lips (the
#: inner, wet side of the lips and the gums, as red as the lower lip): in each column the red
#: below the opening (closed: all of it) taller than a lower lip is the lower lip at its bottom
#: and the mouth's inside above it, which is opening. "Taller than a lower lip" is taken at the
#: thick end of the population norms, so that a thick lower lip is not opened: LOWER_VERMILION
#: mouth widths, the lower vermilion height at the midline, where it is thickest (sto-li /
#: ch-ch: 13.8 / 55.9 mm for men in the norms of Maxillofac. Plast. Reconstr. Surg. 2019,
#: doi 10.1186/s40902-019-0191-7, table 9; Farkas 1994 gives about 10.5 / 54.5 mm, 0.19,
#: for North American white men), used in every column (toward the corners the lower lip is
#: thinner, so the rule only errs there toward keeping red as lip). (0.19 opened GRID_swiz3n's
#: closed frames beyond the reference: its red reaches into the shadow under the lip.)
LOWER_VERMILION = 0.25
#: Shape gates, in half-widths of the patch: fitted w (right after a detection, and while
#: tracking), lip height h1 + h2 as a fraction of w; the corner line within MAX_TURN degrees of
#: the face's roll (method.md §8.3); w as a fraction of the face box width.
PLAUSIBLE_W_INIT, PLAUSIBLE_W = (0.45, 2.2), (0.7, 1.45)
PLAUSIBLE_H = (0.12, 2.0)
MAX_TURN = 30.0
FACE_W = (0.06, 0.45)
#: Confidence halves when the lip region covers less or more than this share of the patch.
LIP_SHARE = (0.03, 0.6)
#: Confidence: a frame-to-frame jump of this size (|log w ratio| + |change of h1 + h2| / w)
#: lowers the confidence by e^-1 (a quarter: the DOUBT_W jump of the width alone costs ~60 %).
JUMP_SCALE = 0.25
#: Without a detector anchor the patch scale follows the measured w by at most this factor a frame.
SCALE_STEP = 1.15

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
        d: dict[str, object] = {
            "frame": int(self.frame),
            "time": round(float(self.time), 6),
            "found": bool(self.found),
        }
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
            if (
                not isinstance(c, (list, tuple))
                or len(c) != 2
                or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in c)
            ):
                raise FileFormatError(path, "must be [x, y]", f"{where}.center")
            c = (float(c[0]), float(c[1]))
        elif found:
            raise FileFormatError(path, "is required when found is true", f"{where}.center")
        contours: dict[str, list | None] = {}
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
        return cls(
            frame=frame,
            time=t,
            found=found,
            center=c,
            confidence=0.0 if conf is None else conf,
            reason=reason,
            **kw,
            outer=contours["outer"],
            inner=contours["inner"],
        )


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
        return {**self.to_dict_header(), "frames": [f.to_dict() for f in self.frames]}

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
        size = (r.integer(fs[0], "frame_size[0]", lo=1), r.integer(fs[1], "frame_size[1]", lo=1))
        out = [
            LipFrame.from_dict(f, path, f"frames[{i}]")
            for i, f in enumerate(r.array(d["frames"], "frames"))
        ]
        return cls(video=video, fps=fps, frame_size=size, frames=out)

    def save(self, path) -> None:
        """Write the track as JSON, atomically. The text is built one frame at a time (the same
        JSON as ``to_dict``), so an hour-long track never exists as one big nested object."""
        head = self.to_dict_header()
        dumps = partial(json.dumps, allow_nan=False, ensure_ascii=False)
        text = (
            dumps(head)[:-1]
            + ', "frames": ['
            + ", ".join(dumps(f.to_dict()) for f in self.frames)
            + "]}\n"
        )
        atomic_write_text(path, text)

    def to_dict_header(self) -> dict:
        """The file's fields other than ``frames``."""
        return {
            "format": TRACK_FORMAT,
            "version": TRACK_VERSION,
            "video": self.video,
            "fps": float(self.fps),
            "frame_size": [int(self.frame_size[0]), int(self.frame_size[1])],
        }

    @classmethod
    def load(cls, path) -> LipTrack:
        """Read and validate a track file (FileFormatError naming the file and field)."""
        p = Path(path)
        return cls.from_dict(read_json(p, "lip track file"), p)

    def to_csv(self, path=None) -> str:
        """CSV text (one row a frame; empty cells where not found); written atomically if
        ``path`` is given."""
        cols = [
            "frame",
            "time",
            "found",
            "w",
            "h1",
            "h2",
            "x_off",
            "delta",
            "skew",
            "angle_deg",
            "center_x",
            "center_y",
            "gap",
            "confidence",
            "h1_mid",
        ]
        buf = io.StringIO()
        wr = csv.writer(buf, lineterminator="\n")
        wr.writerow(cols)
        for f in self.frames:
            d = f.to_dict()
            cx, cy = d["center"] if d["center"] else (None, None)
            row = (
                [d["frame"], d["time"], int(d["found"])]
                + [d[k] for k in ("w", "h1", "h2", "x_off", "delta", "skew", "angle_deg")]
                + [cx, cy, d["gap"], d["confidence"], d.get("h1_mid")]
            )
            wr.writerow(["" if v is None else v for v in row])
        text = buf.getvalue()
        if path is not None:
            atomic_write_text(path, text)
        return text


def lip_contour(frame_record) -> tuple[np.ndarray, np.ndarray]:
    """Fitted ``(outer (k, 2), inner (j, 2))`` contours in image pixels of a frame record
    (a :class:`LipFrame` or its dict). Uses the stored contours if present, else rebuilds them
    from the parameters (method.md §8.2). Empty ``(0, 2)`` arrays when the frame has no lips."""
    d = frame_record.to_dict() if isinstance(frame_record, LipFrame) else frame_record
    empty = np.zeros((0, 2))
    if not d.get("found"):
        return empty, empty
    if d.get("outer") is not None:
        outer = np.asarray(d["outer"], dtype=np.float64)
    else:
        outer = model_contour(
            d["center"],
            math.radians(d["angle_deg"] or 0.0),
            d["w"],
            d["h1"],
            d["h2"],
            d.get("x_off") or 0.0,
            d.get("delta") or 2.0,
            d.get("skew") or 0.0,
        )
    if d.get("inner") is not None:
        inner = np.asarray(d["inner"], dtype=np.float64)
    else:
        inner = inner_contour(
            d["center"],
            math.radians(d["angle_deg"] or 0.0),
            d.get("inner_w") or 0.8 * d["w"],
            d["gap"],
            d.get("gap_center") or 0.0,
            d.get("delta") or 2.0,
            d.get("skew") or 0.0,
        )
    return outer, inner


def draw_lip_overlay(frame_bgr: np.ndarray, rec, *, copy: bool = True) -> np.ndarray:
    """The frame with the fitted outer (green) and inner (magenta) contours and a status line."""
    import cv2

    img = frame_bgr.copy() if copy else frame_bgr
    d = rec.to_dict() if isinstance(rec, LipFrame) else rec
    outer, inner = lip_contour(d)
    sc = max(1, int(round(img.shape[0] / 360)))
    if len(outer):
        cv2.polylines(
            img, [np.round(outer * 4).astype(np.int32)], True, (0, 255, 0), sc, cv2.LINE_AA, shift=2
        )
        cv2.polylines(
            img,
            [np.round(inner * 4).astype(np.int32)],
            True,
            (255, 0, 255),
            sc,
            cv2.LINE_AA,
            shift=2,
        )
        txt = (
            f"#{d['frame']} w {d['w']:.1f} h1 {d['h1']:.1f} h2 {d['h2']:.1f} "
            f"gap {d['gap']:.1f} conf {d['confidence']:.2f}"
        )
    else:
        txt = f"#{d['frame']} no lips"
    cv2.putText(
        img, txt, (8, 20 * sc), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * sc, (0, 0, 0), 3 * sc, cv2.LINE_AA
    )
    cv2.putText(
        img, txt, (8, 20 * sc), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * sc, (255, 255, 255), sc, cv2.LINE_AA
    )
    return img


# ---------------------------------------------------------------------------------------------
# Per-frame analysis


@dataclass
class _Pose:
    center: np.ndarray  # (2,) image px
    w: float  # half-width, image px
    angle: float  # radians


@dataclass
class _Patch:
    """Stage *patch* output: the BGR mouth patch, the image->patch affine ``A`` (2x3), its scale
    ``S`` (patch px per image px), the extent above the centre ``up`` (half-widths) and the
    central ellipse / its surround masks (shared, read-only: :func:`_patch_masks`)."""

    img: np.ndarray
    A: np.ndarray
    S: float
    up: float
    central: np.ndarray
    around: np.ndarray
    #: ``(PH * PW, 2)``: flattened memberships @ mean_wts = their means in central, around
    #: (made from the masks when not given)
    mean_wts: np.ndarray | None = None

    def __post_init__(self):
        if self.mean_wts is None:
            self.mean_wts = _mean_weights(self.central, self.around)


@dataclass
class _Segmentation:
    """Stage *segment* output: balanced features ``x`` (h, w, F), the surround's own Lab colour
    ``ref_lab``, FCM memberships ``u`` (c, h, w) and prototypes ``v`` (c, F)."""

    x: np.ndarray
    ref_lab: np.ndarray
    u: np.ndarray
    v: np.ndarray


@dataclass
class _Clusters:
    """Stage *choose clusters* output: lip and skin cluster indices, the lip probability ``p``,
    the surround colour ``skin_ab`` and the lip-skin prototype distance ``sep``."""

    lip: int
    skin: int
    p: np.ndarray
    skin_ab: np.ndarray
    sep: float
    teeth: np.ndarray | None = None


@dataclass
class _Region:
    """Stage *regions* output: lip probability, the lip mask, corner estimates (patch px)."""

    p: np.ndarray
    mask: np.ndarray
    corners: tuple | None
    ends: tuple | None
    #: :func:`_lip_columns` of ``mask`` (for the outer fit)
    lip_cols: tuple | None = None
    #: the patch's L* (the lip line of a closed mouth, :func:`.shape.lip_line_height`)
    L: np.ndarray | None = None
    #: teeth joined the lip region (the mouth is open, whatever the colour opening fit says)
    teeth: bool = False
    #: the red above the opening against the red below it (:func:`_upper_share`), or None
    upper_share: float | None = None
    #: ``upper_share`` was measured on an open mouth (else on the lip line of a closed one)
    upper_open: bool = False
    #: the upper lip was placed from its population height (:func:`_place_upper_lip`): the
    #: corner line is the lower lip's top at its ends (``corners``), not the commissure walk's
    upper_placed: bool = False
    #: the lip-coloured region (``mask`` before the upper lip was placed; None: ``mask``)
    colour_mask: np.ndarray | None = None
    #: (left, right): the end walk of :func:`_mouth_ends` followed a mouth line beyond the lip
    #: region's end and stopped where it did, within its reach (False: it ran to its reach or
    #: the patch's edge, or found no line beside the lips)
    ends_found: tuple = (False, False)
    #: the face detector's mouth-corner half-width in patch px (None: no detector anchor)
    anchor_w: float | None = None


@dataclass
class _Fitted:
    """Stage *fit* output: the stable fit, the measurement widened to the mouth's ends, the
    corner line's height correction ``dy`` (patch px, down) and its centre row ``cy_line``."""

    fit: LipParams
    meas: LipParams
    dy: float | None = None
    cy_line: float | None = None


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


def _central_ellipse(PH: int, PW: int, up: float) -> np.ndarray:
    """``(PH, PW)`` bool: the central mouth ellipse of a patch (semi-axes w and 0.45 w around
    the predicted mouth centre)."""
    yy, xx = np.mgrid[0:PH, 0:PW]
    ex = (xx - PW / 2.0) / PATCH_W
    ey = (yy - up * PATCH_W) / (PATCH_W * 0.45)
    return (ex * ex + ey * ey) <= 1.0


def _mean_weights(central: np.ndarray, around: np.ndarray) -> np.ndarray:
    """``(PH * PW, 2)``: the weights of the means over ``central`` and ``around``."""
    wts = np.stack([central.ravel(), around.ravel()], axis=1).astype(np.float64)
    wts /= np.maximum(wts.sum(axis=0), 1.0)
    return wts


@lru_cache(maxsize=8)
def _patch_masks(PH: int, PW: int, up: float):
    """The constants of a patch geometry (the patch is a fixed size in mouth widths, so there
    are only a few): ``(central, around, mean_weights)`` with the central ellipse and its
    surround ``(PH, PW)`` bool and ``mean_weights`` ``(PH * PW, 2)`` float64, whose product
    with flattened memberships gives their means inside and around the ellipse. Read-only."""
    central = _central_ellipse(PH, PW, up)
    around = ~central
    wts = _mean_weights(central, around)
    for a in (central, around, wts):
        a.flags.writeable = False
    return central, around, wts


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
    xc = np.ascontiguousarray(x.transpose(2, 0, 1))  # feature-major: one row a feature
    d = np.abs(xc[:, :, 1:] - xc[:, :, :-1]).reshape(x.shape[-1], -1)
    mad = np.maximum(1.4826 / math.sqrt(2.0) * median_rows(d), SPREAD_FLOOR)
    w = 1.0 / mad
    return (w / np.exp(np.log(w).mean())).astype(np.float32)


def _clip01(v: float) -> float:
    """``float(np.clip(v, 0, 1))`` of a scalar, without the array machinery."""
    return float(min(max(v, 0.0), 1.0))


def _hue_chroma(lab_ab: np.ndarray) -> tuple[float, float]:
    a, b = float(lab_ab[0]), float(lab_ab[1])
    return math.degrees(math.atan2(b, a)), math.hypot(a, b)


def _percentile(a: np.ndarray, q: float) -> float:
    """``float(np.percentile(a, q))`` of a float array (its default linear interpolation, the
    same value: the arithmetic in the array's own precision, as numpy does it) from one
    single-index ``np.partition`` (the two order statistics it interpolates between)."""
    v = a.ravel()
    n = v.size
    ft = v.dtype.type
    idx = (n - 1) * (ft(q) / ft(100))  # the virtual index, in the array's precision
    if idx >= n - 1:
        return float(v.max())
    lo = int(math.floor(idx))
    part = np.partition(v, lo + 1)  # one index: the lo-th value is the largest below it
    x0, x1 = part[: lo + 1].max(), part[lo + 1]
    t = idx - ft(lo)
    d = x1 - x0  # numpy's _lerp: from the nearer end, so t = 1 gives x1 exactly
    return float(x1 - d * (1 - t) if t >= 0.5 else x0 + d * t)


def _lip_columns(mask: np.ndarray):
    """``(cols, top, bot)`` of a lip mask ``(H, W)``: the columns holding lip pixels and the
    first and last lip row in each."""
    H = mask.shape[0]
    cols = np.nonzero(mask.any(axis=0))[0]
    m = mask[:, cols]
    return cols, np.argmax(m, axis=0), H - 1 - np.argmax(m[::-1], axis=0)


def _mouth_ends(
    L: np.ndarray,
    mask: np.ndarray,
    L_skin: float,
    p: np.ndarray,
    drift: int = 2,
    lip_cols=None,
    commissure=None,
    found: list | None = None,
):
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

    The corner's *height* is followed from the commissure when ``commissure`` (the
    ``(x_l, y_l, x_r, y_r)`` of :func:`_line_corners`: the darkest point of the mouth line
    beside each lip end) is given. A walk that starts at the darkest pixel of the lip region's
    end column starts, in an open mouth, on the shadow along the lower lip's edge (that column
    holds the lower lip and the dark gap above it), follows that edge and puts the corner
    low: the corner lift falls as the jaw opens (benchmarks/lips_corners.py: the tracked
    corners' error against the reference correlated -0.45 with the opening). So the height
    walk starts on the commissure point, which lies on the line between the two lip ends, and
    follows the mouth line outward with the same rule over the same total reach; the corner's
    *extent* (x, so the mouth width) stays the walk from the lip region's end. Each end height
    is sub-pixel (:func:`_tip_height`).

    ``found``: a list that gets, for the left then the right end, whether the extent walk
    followed a mouth line beyond the lip region's end and stopped where that line did (two
    columns without lip or dark), within its reach (False: it ran to its reach or the patch's
    edge, or stopped at once: no line beside the lips).
    """
    H, W = mask.shape
    cols, top, bot = _lip_columns(mask) if lip_cols is None else lip_cols
    if len(cols) < 4:
        return None
    xl, xr = int(cols[0]), int(cols[-1])
    L_slit = _percentile(L[int(top.min()) : int(bot.max()) + 1, xl : xr + 1], 5.0)
    if L_skin - L_slit < 4.0:
        return None
    dk = (L_skin - L) / (L_skin - L_slit)  # 0 at skin, 1 at the slit
    dark = dk > 0.5
    ev = dark | (p > 0.5)
    half = 0.5 * (xr - xl)
    lim = max(int(0.7 * half), 1)

    def walk(x: int, y: int, step: int, n: int) -> tuple[int, int]:
        """Follow the mouth line from ``(x, y)`` for at most ``n`` columns: (last x, its row)."""
        last, ly, miss = x, y, 0
        stopped[0] = False
        for _ in range(n):
            x += step
            if x < 0 or x >= W:
                break
            r0 = max(y - drift, 0)
            r1 = min(y + drift + 1, H)
            if ev[r0:r1, x].any():
                seg = dk[r0:r1, x]
                yy = r0 + int(np.argmax(seg))
                if seg[yy - r0] > 0.5:  # dark
                    y = yy
                last, ly, miss = x, y, 0
            else:
                miss += 1
                if miss > 1:
                    stopped[0] = True
                    break
        return last, ly

    out: list[float] = []
    stopped = [False]
    for x0, j, step, side in ((xl, 0, -1, 0), (xr, -1, 1, 2)):
        r0 = int(top[j])
        col = slice(r0, int(bot[j]) + 1)
        y = (
            r0 + int(np.argmax(dk[col, x0]))
            if dark[col, x0].any()
            else int(0.5 * (top[j] + bot[j]))
        )
        last, ly = walk(x0, y, step, lim)
        if found is not None:  # stopped where the line did, beyond the lip region's end
            found.append(stopped[0] and last != x0)
        xc = -1 if commissure is None else int(round(float(commissure[side])))
        if 0 <= xc < W and (xc - x0) * step >= 0:  # at or beyond the lip region's end
            yc0 = min(max(int(round(float(commissure[side + 1]))), 0), H - 1)
            xt, yt = walk(xc, yc0, step, lim - abs(xc - x0))
        else:
            xt, yt = last, ly
        out += [last + 0.5 * step, _tip_height(dk, dark, xt, yt, 2 * drift)]
    return out[0], out[1], out[2], out[3]


def _upper_share(lip: np.ndarray, lip_cols, L: np.ndarray | None = None) -> float | None:
    """The red above the mouth's opening (or, closed, above its lip line) against the red
    below it, in the central columns.

    ``lip`` ``(H, W)`` bool: the lip-coloured pixels (p > 0.5; teeth are not); ``lip_cols``:
    :func:`_lip_columns` of the lip region (which may hold teeth); ``L`` ``(H, W)`` the patch's
    lightness. In the central half of the region's columns:

    - *open mouth*: in each column that holds non-lip pixels between its first and last lip
      row (dark or teeth), the lip rows above the first of them and below the last;
    - *closed mouth* (fewer than 3 such columns; needs ``L``): the lips meet at the dark
      crease between them (the lip line, as in :func:`.shape.lip_line_height`), the darkest
      row of the column between its first and last lip row; the lip rows above and below it.
      A closed mouth whose upper lip has no colour of its own has its crease at the red
      region's top (the red is the lower lip), which gives a share near 0; a red upper lip
      puts the crease inside the region.

    Returns the ratio of the medians, or None with fewer than 3 columns."""
    cols, top, bot = lip_cols
    if len(cols) < 4:
        return None
    c0, c1 = float(cols[0]), float(cols[-1])
    sel = np.abs(cols - 0.5 * (c0 + c1)) <= 0.25 * (c1 - c0)
    cc, t, b = cols[sel], top[sel], bot[sel]
    if len(cc) < 3:
        return None
    H = lip.shape[0]
    rows = np.arange(H)[:, None]
    inside = (rows >= t) & (rows <= b)
    sub = lip[:, cc]
    non = ~sub & inside
    has = non.any(axis=0)
    if int(has.sum()) >= 3:
        first = np.argmax(non, axis=0)[has]
        last = H - 1 - np.argmax(non[::-1], axis=0)[has]
        up = float(np.median(first - t[has]))
        lo = float(np.median(b[has] - last))
        return up / max(lo, 1.0)
    if L is None:
        return None
    k = np.argmin(np.where(inside, L[:, cc], np.inf), axis=0)  # the crease row of each column
    lip_in = sub & inside
    above = (lip_in & (rows < k)).sum(axis=0)
    below = (lip_in & (rows > k)).sum(axis=0)
    return float(np.median(above)) / max(float(np.median(below)), 1.0)


def _place_upper_lip(p: np.ndarray, mask: np.ndarray, lip_cols, red_cols, w_px: float):
    """Lip map with the upper lip placed from its population height, for an upper lip without
    colour of its own (UPPER_MIN_SHARE): ``(p, mask, corners)``.

    The red region is then the lower lip and, in an open mouth, the mouth's inside seen above
    the opening. In each column the red above the first non-lip run (the opening) becomes
    opening, and a band of the upper vermilion's height, UPPER_VERMILION mouth widths at the
    midline (``w_px``: the mouth half-width, patch px) falling off as sqrt(1 - (x/w)^2) toward
    the corners, is lip above the region's top (the upper lip's inner edge is the top of the
    mouth's inside). Below the opening (closed: in the whole red) the red taller than a lower
    lip, LOWER_VERMILION mouth widths, is the lower lip at its bottom and the mouth's inside
    above it: opening too, its edge sub-pixel at the lower lip's top. The corners: the ends of the red region ``red_cols`` (its columns, first
    and last rows: :func:`_lip_columns`) at the height of its top there, where the lower lip
    meets the upper one (its middle lies below the corner line: the lower lip's ends curve
    down from the commissure)."""
    cols, top, bot = lip_cols
    H = p.shape[0]
    lip = p > 0.5
    rows = np.arange(H)[:, None]
    sub = lip[:, cols]
    non = ~sub & (rows >= top) & (rows <= bot)
    has = non.any(axis=0)
    first = np.where(has, np.argmax(non, axis=0), top)
    p2, m2 = p.copy(), mask.copy()
    inside = (rows >= top) & (rows < first)  # the red above the opening: the mouth's inside
    blk = p2[:, cols]
    mk = m2[:, cols]
    # the red below the opening (closed: the whole red) taller than a lower lip
    # (LOWER_VERMILION): the mouth's inside above the lower lip, opening
    last = np.where(has, H - 1 - np.argmax(non[::-1], axis=0), top - 1)  # the opening's end
    y_in = _crossing_bottom(p, bot, cols) - LOWER_VERMILION * 2.0 * w_px  # the lower lip's top
    a1 = np.floor(y_in).astype(int)
    ex = (a1 > last) & (a1 < bot)  # red taller than a lower lip below the opening
    inside |= ex & (rows > last) & (rows <= a1)
    blk[inside] = 0.0
    mk[inside] = False
    if ex.any():
        # the sub-pixel edge at y_in: the fit's opening ends at the 0.5 crossing between rows
        # a1 and a1 + 1, at a1 + (0.5 - p[a1]) / (p[a1 + 1] - p[a1])
        j = np.nonzero(ex)[0]
        phi = y_in[j] - a1[j]
        hi = phi >= 0.5
        blk[a1[j], j] = np.where(hi, 0.0, (0.5 - phi) / np.maximum(1.0 - phi, 1e-6))
        blk[a1[j] + 1, j] = np.where(hi, 0.5 / np.maximum(phi, 0.5), 1.0)
    rc, rt = red_cols[0], red_cols[1]
    xc = 0.5 * (float(rc[0]) + float(rc[-1]))
    t_u = UPPER_VERMILION * 2.0 * w_px * np.sqrt(np.maximum(1.0 - ((cols - xc) / w_px) ** 2, 0.0))
    new_top = top - t_u
    band = (rows >= np.floor(new_top)) & (rows < top)
    blk[band] = 1.0
    mk[band] = True
    # the sub-pixel edge of the band: the top row's share of lip
    r0 = np.floor(new_top).astype(int)
    okr = (r0 >= 0) & (r0 < top)
    frac = 1.0 - (new_top - r0)
    blk[r0[okr], np.nonzero(okr)[0]] = np.maximum(0.5 + 0.5 * frac[okr], 0.5001)
    blk[np.maximum(r0[okr] - 1, 0), np.nonzero(okr)[0]] = 0.5 * frac[okr]
    p2[:, cols] = blk
    m2[:, cols] = mk
    k = min(2, len(rc))
    corners = (
        float(rc[0]) - 0.5,
        float(rt[:k].mean()) - 0.5,
        float(rc[-1]) + 0.5,
        float(rt[-k:].mean()) - 0.5,
    )
    return p2, m2, corners


def _tip_height(dk: np.ndarray, dark: np.ndarray, x: int, y: int, reach: int) -> float:
    """Sub-pixel height of the mouth line in column ``x`` at the end of the corner walk.

    The walk follows the single darkest row (an integer row: one patch pixel is 1/32 of the
    mouth width, so two corners quantised to rows move the corner lift in steps of 0.015 mouth
    widths), and in an open mouth that row lies wherever the shadow beside the teeth is
    deepest. The commissure at the walk's end is a short run of dark pixels; its height is the
    darkness-weighted centroid of the contiguous dark run through ``y`` (at most ``reach`` rows
    either side), the same rule for any face and light since ``dk`` is scaled between the
    face's own skin and mouth slit. Falls back to ``y`` when the pixel is not dark.
    """
    H = dk.shape[0]
    if not dark[y, x]:
        return float(y)
    lo, hi = max(y - reach, 0), min(y + reach + 1, H)
    col = dark[lo:hi, x]
    k = y - lo
    # the contiguous run of dark rows through row y
    a = k - int(np.argmin(col[k::-1])) + 1 if not col[: k + 1].all() else 0
    b = k + int(np.argmin(col[k:])) - 1 if not col[k:].all() else len(col) - 1
    wgt = dk[lo + a : lo + b + 1, x]
    return float(lo + a + (np.arange(b - a + 1) * wgt).sum() / max(float(wgt.sum()), 1e-9))


def _line_corners(L: np.ndarray, mask: np.ndarray, L_skin: float, band: int = 2, lip_cols=None):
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
    bmin = L[rows, xs[None, :]].min(axis=0)  # (W,)
    L_slit = float(np.median(bmin[cols]))
    if L_skin - L_slit < 4.0:
        return None
    thr = L_slit + 0.5 * (L_skin - L_slit)
    half = 0.5 * (xr - xl)
    lim = max(int(0.8 * half), 1)

    below = bmin < thr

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
        y0 = min(max(int(ys[int(xc)]), 0), H - 1)  # the line may leave the patch
        r0 = max(y0 - reach, 0)
        prof = L[r0 : max(min(y0 + reach + 1, H), r0), cs].mean(axis=1)
        return float(r0 + int(np.argmin(prof)))

    return float(cl), corner_y(cl, -1), float(cr), corner_y(cr, 1)


class LipAnalyzer:
    """Frame-by-frame lip analysis for live use: ``process(frame_bgr, time) -> LipFrame``.

    Keeps the tracking state (mouth pose, colour prototypes, the face's skin colour) between
    calls. ``smooth=True`` adds a causal One-Euro filter (low lag) for live display;
    :func:`analyze_video` instead smooths offline with a centred filter.
    """

    #: the face's red above the opening against the red below it (UPPER_MIN_SHARE), None
    #: before the face's first measurement
    _upper_share: float | None = None
    _upper_open = False

    def __init__(
        self,
        smooth: bool = False,
        detector: YuNetDetector | FaceDetector | None = None,
        contour_points: int = 20,
    ):
        self.detector = detector or default_detector()
        self.fcm = SpatialFCM(c=3, m=2.0, tol=1e-2, max_iter=30)
        self.smooth = smooth
        self.n_contour = contour_points
        self.frame_index = 0
        self._lost = 0  # consecutive frames without lips (paces re-detection)
        self._shift_first: float | None = None  # ACQUIRE_SHIFTS entry that last succeeded
        self.timings: dict[str, float] = {}
        self.counts: dict[str, int] = {}  # how many times each timed stage ran
        self.debug: dict | None = None  # a dict: the last patch and clusters are put in it
        # the face's red above the opening against the red below it (UPPER_MIN_SHARE): the
        # face's own, kept while the tracker re-acquires it, forgotten when no face is seen
        self._upper_share: float | None = None
        self._upper_open = False  # the face's share was measured on an open mouth
        self.reset()

    def reset(self) -> None:
        """Forget the tracked mouth (next frame re-detects)."""
        self._pose: _Pose | None = None
        self._proto: np.ndarray | None = None
        self._skin_ab: np.ndarray | None = None
        self._face_w: float | None = None
        self._face_angle: float | None = None
        self._anchor_w: float | None = None  # detector's mouth half-width (patch scale)
        self._mouth_off: np.ndarray = np.zeros(
            2
        )  # mouth centre - face centre, face axes, face sizes
        self._prior_off: np.ndarray = np.zeros(
            2
        )  # tracked mouth - detector's mouth at acquisition (same)
        # the same offset at the last detection with mouth points (acquisition or verification),
        # None without one (a Haar box): the detector agreement of the confidence
        self._det_off: np.ndarray | None = None
        # tracked corner-line angle - the detector's roll at acquisition (radians), None
        # without a detector roll (a Haar box): the reference of the turn check (VERIFY_TURN)
        self._turn_off: float | None = None
        self._verified = -math.inf
        self._euro: _OneEuro | None = None
        self._last_wh: tuple[float, float] | None = None  # last found frame's (w, h1 + h2)

    def _verify(self, frame, pose: _Pose):
        """The face near where the tracked mouth ``pose`` implies it (FaceBox or None)."""
        a, size = self._face_angle or 0.0, self._face_w
        assert size is not None  # called once a face has been seen (_face_w set)
        c, s = math.cos(a), math.sin(a)
        ox, oy = self._mouth_off * size
        fc = pose.center - np.array([c * ox - s * oy, s * ox + c * oy])
        with self._timed("verify"):
            return self.detector.detect_near(frame, fc, size, a)

    def _consistent(self, pose: _Pose, box) -> bool:
        """Is the tracked mouth ``pose`` the mouth of the face ``box``? (VERIFY_TOL, VERIFY_W)

        The tracked centre is compared with the detector's mouth moved by the offset between
        the two seen at acquisition (``_prior_off``): the detector's mouth points have a bias
        of their own for each face (a moustache lifts them), which is not drift."""
        (mc, mw, _) = box.mouth()
        c, s = math.cos(box.angle), math.sin(box.angle)
        d = (pose.center - np.asarray(mc)) / box.size
        dx, dy = c * d[0] + s * d[1], -s * d[0] + c * d[1]
        dx, dy = dx - self._prior_off[0], dy - self._prior_off[1]
        if box.landmarks is not None and not (
            VERIFY_CORNER_W[0] <= pose.w / max(mw, 1e-6) <= VERIFY_CORNER_W[1]
        ):
            return False
        return (
            abs(dx) <= VERIFY_TOL
            and abs(dy) <= VERIFY_TOL
            and VERIFY_W[0] <= pose.w / box.size <= VERIFY_W[1]
        )

    def _turned(self, pose: _Pose, box) -> bool:
        """Has the tracked corner line ``pose`` turned from the face ``box`` since acquisition?
        (VERIFY_TURN; False for a box without a measured roll, the Haar fallback.)"""
        if box.landmarks is None or self._turn_off is None:
            return False
        turn = _wrap_angle(pose.angle - box.angle - self._turn_off)
        return abs(turn) > math.radians(VERIFY_TURN)

    @staticmethod
    def _mouth_offset(center, box) -> np.ndarray | None:
        """``center`` (a mouth centre, image px) minus the mouth of ``box`` in the face's axes
        (x along the eye line, y down the face), face sizes; None for a box without mouth
        points (the Haar fallback: its mouth is a face proportion, not a measurement)."""
        if box.landmarks is None:
            return None
        c, s = math.cos(box.angle), math.sin(box.angle)
        d = (np.asarray(center, dtype=np.float64) - np.asarray(box.mouth()[0])) / box.size
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])

    def _doubtful(self, res) -> bool:
        """Is the frame's measurement ``res`` a jump from the tracked pose (DOUBT_W, DOUBT_MOVE)?"""
        rec, pose = res[0], self._pose
        if rec.w is None or pose is None:
            return False
        r = rec.w / max(pose.w, 1e-6)
        move = math.hypot(rec.center[0] - pose.center[0], rec.center[1] - pose.center[1])
        return not (1.0 / DOUBT_W <= r <= DOUBT_W) or move > DOUBT_MOVE * pose.w

    # -- main entry -------------------------------------------------------------------------
    def process(self, frame_bgr: np.ndarray, t: float | None = None) -> LipFrame:
        """Analyse one BGR ``uint8`` frame ``(h, w, 3)``; ``t`` its time in seconds.

        Never raises on a frame: a failure inside the analysis becomes a not-found frame whose
        ``reason`` names the exception, and the tracker starts afresh on the next frame."""
        idx = self.frame_index
        self.frame_index += 1
        if t is None:
            t = float(idx)
        self._why: str | None = None
        try:
            return self._process(frame_bgr, idx, float(t))
        except Exception as exc:  # issue 10 item 4: never a traceback on a frame
            self.reset()
            self._lost += 1
            msg = str(exc).splitlines()[0] if str(exc) else ""
            return LipFrame(
                frame=idx, time=float(t), reason=f"error: {type(exc).__name__}: {msg}"[:160]
            )

    def _fail(self, reason: str):
        """Record why the current frame has no lips (first reason wins); returns None."""
        if self._why is None:
            self._why = reason
        return None

    def _process(self, frame_bgr, idx: int, t: float) -> LipFrame:
        if (
            not isinstance(frame_bgr, np.ndarray)
            or frame_bgr.dtype != np.uint8
            or frame_bgr.ndim not in (2, 3)
            or frame_bgr.shape[0] < 16
            or frame_bgr.shape[1] < 16
            or (frame_bgr.ndim == 3 and frame_bgr.shape[2] != 3)
        ):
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
            elif self._face_w is not None and (
                t - self._verified >= VERIFY_PERIOD or self._doubtful(res)
            ):
                box = self._verify(frame_bgr, res[1])
                self._verified = t
                if box is not None and not self._consistent(res[1], box):
                    res = self._fail("the mouth drifted from the face")
                    self.reset()
                elif box is not None and self._turned(res[1], box):
                    res = self._fail("the corner line turned from the face's roll")
                    self.reset()
                else:
                    if box is not None and box.landmarks is not None:
                        self._anchor_w = box.mouth()[1]
                        self._det_off = self._mouth_offset(res[1].center, box)
                        self._pose.w = res[1].w = self._anchor_w
                    box = None
        if res is None:
            # Re-detection while lost: the first REDETECT_FULL frames try every roll angle;
            # after that a single angle every REDETECT_EVERY-th frame, cycling through the angles, so a
            # scene without a face costs a fraction of a detection per frame and a face that
            # comes back is found within REDETECT_EVERY x (number of angles) frames.
            lost = self._lost - REDETECT_FULL  # < 0: still in the full-search frames
            angles = self.detector.angles
            ran = False
            if box is None and (lost < 0 or lost % REDETECT_EVERY == 0):
                with self._timed("detect"):
                    box = self.detector.detect(
                        frame_bgr,
                        None if lost < 0 else [angles[(lost // REDETECT_EVERY) % len(angles)]],
                    )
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
                # the prior, then lower (see ACQUIRE_SHIFTS); the shift that found this face's
                # mouth last time first (the detector's bias is the face's own, e.g. a moustache)
                shifts = (
                    ACQUIRE_SHIFTS
                    if self._shift_first is None
                    else (self._shift_first,)
                    + tuple(k for k in ACQUIRE_SHIFTS if k != self._shift_first)
                )
                # An acquisition fit is reported only once confirmed: the analysis of a patch
                # centred on the found mouth (the refinement) must find the lips again. A fit
                # that is not the mouth (the nostrils' shadow over the upper lip, a crease)
                # sits off-centre in its own patch and is lost there; the next shift is tried
                # then. A refinement lost to a width gate (SCALE_GATES) is a disagreement of
                # scale between the colour mouth and the detector's corners, which no other
                # position cures: no further shift then. When no shift is confirmed, the first
                # unconfirmed fit is reported with its confidence scaled by UNCONFIRMED_CONF
                # (the state restored to its own).
                fallback = None
                for k in shifts:
                    c0 = np.array(mc, dtype=np.float64) + k * mw * np.array(
                        [-math.sin(ma), math.cos(ma)]
                    )
                    # lazy: the record (its opening fit) only if the refinement fails
                    lz = self._analyse(frame_bgr, _Pose(c0, mw, ma), initial=True, lazy=True)
                    if lz is None:
                        continue
                    state, why = (self._proto, self._skin_ab), self._why
                    self._why = None  # the refinement's own reason
                    res = self._analyse(frame_bgr, lz[1], initial=False)
                    if res is not None:
                        self._shift_first = k
                        break
                    why, self._why = self._why, why or self._why
                    if fallback is None:
                        fallback = (lz, state, k)
                    if why in SCALE_GATES:
                        break
                if res is None and fallback is not None:
                    lz, (self._proto, self._skin_ab), self._shift_first = fallback
                    res = (lz[0](), lz[1])
                    res[0].confidence *= UNCONFIRMED_CONF
                if res is not None:
                    d = (res[1].center - np.asarray(mc)) / box.size
                    self._prior_off = np.array([ca * d[0] + sa * d[1], -sa * d[0] + ca * d[1]])
                    self._det_off = self._mouth_offset(res[1].center, box)
                    self._turn_off = (
                        None if box.landmarks is None else _wrap_angle(res[1].angle - box.angle)
                    )
                if res is None:
                    self.reset()
            elif ran:
                self._why = "no face"
                self._shift_first = None  # the next face may be another person
                self._upper_share = None
                self._upper_open = False
        if res is None:
            self._lost += 1
            self._last_wh = None
            return LipFrame(frame=idx, time=t, reason=self._why or "lost (re-detection paced)")
        self._lost = 0
        rec, pose = res
        self._pose = pose
        # Temporal consistency (presence stage): a real mouth changes its width and lip height
        # little between two frames at video rates, so a jump lowers the confidence (by
        # e^-1 for a jump of JUMP_SCALE: log-ratio of w plus the change of h1 + h2 in w).
        assert rec.w is not None and rec.h1 is not None and rec.h2 is not None
        h = rec.h1 + rec.h2
        if self._last_wh is not None:
            w0, h0 = self._last_wh
            jump = abs(math.log(max(rec.w, 1e-6) / max(w0, 1e-6))) + abs(h - h0) / max(rec.w, 1e-6)
            rec.confidence = float(rec.confidence * math.exp(-jump / JUMP_SCALE))
        # Agreement with the face detector (presence stage): the colour fit's mouth against the
        # mouth points of the last detection (acquisition, verification); beyond the
        # detector's own scatter (AGREE_TOL face sizes) one of the two cues is wrong, and the
        # confidence falls as a Gaussian of the excess (e^-1 at twice AGREE_TOL, the drift
        # limit VERIFY_TOL). (A moustache hides the upper lip from both: its lips are found
        # lower than the detector's points and measured worse.)
        if self._det_off is not None:
            ex = max(math.hypot(*self._det_off) - AGREE_TOL, 0.0) / AGREE_TOL
            rec.confidence = float(rec.confidence * math.exp(-ex * ex))
        self._last_wh = (rec.w, h)
        rec.frame, rec.time = idx, t
        if self.smooth:
            rec = self._one_euro(rec, t)
        # contours of the record returned only (an acquisition analyses the frame twice)
        self._attach_contours(rec)
        return rec

    # -- one frame at a known pose: the stages --------------------------------------------------
    @contextmanager
    def _timed(self, stage: str):
        """Adds the wall time of the block to ``timings[stage]`` (seconds)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[stage] = self.timings.get(stage, 0.0) + time.perf_counter() - t0
            self.counts[stage] = self.counts.get(stage, 0) + 1

    def _analyse(self, frame, pose: _Pose, initial: bool, lazy: bool = False):
        """Lips at ``pose`` in ``frame``: ``(LipFrame, next pose)`` or None (the reason is
        recorded by :meth:`_fail`). ``initial``: right after a detection (wider tolerances).
        ``lazy``: the record is returned as a function that makes it, and the opening fit (the
        costliest stage, which the state for the next analysis does not depend on) runs only
        when it is called: an acquisition's first analysis, whose record the refinement on
        the same frame replaces when that succeeds."""
        with self._timed("warp"):
            patch = self._cut_patch(frame, pose, initial)
        if patch is None:
            return self._fail("patch outside the frame")
        with self._timed("features"):
            x, ref_lab, sc = self._features(patch)
        with self._timed("fcm"):
            seg = self._segment(x, ref_lab, sc, initial)
        cl = self._choose_clusters(patch, seg)
        if cl is None or not self._colour_gates(seg, cl, initial):
            return None
        with self._timed("regions"):
            region = self._lip_region(patch, seg, cl)
        if region is None:
            return self._fail("no lip region near the mouth")
        with self._timed("fit"):
            fitted = self._fit(region)
        if fitted is None:
            return self._fail("lip model fit failed")
        # the shape gates read the outer fit only (the opening fit moves neither w nor the
        # corner line's angle): a rejected fit costs no opening fit
        if not self._shape_gates(fitted.fit, patch, pose, initial, region, cl, fitted.meas.w):
            return None
        with self._timed("finish"):
            make, nxt = self._to_image(patch, pose, fitted.fit, region, seg, cl, initial)

        def record() -> LipFrame:
            with self._timed("region"):  # the opening fit and the record made from it
                return make(self._opening(region, fitted))

        return (record if lazy else record()), nxt

    def _cut_patch(self, frame, pose: _Pose, initial: bool) -> _Patch | None:
        """Stage *patch*: the rotation-normalised mouth patch (PATCH_W px per half-width),
        area-averaged first when the mouth is large so the warp does not alias."""
        import cv2

        ext = (INIT_X, INIT_UP, INIT_DOWN) if initial else (PATCH_X, PATCH_UP, PATCH_DOWN)
        A, (PW, PH), S = _patch_affine(pose, *ext)
        M = A
        src = frame
        if S < AREA_AVERAGE_BELOW:
            Ainv = cv2.invertAffineTransform(A)
            corners = Ainv @ np.array([[0, 0, 1], [PW, 0, 1], [0, PH, 1], [PW, PH, 1]], float).T
            x0 = int(max(math.floor(corners[0].min()) - 2, 0))
            y0 = int(max(math.floor(corners[1].min()) - 2, 0))
            x1 = int(min(math.ceil(corners[0].max()) + 2, frame.shape[1]))
            y1 = int(min(math.ceil(corners[1].max()) + 2, frame.shape[0]))
            if x1 - x0 < 4 or y1 - y0 < 4:
                return None
            f = S * 1.6  # downsample to 1.6x the patch resolution, then warp
            nw, nh = max(int(round((x1 - x0) * f)), 2), max(int(round((y1 - y0) * f)), 2)
            src = cv2.resize(frame[y0:y1, x0:x1], (nw, nh), interpolation=cv2.INTER_AREA)
            fx, fy = nw / (x1 - x0), nh / (y1 - y0)
            # patch = A (img) and img = (small / f) + (x0, y0)
            M = A.copy()
            M[:, 0] = A[:, 0] / fx
            M[:, 1] = A[:, 1] / fy
            M[:, 2] = A[:, 2] + A[:, :2] @ np.array([x0, y0], float)
        img = cv2.warpAffine(
            src, M, (PW, PH), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        central, around, wts = _patch_masks(PH, PW, ext[1])
        return _Patch(img=img, A=A, S=S, up=ext[1], central=central, around=around, mean_wts=wts)

    def _features(self, patch: _Patch):
        """Stage *segment* (features): skin-referenced white balance (the surround of the mouth
        becomes neutral grey) and the per-feature contrast normalisation."""
        x, ref_lab = lip_features_balanced(patch.img, patch.around, l_weight=L_WEIGHT)
        return x, ref_lab, _feature_scale(x, patch.around)

    def _segment(self, x, ref_lab, sc, initial: bool) -> _Segmentation:
        """Stage *segment*: spatial FCM (c = 3), warm-started from the last frame's prototypes."""
        v0 = None if initial or self._proto is None else self._proto * sc
        u, v, _ = self.fcm.fit(x * sc, v0, max_iter=None if v0 is None else FCM_WARM_ITER)
        return _Segmentation(x=x, ref_lab=ref_lab, u=u, v=v / sc)

    def _choose_clusters(self, patch: _Patch, seg: _Segmentation) -> _Clusters | None:
        """Stage *choose clusters*. The lip cluster is the reddest (a*) of the clusters denser
        in the central mouth ellipse than around it (by DENSER_INSIDE): position decides which
        clusters can be lips, colour which of them. Skin: the other cluster with the most
        membership around the mouth."""
        u, v = seg.u, seg.v
        inside, outside = (u.reshape(u.shape[0], -1) @ patch.mean_wts).T
        if self.debug is not None:
            self.debug.update(patch=patch.img, u=u, v=v, inside=inside, outside=outside)
        cand = np.nonzero(inside > outside * DENSER_INSIDE)[0]
        if len(cand) == 0:
            return self._fail("no cluster denser at the mouth")
        lip = int(cand[np.argmax(v[cand, 1])])
        others = [i for i in range(u.shape[0]) if i != lip]
        skin = others[int(np.argmax(outside[others]))]
        dv = v[lip] - v[skin]
        p = u[lip]
        # Teeth are opening, never lips: much lighter than the face's skin and near-neutral
        # after the skin-referenced white balance (TEETH_DL, TEETH_CHROMA). A bright, unsaturated
        # pixel can join the lip cluster when the lips are pale or the skin is dark; lightness
        # and neutrality decide there, not the cluster.
        L = seg.x[..., 0] / L_WEIGHT
        chroma = np.hypot(seg.x[..., 1], seg.x[..., 2])
        teeth = (L >= v[skin, 0] / L_WEIGHT + TEETH_DL) & (chroma <= TEETH_CHROMA)
        if teeth.any():
            p = np.where(teeth, 0.0, p)
        return _Clusters(
            lip=lip,
            skin=skin,
            p=p,
            skin_ab=seg.ref_lab[1:3],
            sep=math.sqrt(float(dv @ dv)),
            teeth=teeth,
        )

    def _colour_gates(self, seg: _Segmentation, cl: _Clusters, initial: bool) -> bool:
        """Stage *presence gates* (colour): a skin-coloured surround (SKIN_HUE, SKIN_CHROMA_MIN),
        lips redder than skin (LIP_REDDER), the surround still the face's own skin colour
        (SKIN_DRIFT, after the first frame)."""
        hue, chroma = _hue_chroma(cl.skin_ab)
        if not (SKIN_HUE[0] <= hue <= SKIN_HUE[1] and chroma >= SKIN_CHROMA_MIN):
            return bool(self._fail("surround is not skin-coloured"))
        if seg.v[cl.lip, 1] - seg.v[cl.skin, 1] < LIP_REDDER:
            return bool(self._fail("lips not redder than skin"))
        if (
            self._skin_ab is not None
            and not initial
            and np.hypot(*(cl.skin_ab - self._skin_ab)) > SKIN_DRIFT
        ):
            return bool(self._fail("surround colour left the face's skin"))
        return True

    def _lip_region(self, patch: _Patch, seg: _Segmentation, cl: _Clusters) -> _Region | None:
        """Stage *regions*: the connected components of p > 0.5 whose centroid lies in the
        predicted mouth box (REGION_BOX), without specks (REGION_MIN_AREA, REGION_MIN_SHARE of
        the largest); the mouth corners along the dark commissure line."""
        import cv2

        PH, PW = cl.p.shape
        mask = cl.p > 0.5
        _, lab_img, stats, cent = cv2.connectedComponentsWithStats(
            mask.view(np.uint8), connectivity=8
        )
        cx0, cy0 = PW / 2.0, patch.up * PATCH_W
        area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
        dxc = np.abs(cent[1:, 0] - cx0) / PATCH_W
        dyc = (cent[1:, 1] - cy0) / PATCH_W
        bx, by0, by1 = REGION_BOX
        ok = (area >= REGION_MIN_AREA) & (dxc <= bx) & (dyc >= by0) & (dyc <= by1)
        if not ok.any():
            return None
        ok &= area >= REGION_MIN_SHARE * area[ok].max()
        mask = np.concatenate([[False], ok])[lab_img]
        if cl.teeth is not None and cl.teeth.any():
            # Teeth that touch the lips are inside the mouth: the outer contour encloses them
            # (and the opening fit sees them as opening), also where the upper lip above them
            # is too thin or dark to segment.
            n_t, lab_t = cv2.connectedComponents(cl.teeth.view(np.uint8), connectivity=8)
            # the lips dilated by one pixel (8-neighbourhood): a 3x3 box sum of the 0/1 mask
            # (a fraction of cv2.dilate's set-up cost on a patch this small)
            near = (
                cv2.boxFilter(
                    mask.view(np.uint8), -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT
                )
                > 0
            )
            touch = np.zeros(n_t, bool)
            touch[np.unique(lab_t[near & cl.teeth])] = True
            touch[0] = False
            # ... and that lie within the lips' bounding box (TEETH_INSIDE of their pixels): a
            # bright neutral highlight on the chin or cheek that touches the lips is not teeth
            ys, xs = np.nonzero(mask)
            box = np.zeros_like(mask)
            y0, y1 = int(ys.min()), int(ys.max()) + 1
            box[y0:y1, xs.min() : xs.max() + 1] = True
            tot = np.maximum(np.bincount(lab_t.ravel(), minlength=n_t), 1)
            inside = np.bincount(lab_t[box], minlength=n_t)
            # When the upper lip has no colour of its own (pigmented like the skin, or under a
            # moustache) the red region is the lower lip alone and the teeth stand above its
            # box: teeth within the lips' columns and above them by at most the box's own
            # height are the mouth's too (position decides: the lower lip is always red, a
            # highlight on the chin lies below it, one on a cheek beside it). They widen the
            # region that the outer model is fitted to, not the one the corners are walked
            # from (whose ends stay the red lips').
            # (and inside the central mouth ellipse: a highlight on the skin above the upper
            # lip lies beyond it)
            box[max(2 * y0 - y1, 0) : y0] = box[y0]
            above = np.bincount(lab_t[box & patch.central], minlength=n_t)
            core = touch & (inside >= TEETH_INSIDE * tot)
            joined = core | (touch & (above >= TEETH_INSIDE * tot))
            mask_c = mask | core[lab_t]
            mask = mask | joined[lab_t]
            teeth = bool(joined.any())
        else:
            mask_c = mask
            teeth = False
        L, L_skin = seg.x[..., 0] / L_WEIGHT, float(seg.v[cl.skin, 0] / L_WEIGHT)
        lip_cols = _lip_columns(mask_c)
        corners = _line_corners(L, mask, L_skin, lip_cols=lip_cols)
        ends_found: list = []
        ends = _mouth_ends(
            L, mask, L_skin, cl.p, lip_cols=lip_cols, commissure=corners, found=ends_found
        )
        # the outer model is fitted to ``mask`` (with the teeth above the red lips)
        fit_cols = lip_cols if mask_c is mask else _lip_columns(mask)
        share = _upper_share(cl.p > 0.5, fit_cols)  # an open mouth's
        share_open = share is not None
        if not share_open:
            share = _upper_share(cl.p > 0.5, fit_cols, L)  # a closed mouth's
        # the face's share; a face not yet measured has this frame's (the share of a closed
        # mouth is measured too), else the population's
        known = self._upper_share
        if known is None:
            known = share if share is not None and share < UPPER_SURE else UPPER_PRIOR
        region = _Region(
            p=cl.p,
            mask=mask,
            corners=corners,
            ends=ends,
            lip_cols=fit_cols,
            L=L,
            teeth=teeth,
            upper_share=share,
            upper_open=share_open,
            ends_found=tuple(ends_found),
        )
        if known >= UPPER_MIN_SHARE:
            return region
        p2, m2, corners = _place_upper_lip(cl.p, mask, fit_cols, lip_cols, float(PATCH_W))
        anchor_w = getattr(self, "_anchor_w", None)  # (tests build analysers without __init__)
        return replace(
            region,
            p=p2,
            mask=m2,
            corners=corners,
            lip_cols=_lip_columns(m2),
            upper_placed=True,
            colour_mask=mask,
            anchor_w=None if anchor_w is None else anchor_w * patch.S,
        )

    def _fit(self, region: _Region) -> _Fitted | None:
        """Stage *fit*: Liew's model fitted to the lip region (the stable fit, which drives the
        tracked pose), then widened to the mouth's ends followed through the dark commissure
        (w and the corner line's height; the angle stays the stable fit's: feeding these back
        into the pose makes tracking drift)."""
        fit = fit_lip_map(region.p, region.mask, corners=region.corners, lip_cols=region.lip_cols)
        if fit is None:
            return None
        ends = region.ends
        ca, ta = math.cos(fit.angle), math.tan(fit.angle)
        if region.upper_placed:
            # the red region is the lower lip, which is symmetric about the mouth's centre: the
            # mouth's ends lie beyond it by the same length on both sides (a walk through one
            # side of a dark moustache would shift the mouth sideways). The length: the walks'
            # that found the mouth line's end (their mean); with neither (the walks ran to
            # their reach, or found no mouth line: the corners lie under dark hair, or the
            # lips are as light as the skin), the mouth's extent is not in the colours and is
            # the face detector's mouth corners' (``region.anchor_w``), else the walks' mean.
            x0, x1 = fit.center[0] - fit.w * ca, fit.center[0] + fit.w * ca
            ext = [] if ends is None else [x0 - ends[0], ends[2] - x1]
            got = [e for e, f in zip(ext, region.ends_found) if f]
            if got:
                e = max(float(np.mean(got)), 0.0)
            elif region.anchor_w is not None:
                e = max(region.anchor_w - fit.w, 0.0) * ca
            elif ext:
                e = max(float(np.mean(ext)), 0.0)
            else:
                return _Fitted(fit=fit, meas=fit)
            xl, xr = x0 - e, x1 + e
            if ends is None:
                ends = (xl, 0.0, xr, 0.0)  # (heights unused: dy = 0 below)
        elif ends is None:
            return _Fitted(fit=fit, meas=fit)
        else:
            xl = min(ends[0], fit.center[0] - fit.w * ca)
            xr = max(ends[2], fit.center[0] + fit.w * ca)
        cxn = 0.5 * (xl + xr)
        cyn = fit.center[1] + ta * (cxn - fit.center[0])
        wn = 0.5 * (xr - xl) / max(ca, 1e-6)
        # the corner line's height from the commissure rows at both ends (their mean)
        yl_line = fit.center[1] + ta * (ends[0] - fit.center[0])
        yr_line = fit.center[1] + ta * (ends[2] - fit.center[0])
        dy = 0.5 * ((ends[1] - yl_line) + (ends[3] - yr_line)) * ca  # down, px
        dy = float(min(max(dy, -0.5 * fit.h1), 0.5 * fit.h2))
        if region.upper_placed:  # the corner line is the lower lip's top at its ends
            dy = 0.0
        meas = replace(
            fit,
            center=(cxn, cyn),
            w=wn,
            x_off=fit.x_off * wn / fit.w,
            inner_w=min(fit.inner_w * wn / fit.w, wn),
        )
        return _Fitted(fit=fit, meas=meas, dy=dy, cy_line=cyn + dy / ca)

    def _opening(self, region: _Region, fitted: _Fitted):
        """Stage *opening*: region fit of the inner opening (method.md §8.3) inside the outer
        model, then the corner-line height correction of :meth:`_fit`."""
        if region.upper_placed:
            meas = fitted.meas  # the opening measured from the upper lip's inner edge
        else:
            meas = refine_region(region.p, fitted.meas, free=(5, 6, 7), n_iter=OPENING_ITER)
        if meas.gap < CLOSED_GAP_PX and not region.teeth and region.L is not None:
            # a closed mouth (no opening, no teeth): its lip line is the dark crease between
            # the lips, not the lip region's middle
            h = lip_line_height(region.L, meas, region.p)
            if h is not None:
                meas = replace(meas, gap_center=h)
        if fitted.dy is None:
            return meas
        dy = fitted.dy
        assert fitted.cy_line is not None  # set together with dy (_fit)
        return replace(
            meas,
            center=(meas.center[0], fitted.cy_line),
            h1=max(fitted.fit.h1 + dy, 0.0),
            h2=max(fitted.fit.h2 - dy, 0.0),
            h1_mid=max(meas.h1_mid + dy, 0.0),
            gap_center=meas.gap_center + dy,
        )

    def _shape_gates(
        self,
        fit,
        patch: _Patch,
        pose: _Pose,
        initial: bool,
        region: _Region,
        cl: _Clusters,
        w_meas: float | None = None,
    ) -> bool:
        """Stage *presence gates* (shape): plausible width and height in patch units
        (PLAUSIBLE_W, PLAUSIBLE_H), the corner line within MAX_TURN of the face's roll
        (method.md §8.3), a width plausible for the face (FACE_W), a model that fits at all, and
        lips that differ from skin in colour (SEP_MIN). The width tested is the mouth's
        (``w_meas``, widened to its ends) when given: the red region alone can stop well
        short of the corners (thin or dark lips)."""
        w_p = fit.w if w_meas is None else max(fit.w, w_meas)
        lo, hi = PLAUSIBLE_W_INIT if initial else PLAUSIBLE_W
        if not (lo * PATCH_W <= w_p <= hi * PATCH_W):
            return bool(self._fail("implausible width"))
        if not (PLAUSIBLE_H[0] * w_p <= fit.h1 + fit.h2 <= PLAUSIBLE_H[1] * w_p):
            return bool(self._fail("implausible height"))
        ang = pose.angle + fit.angle
        if self._face_angle is not None and abs(ang - self._face_angle) > math.radians(MAX_TURN):
            return bool(self._fail("corner line turned from the face"))
        w_img = fit.w / patch.S
        if self._face_w is not None and not (
            FACE_W[0] * self._face_w <= w_img <= FACE_W[1] * self._face_w
        ):
            return bool(self._fail("width implausible for the face"))
        if fit.score <= 0.0:  # contour rms error >= a quarter of the lip height: no lip shape
            return bool(self._fail("the lip model does not fit the region"))
        if cl.sep < SEP_MIN:  # colour gives no evidence of lips here (a cover, a blur)
            return bool(self._fail("lips indistinguishable from skin"))
        return True

    def _to_image(
        self,
        patch: _Patch,
        pose: _Pose,
        fit,
        region: _Region,
        seg: _Segmentation,
        cl: _Clusters,
        initial: bool,
    ):
        """Stage *to image*: the state kept for the next frame (prototypes, the face's skin
        colour, the next pose) and the maker of the record: ``(make(meas) -> LipFrame, next
        pose)``, ``make`` putting the measurement ``meas`` (the opening fit's) in image pixels
        with its confidence."""
        import cv2

        Ainv = cv2.invertAffineTransform(patch.A)
        c_img = Ainv @ np.array([fit.center[0], fit.center[1], 1.0])
        ang = pose.angle + fit.angle
        k = 1.0 / patch.S
        w_img = fit.w * k
        cmask = region.mask if region.colour_mask is None else region.colour_mask
        frac = float(cmask.mean())
        # Confidence (issue 10 item 3: it must predict the error). The cue that ranks frames
        # best on the shared clips is the *colour support* of the fitted region: the mean lip
        # membership over the pixels the outer model is fitted to, 0 at the membership
        # threshold 0.5, 1 for a region that is lips beyond doubt (teeth, weak memberships and
        # a boundary the clustering hesitates on lower it). Times the colour separation of lips
        # from skin (a cover or a blur over the mouth), the lip-share check, and (in
        # :meth:`_process`) the frame-to-frame consistency. The fit residual (``fit.score``)
        # gates the frame (_shape_gates) but ranked frames worse than the support did.
        support = _clip01((float(cl.p[cmask].mean()) - 0.5) / 0.5)
        conf = support * _clip01((cl.sep - SEP_MIN) / 10.0)
        conf = _clip01(conf * (1.0 if LIP_SHARE[0] < frac < LIP_SHARE[1] else 0.5))

        def make(meas) -> LipFrame:
            m_img = Ainv @ np.array([meas.center[0], meas.center[1], 1.0])
            return LipFrame(
                frame=0,
                time=0.0,
                found=True,
                w=meas.w * k,
                h1=meas.h1 * k,
                h2=meas.h2 * k,
                x_off=meas.x_off * k,
                delta=meas.delta,
                skew=meas.skew,
                angle_deg=math.degrees(ang),
                center=(float(m_img[0]), float(m_img[1])),
                gap=meas.gap * k,
                confidence=conf,
                h1_mid=meas.h1_mid * k,
                gap_center=meas.gap_center * k,
                inner_w=meas.inner_w * k,
            )

        self._proto = seg.v
        if region.upper_open:
            self._upper_open = True
        # the face's upper-lip colour (UPPER_FOLLOW); a closed mouth's share (the lip line's
        # crease, an indirect cue) counts only until the face's first open mouth
        if region.upper_share is not None and (region.upper_open or not self._upper_open):
            m_ = min(region.upper_share, UPPER_SHARE_MAX)
            us = self._upper_share
            if us is None:  # the face's first measurement (UPPER_SURE)
                us = m_ if m_ < UPPER_SURE else UPPER_PRIOR
            self._upper_share = (1 - UPPER_FOLLOW) * us + UPPER_FOLLOW * m_
        if self._skin_ab is None or initial:
            self._skin_ab = cl.skin_ab.copy()
        else:  # follow slow light changes
            self._skin_ab = (1 - SKIN_FOLLOW) * self._skin_ab + SKIN_FOLLOW * cl.skin_ab
        if self._anchor_w is not None:
            # The patch scale is the detector's mouth-corner half-width: the geometric cue
            # decides the scale, so a colour boundary that shrinks onto the opening or grows
            # onto the cheeks cannot feed back into the next patch.
            w_next = self._anchor_w
        elif initial:
            w_next = w_img
        else:  # the scale follows w, at most SCALE_STEP a frame
            w_next = float(min(max(w_img, pose.w / SCALE_STEP), pose.w * SCALE_STEP))
        if self._face_w is not None:
            w_next = float(min(max(w_next, VERIFY_W[0] * self._face_w), VERIFY_W[1] * self._face_w))
        return make, _Pose(np.array([c_img[0], c_img[1]]), w_next, ang)

    def _attach_contours(self, rec: LipFrame) -> None:
        assert rec.angle_deg is not None  # a found frame (its parameters are set)
        a = math.radians(rec.angle_deg)
        n = self.n_contour // 2
        rec.outer = model_contour(
            rec.center, a, rec.w, rec.h1, rec.h2, rec.x_off, rec.delta, rec.skew, n=n + 1
        ).astype(np.float32)
        rec.inner = inner_contour(
            rec.center, a, rec.inner_w, rec.gap, rec.gap_center, rec.delta, rec.skew, n=n
        ).astype(np.float32)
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
        return rec


class _OneEuro:
    """One-Euro filter (Casiez, Roussel & Vogel, CHI 2012): adaptive low-pass with low lag."""

    def __init__(
        self,
        x0: np.ndarray,
        t0: float,
        min_cutoff: float = 3.0,
        beta: float = 0.3,
        d_cutoff: float = 1.0,
    ):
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


def _wrap_angle(a: float) -> float:
    """``a`` (radians) brought into [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def _center(f: LipFrame) -> tuple[float, float]:
    assert f.center is not None  # a found frame has a centre
    return f.center


def _smooth_track(frames: list[LipFrame]) -> None:
    """Centred (zero-lag) smoothing inside runs of found frames: a 3-frame median, then the
    [1, 2, 1]/4 kernel. Contours are rebuilt from the smoothed parameters."""
    keys = ("w", "h1", "h2", "gap", "x_off", "h1_mid", "angle_deg", "skew", "inner_w", "gap_center")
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
                    a = np.array([_center(f)[0] for f in run])
                elif k == "cy":
                    a = np.array([_center(f)[1] for f in run])
                else:
                    a = np.array([getattr(f, k) for f in run], dtype=np.float64)
                ap = np.concatenate([a[:1], a, a[-1:]])
                med = np.median(np.stack([ap[:-2], ap[1:-1], ap[2:]]), axis=0)
                mp = np.concatenate([med[:1], med, med[-1:]])
                sm = 0.25 * mp[:-2] + 0.5 * mp[1:-1] + 0.25 * mp[2:]
                for f, val in zip(run, sm):
                    if k == "cx":
                        f.center = (float(val), _center(f)[1])
                    elif k == "cy":
                        f.center = (_center(f)[0], float(val))
                    else:
                        setattr(f, k, float(val))
        i = j


def analyze_video(
    path,
    progress: ProgressFn | None = None,
    *,
    smooth: bool = True,
    analyzer: LipAnalyzer | None = None,
) -> LipTrack:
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
    track = LipTrack(video=Path(path).name, fps=reader.fps, frame_size=reader.size, frames=frames)
    if reader.truncated:
        track.notes.append(
            f"{Path(path).name}: decoding stopped after {reader.frames_read} of "
            f"{reader.frame_count} frames (truncated file?)"
        )
    return track
