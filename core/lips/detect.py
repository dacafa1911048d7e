"""Face detection for the lip tracker: OpenCV's Haar cascade, made to work on tilted and cut faces.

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

__all__ = ["FaceBox", "FaceDetector"]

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

    def mouth(self) -> tuple[tuple[float, float], float, float]:
        """``(centre (x, y), half_width, angle)`` of the mouth predicted from the box."""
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

    def __init__(self, work_height: int = 180, pad: float = 0.3, angle_step: float = 20.0,
                 min_neighbors: int = 4):
        import cv2

        path = cv2.data.haarcascades + "haarcascade_frontalface_default.xml"
        self._cascade = cv2.CascadeClassifier(path)
        if self._cascade.empty():
            raise RuntimeError(f"cannot load the OpenCV face cascade {path}")
        self.work_height = int(work_height)
        self.pad = float(pad)
        self.angles = [0.0] + ([-angle_step, angle_step] if angle_step else [])
        self.min_neighbors = int(min_neighbors)

    #: :meth:`detect_near`: face size in the work patch (pixels) and the patch side (face sizes).
    NEAR_FACE_PX, NEAR_SIDE = 48, 2.0

    def detect_near(self, frame_bgr: np.ndarray, center, size: float,
                    angle: float) -> FaceBox | None:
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
        patch = cv2.warpAffine(frame_bgr, A, (side, side), flags=cv2.INTER_AREA
                               if k < 1 else cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        g = cv2.equalizeHist(patch if patch.ndim == 2 else
                             cv2.cvtColor(patch, cv2.COLOR_BGR2GRAY))
        lo, hi = int(0.7 * self.NEAR_FACE_PX), int(1.45 * self.NEAR_FACE_PX)
        boxes = self._cascade.detectMultiScale(g, 1.1, self.min_neighbors, minSize=(lo, lo),
                                               maxSize=(hi, hi))
        if len(boxes) == 0:
            return None
        b = min(boxes, key=lambda b: (b[0] + b[2] / 2.0 - side / 2.0) ** 2
                + (b[1] + b[3] / 2.0 - side / 2.0) ** 2)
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
        for a_deg in (self.angles if angles is None else angles):
            if a_deg:
                M = cv2.getRotationMatrix2D((W / 2.0, H / 2.0), a_deg, 1.0)
                gi = cv2.warpAffine(g, M, (W, H), borderMode=cv2.BORDER_REPLICATE)
            else:
                M = np.array([[1.0, 0, 0], [0, 1.0, 0]])
                gi = g
            boxes = self._cascade.detectMultiScale(gi, 1.15, self.min_neighbors,
                                                   minSize=(min_side, min_side))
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
