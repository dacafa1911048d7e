"""Face detection for the lip tracker: YuNet (default) and OpenCV's Haar cascade (fallback).

:class:`YuNetDetector` runs the YuNet CNN face detector (Wu, Peng & Yu 2023; weights shipped in
``resources/``, see its README) through OpenCV's ``cv2.FaceDetectorYN``. It gives a face box and
five points; the eye line gives the roll and the two mouth corners the prior for the lip fit.
:func:`default_detector` returns it, or the Haar detector below when the weights cannot be loaded
(an OpenCV build without the dnn module): Haar stays only as that fallback.

Haar:

The frontal cascade that ships inside the OpenCV wheel (``cv2.data``) finds upright, whole
faces. :class:`FaceDetector` runs it on a downsampled grey frame padded by replication (so a
face cut by the frame edge, or filling the frame, still looks whole to the detector) and, when
nothing is found upright, on copies rotated by ±``angle_step`` degrees. The result gives a
first estimate of the mouth (centre, half-width, angle) from standard face proportions; the lip
tracker takes over from there and calls the detector again only when it loses the mouth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FaceBox", "FaceDetector", "YuNetDetector", "default_detector"]

# Standard frontal-face proportions in a Haar face box (fractions of the box): mouth centre and
# mouth half-width (open smiles make it larger; the tracker measures the real one).
MOUTH_X, MOUTH_Y, MOUTH_HALF_WIDTH = 0.5, 0.8, 0.16


@dataclass
class FaceBox:
    """A detected face in image pixels: box centre ``(x, y)``, box ``size`` (width), the roll
    ``angle`` (radians, the image angle of the face's horizontal axis) and the mouth estimate."""

    center: tuple[float, float]
    size: float
    angle: float
    #: ``(5, 2)`` image points (YuNet): eye on the image's left, other eye, nose tip, mouth
    #: corner on the image's left, other mouth corner; None for a Haar box.
    landmarks: np.ndarray | None = None
    score: float = 1.0

    def mouth(self) -> tuple[tuple[float, float], float, float]:
        """``(centre (x, y), half_width, angle)`` of the mouth predicted from the box: from the
        two mouth-corner points when the detector gives them (the angle is then the eye line's,
        steadier than the short corner line), else from standard face proportions."""
        if self.landmarks is not None:
            a, b = self.landmarks[3], self.landmarks[4]
            hw = 0.5 * float(np.hypot(*(b - a)))
            return ((float(a[0] + b[0]) / 2, float(a[1] + b[1]) / 2), hw, self.angle)
        c, s = np.cos(self.angle), np.sin(self.angle)
        ox = (MOUTH_X - 0.5) * self.size
        oy = (MOUTH_Y - 0.5) * self.size
        mx = self.center[0] + c * ox - s * oy
        my = self.center[1] + s * ox + c * oy
        return (float(mx), float(my)), MOUTH_HALF_WIDTH * self.size, self.angle


class FaceDetector:
    """``detect(frame_bgr) -> FaceBox | None``: the largest face, upright or rolled.

    ``work_height``: the frame is downsampled to this height first (pixels); ``pad``: replicated
    border added on every side, as a fraction of that height; ``angle_step``: degrees of the
    extra rotated passes (0 disables them).
    """

    def __init__(
        self,
        work_height: int = 180,
        pad: float = 0.3,
        angle_step: float = 20.0,
        min_neighbors: int = 4,
    ):
        import cv2

        # opencv-python ships cv2.data, its type stubs do not declare it
        path = cv2.data.haarcascades + "haarcascade_frontalface_default.xml"  # type: ignore[attr-defined]
        self._cascade = cv2.CascadeClassifier(path)
        if self._cascade.empty():
            raise RuntimeError(f"cannot load the OpenCV face cascade {path}")
        self.work_height = int(work_height)
        self.pad = float(pad)
        self.angles = [0.0] + ([-angle_step, angle_step] if angle_step else [])
        self.min_neighbors = int(min_neighbors)

    #: :meth:`detect_near`: face size in the work patch (pixels) and the patch side (face sizes).
    NEAR_FACE_PX, NEAR_SIDE = 48, 2.0

    def detect_near(
        self, frame_bgr: np.ndarray, center, size: float, angle: float
    ) -> FaceBox | None:
        """A face near an expected box (verification while tracking): centre ``(x, y)`` and
        ``size`` in image pixels, roll ``angle`` (radians). Only a rotated, rescaled patch of
        ``NEAR_SIDE`` face sizes around the centre is searched (the face ``NEAR_FACE_PX``
        pixels wide, upright), for faces of 0.7-1.45 times the expected size: about a
        millisecond instead of a whole-frame search. Returns the face closest to the expected
        centre, with the given roll, or None."""
        import cv2

        k = self.NEAR_FACE_PX / max(float(size), 1.0)
        side = int(round(self.NEAR_SIDE * self.NEAR_FACE_PX))
        c, s = np.cos(angle), np.sin(angle)
        # patch = k R(-angle) (img - centre) + side/2
        A = np.array([[c * k, s * k, 0.0], [-s * k, c * k, 0.0]])
        A[:, 2] = side / 2.0 - A[:, :2] @ np.asarray(center, dtype=np.float64)
        patch = cv2.warpAffine(
            frame_bgr,
            A,
            (side, side),
            flags=cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        g = cv2.equalizeHist(patch if patch.ndim == 2 else cv2.cvtColor(patch, cv2.COLOR_BGR2GRAY))
        lo, hi = int(0.7 * self.NEAR_FACE_PX), int(1.45 * self.NEAR_FACE_PX)
        boxes = self._cascade.detectMultiScale(
            g, 1.1, self.min_neighbors, minSize=(lo, lo), maxSize=(hi, hi)
        )
        if len(boxes) == 0:
            return None
        b = min(
            boxes,
            key=lambda b: (
                (b[0] + b[2] / 2.0 - side / 2.0) ** 2 + (b[1] + b[3] / 2.0 - side / 2.0) ** 2
            ),
        )
        x, y, bw, bh = (float(t) for t in b)
        Ainv = cv2.invertAffineTransform(A)
        px, py = Ainv @ np.array([x + bw / 2.0, y + bh / 2.0, 1.0])
        return FaceBox(center=(float(px), float(py)), size=bw / k, angle=float(angle))

    def detect(self, frame_bgr: np.ndarray, angles=None) -> FaceBox | None:
        import cv2

        g = frame_bgr if frame_bgr.ndim == 2 else cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2GRAY)
        sc = self.work_height / g.shape[0]
        if sc < 1.0:
            g = cv2.resize(g, None, fx=sc, fy=sc, interpolation=cv2.INTER_AREA)
        else:
            sc = 1.0
        g = cv2.equalizeHist(g)
        p = int(round(self.pad * g.shape[0]))
        if p:
            g = cv2.copyMakeBorder(g, p, p, p, p, cv2.BORDER_REPLICATE)
        H, W = g.shape
        min_side = max(20, int(0.12 * self.work_height))
        for a_deg in self.angles if angles is None else angles:
            if a_deg:
                M = cv2.getRotationMatrix2D((W / 2.0, H / 2.0), a_deg, 1.0)
                gi = cv2.warpAffine(g, M, (W, H), borderMode=cv2.BORDER_REPLICATE)
            else:
                M = np.array([[1.0, 0, 0], [0, 1.0, 0]])
                gi = g
            boxes = self._cascade.detectMultiScale(
                gi, 1.15, self.min_neighbors, minSize=(min_side, min_side)
            )
            if len(boxes) == 0:
                continue
            x, y, bw, bh = max(boxes, key=lambda b: b[2] * b[3])
            cx, cy = x + bw / 2.0, y + bh / 2.0
            Minv = cv2.invertAffineTransform(M)
            px, py = Minv @ np.array([cx, cy, 1.0])
            # back to frame pixels: remove padding, undo downsampling
            fx, fy = (px - p) / sc, (py - p) / sc
            # getRotationMatrix2D(+a) turns the picture counter-clockwise as seen; a face found
            # upright in it is rolled clockwise as seen, i.e. by +a in image angles (y down).
            roll = np.deg2rad(a_deg)
            return FaceBox(center=(float(fx), float(fy)), size=float(bw / sc), angle=float(roll))
        return None


def _weights_path():
    from ...resources import resource_path  # nurbsface.resources

    return resource_path(YUNET_WEIGHTS)


#: YuNet weights file in resources/ (provenance and licence: resources/README.md).
YUNET_WEIGHTS = "yunet_s_320_320.onnx"


class YuNetDetector:
    """``detect(frame_bgr) -> FaceBox | None``: the largest face found by YuNet.

    ``work_width``: the longer image side is resized to this many pixels before detection
    (YuNet was measured here at 320 px: every face frame of the shared clips found, no false
    face, 3-6 ms a frame on one core); ``score``: YuNet's confidence threshold (0.6, the value
    OpenCV's own sample uses). YuNet handles roll by itself (no rotated passes: ``angles`` is
    ``[0.0]`` for the analyser's re-detection pacing).
    """

    #: :meth:`detect_near`: face width in the searched patch (pixels) and the patch side (face sizes).
    #: 56 px (was 72): 1.55 instead of 2.1 ms a verification on one core, the mouth corners
    #: still within the accuracy bars of every clip that met them.
    NEAR_FACE_PX, NEAR_SIDE = 56, 2.2

    def __init__(self, work_width: int = 320, score: float = 0.6, weights=None):
        import cv2

        path = str(weights or _weights_path())

        def make():
            return cv2.FaceDetectorYN.create(
                path, "", (work_width, work_width), float(score), 0.3, 50
            )

        # One network per kind of search: a whole-frame search and the fixed-size square of
        # detect_near alternate while tracking, and re-shaping one network to the other input
        # size (setInputSize) costs about half a millisecond each time (measured on one core).
        self._nets = {"frame": [make(), None], "near": [make(), None]}
        self.work_width = int(work_width)
        self.angles = [0.0]

    def _run(self, img: np.ndarray, kind: str = "frame") -> np.ndarray | None:
        """Raw YuNet rows ``(n, 15)`` on ``img`` (already at the working size) or None;
        ``kind`` picks the network ("frame" or "near", each keeps its own input size)."""
        h, w = img.shape[:2]
        slot = self._nets[kind]
        net = slot[0]
        assert net is not None  # made in __init__
        if (w, h) != slot[1]:
            net.setInputSize((w, h))
            slot[1] = (w, h)
        _, faces = net.detect(img)
        if faces is None:
            return None
        faces = faces[np.isfinite(faces).all(axis=1) & (faces[:, 2] > 1) & (faces[:, 3] > 1)]
        return faces if len(faces) else None

    @staticmethod
    def _box(row: np.ndarray, A_inv: np.ndarray) -> FaceBox:
        """A FaceBox in image pixels from a YuNet row found in an image mapped by ``A_inv``
        (2x3, work -> image; a similarity)."""
        r = row.astype(np.float64)
        pts = np.concatenate([[r[:2], r[:2] + r[2:4] / 2], r[4:14].reshape(5, 2)])
        pts = pts @ A_inv[:, :2].T + A_inv[:, 2]
        k = float(np.hypot(*A_inv[:, 0]))
        lm = pts[2:]
        eye = lm[1] - lm[0]
        return FaceBox(
            center=(float(pts[1, 0]), float(pts[1, 1])),
            size=float(row[2]) * k,
            angle=float(np.arctan2(eye[1], eye[0])),
            landmarks=lm,
            score=float(row[14]),
        )

    def detect(self, frame_bgr: np.ndarray, angles=None) -> FaceBox | None:
        import cv2

        if frame_bgr.ndim == 2:
            frame_bgr = cv2.cvtColor(frame_bgr, cv2.COLOR_GRAY2BGR)
        h, w = frame_bgr.shape[:2]
        sc = min(self.work_width / max(h, w), 1.0)
        img = (
            frame_bgr
            if sc == 1.0
            else cv2.resize(
                frame_bgr,
                (max(int(round(w * sc)), 8), max(int(round(h * sc)), 8)),
                interpolation=cv2.INTER_AREA,
            )
        )
        faces = self._run(img)
        if faces is None:
            return None
        row = faces[int(np.argmax(faces[:, 2] * faces[:, 3]))]
        sx, sy = w / img.shape[1], h / img.shape[0]
        return self._box(row, np.array([[sx, 0.0, 0.0], [0.0, sy, 0.0]]))

    def detect_near(
        self, frame_bgr: np.ndarray, center, size: float, angle: float = 0.0
    ) -> FaceBox | None:
        """A face near an expected one (re-anchoring while tracking): only an upright square of
        ``NEAR_SIDE`` face sizes around ``center`` is searched, rescaled so the face is
        ``NEAR_FACE_PX`` wide (about a third of a whole-frame search). Returns the face closest
        to the expected centre, or None. ``angle`` is accepted for the Haar interface."""
        import cv2

        k = self.NEAR_FACE_PX / max(float(size), 1.0)
        side = int(round(self.NEAR_SIDE * self.NEAR_FACE_PX))
        A = np.array([[k, 0.0, 0.0], [0.0, k, 0.0]])
        A[:, 2] = side / 2.0 - k * np.asarray(center, dtype=np.float64)
        patch = cv2.warpAffine(
            frame_bgr,
            A,
            (side, side),
            flags=cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
        )
        if patch.ndim == 2:
            patch = cv2.cvtColor(patch, cv2.COLOR_GRAY2BGR)
        faces = self._run(patch, "near")
        if faces is None:
            return None
        cx = faces[:, 0] + faces[:, 2] / 2 - side / 2
        cy = faces[:, 1] + faces[:, 3] / 2 - side / 2
        row = faces[int(np.argmin(cx * cx + cy * cy))]
        return self._box(row, cv2.invertAffineTransform(A))


def default_detector():
    """YuNet, or the Haar detector when YuNet cannot be loaded (then a warning is logged)."""
    try:
        return YuNetDetector()
    except Exception as exc:  # an OpenCV without dnn, or missing weights
        import logging

        logging.getLogger(__name__).warning(
            "YuNet face detector unavailable (%s); using Haar",
            str(exc).splitlines()[0] if str(exc) else exc,
        )
        return FaceDetector()
