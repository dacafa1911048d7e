"""Lip analysis robustness (issue 10 items 3-4): a covered mouth is not a found frame, and no frame
makes the analyser raise."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nurbsface.core.lips.track import LipAnalyzer
from nurbsface.core.video import open_video
from tests.conftest import shared_file

cv2.setNumThreads(1)

COVER = range(24, 48)  # frames whose mouth is covered


def _frames(rel):
    return [f.copy() for f in open_video(shared_file(rel))]


def _ref(rel):
    return json.loads(shared_file(rel.rsplit(".", 1)[0] + ".mediapipe.json").read_text())["frames"]


def _cover_with_cheek(img, r):
    """Paste the speaker's own cheek over the mouth: a sample of 1 x 0.8 half-widths beside the
    nose (above the mouth corner on the image's left), stretched over the reference lip contour
    and a margin, with soft edges."""
    cx, cy = r["center"]
    w = r["half_width"]
    sw, sh = max(int(1.0 * w), 2), max(int(0.8 * w), 2)
    sx, sy = int(cx - 1.45 * w - sw / 2), int(cy - 1.0 * w - sh / 2)
    src = img[max(sy, 0) : max(sy, 0) + sh, max(sx, 0) : max(sx, 0) + sw]
    o = np.asarray(r["outer"])  # cover the reference lip contour with a margin of 0.35 w
    x0, y0 = (o.min(axis=0) - 0.35 * w).astype(int)
    x1, y1 = (o.max(axis=0) + 0.35 * w).astype(int)
    pw, ph = x1 - x0, y1 - y0
    patch = cv2.resize(src, (pw, ph), interpolation=cv2.INTER_CUBIC).astype(np.float32)
    dx, dy = x0, y0
    m = np.zeros((ph, pw), np.float32)
    cv2.rectangle(m, (3, 3), (pw - 4, ph - 4), 1.0, -1)
    m = cv2.GaussianBlur(m, (0, 0), 1.5)[..., None]
    roi = img[dy : dy + ph, dx : dx + pw].astype(np.float32)
    img[dy : dy + ph, dx : dx + pw] = (roi * (1 - m) + patch * m).astype(np.uint8)
    return img


def _cover_with_hand(img, r, seed):
    """A hand-coloured blob (a skin-tone ellipse with texture and soft edges) over the mouth."""
    cx, cy = r["center"]
    w = r["half_width"]
    rng = np.random.default_rng(seed)
    blob = np.zeros(img.shape[:2], np.float32)
    cv2.ellipse(blob, (int(cx), int(cy)), (int(1.7 * w), int(1.2 * w)), 10, 0, 360, 1.0, -1)
    blob = cv2.GaussianBlur(blob, (0, 0), 2.0)[..., None]
    hand = np.empty_like(img, dtype=np.float32)
    hand[:] = (105, 140, 200)  # BGR of a light hand in indoor light
    hand += rng.normal(0, 6, img.shape[:2])[..., None]
    return (img * (1 - blob) + hand * blob).clip(0, 255).astype(np.uint8)


@pytest.mark.shared_data
@pytest.mark.parametrize("cover", ["cheek", "hand"])
@pytest.mark.parametrize(
    "rel", ["video/single_face.mp4", "video/speakers/VideoReTalking_face5.mp4"]
)
def test_covered_mouth_is_not_found(rel, cover):
    frames, ref = _frames(rel), _ref(rel)
    an = LipAnalyzer()
    recs = []
    for i, img in enumerate(frames):
        if i in COVER:
            img = (
                _cover_with_cheek(img, ref[i])
                if cover == "cheek"
                else _cover_with_hand(img, ref[i], i)
            )
        recs.append(an.process(img, i / 25.0))
    covered = [recs[i] for i in COVER]
    bad = [r.frame for r in covered if r.found]
    print(
        f"\n{rel} {cover}: found on covered frames {bad}, reasons "
        f"{sorted({r.reason for r in covered if not r.found})}"
    )
    assert not bad, f"lips reported on the cover in frames {bad}"
    before = [r.found for r in recs[: COVER.start]]
    assert sum(before) >= len(before) - 1  # the uncovered mouth is found
    after = [r.found for r in recs[COVER.stop + 3 :]]
    assert sum(after) >= 0.9 * len(after)  # and found again when uncovered


_SOURCES = {}


def _source(k):
    rel = (
        "video/single_face.mp4",
        "video/speakers/GRID_swiz3n.mp4",
        "video/speakers/VideoReTalking_face5.mp4",
    )[k]
    if rel not in _SOURCES:
        fr = _frames(rel)
        _SOURCES[rel] = [
            cv2.resize(f, (160, int(160 * f.shape[0] / f.shape[1])), interpolation=cv2.INTER_AREA)
            for f in fr[::12]
        ]
    return _SOURCES[rel]


@pytest.mark.shared_data
@settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(
    src=st.integers(0, 2),
    idx=st.integers(0, 20),
    angle=st.floats(-180, 180),
    scale=st.floats(0.2, 3.0),
    tx=st.floats(-0.8, 0.8),
    ty=st.floats(-0.8, 0.8),
    gain=st.floats(0.0, 3.0),
    bias=st.integers(-120, 120),
    blur=st.integers(0, 6),
    crop=st.tuples(st.floats(0, 0.9), st.floats(0, 0.9), st.integers(1, 200), st.integers(1, 200)),
    frames=st.integers(1, 3),
)
def test_analyser_never_raises(src, idx, angle, scale, tx, ty, gain, bias, blur, crop, frames):
    """Random rotations, scalings, shifts (the face half outside the picture), brightness,
    blur and crops of real frames: every call returns a LipFrame, never an exception."""
    imgs = _source(src)
    img = imgs[idx % len(imgs)]
    h, w = img.shape[:2]
    M = cv2.getRotationMatrix2D((w / 2, h / 2), angle, scale)
    M[:, 2] += (tx * w, ty * h)
    out = cv2.warpAffine(img, M, (w, h), borderMode=cv2.BORDER_CONSTANT)
    out = cv2.convertScaleAbs(out, alpha=gain, beta=bias)
    if blur:
        out = cv2.GaussianBlur(out, (2 * blur + 1, 2 * blur + 1), 0)
    y0, x0 = int(crop[0] * h), int(crop[1] * w)
    out = np.ascontiguousarray(out[y0 : y0 + crop[2], x0 : x0 + crop[3]])
    an = LipAnalyzer()
    for k in range(frames):
        rec = an.process(out, k / 30.0)
        assert rec.found in (True, False)
        if rec.found:
            assert rec.w > 0 and np.isfinite([rec.w, rec.h1, rec.h2, rec.gap]).all()
        else:
            assert rec.reason and not rec.reason.startswith("error"), rec.reason


def test_frame_reason_round_trips_and_unknown_fields_are_tolerated():
    from nurbsface.core.lips.track import LipFrame

    f = LipFrame(frame=3, time=0.1, reason="no face")
    d = f.to_dict()
    assert d["reason"] == "no face"
    assert LipFrame.from_dict(d).reason == "no face"
    # a later version's optional fields (e.g. corner lift, rounding) do not break reading
    g = LipFrame.from_dict({**d, "corner_lift": 0.2, "rounding": None})
    assert g.frame == 3 and not g.found


def test_broken_frames_are_not_found_with_a_reason():
    an = LipAnalyzer()
    for bad in (
        None,
        np.zeros((8, 8, 3), np.uint8),
        np.zeros((40, 40, 4), np.uint8),
        np.zeros((40, 40, 3), np.float32),
        np.full((60, 80), 128, np.uint8),
    ):
        rec = an.process(bad, 0.0)
        assert not rec.found and rec.reason


def test_fit_with_an_opening_that_touches_the_patch_edge():
    """A lip mask whose non-lip run reaches the patch's last row (found by a grown region)
    used to index past the patch."""
    from nurbsface.core.lips.model import fit_lip_map

    H, W = 12, 40
    yy, xx = np.mgrid[0:H, 0:W]
    mask = (np.abs(xx - 20) < 15) & (yy >= 3)
    p = np.where(mask, 0.9, 0.05)
    p[8:, 10:30] = 0.1  # the opening runs to the bottom row
    fit_lip_map(p, mask)  # must not raise (None or a fit)


@pytest.mark.shared_data
def test_yunet_loads_and_finds_the_mouth():
    """The shipped YuNet weights load in the installed OpenCV; the mouth-corner prior is near
    the reference mouth (issue 10 item 1) and no face is found in an empty scene."""
    from nurbsface.core.lips.detect import YuNetDetector, default_detector

    det = default_detector()
    assert isinstance(det, YuNetDetector)
    for rel in (
        "video/single_face.mp4",
        "video/speakers/GRID_swiz3n.mp4",
        "video/speakers/VideoReTalking_face5.mp4",
    ):
        img, r = _frames(rel)[0], _ref(rel)[0]
        box = det.detect(img)
        assert box is not None and box.landmarks is not None
        (cx, cy), hw, ang = box.mouth()
        w = r["half_width"]
        assert abs(hw - w) <= 0.3 * w
        assert math.hypot(cx - r["center"][0], cy - r["center"][1]) <= 0.6 * w
        assert abs(math.degrees(ang) - r["angle_deg"]) <= 10
        near = det.detect_near(img, box.center, box.size, box.angle)
        assert near is not None and abs(near.size - box.size) <= 0.2 * box.size
    assert det.detect(_frames("video/no_face.mp4")[0]) is None


def test_haar_is_the_fallback_when_yunet_cannot_load(monkeypatch):
    from nurbsface.core.lips import detect

    def broken(*a, **k):
        raise RuntimeError("no dnn module")

    monkeypatch.setattr(detect, "YuNetDetector", broken)
    assert isinstance(detect.default_detector(), detect.FaceDetector)
