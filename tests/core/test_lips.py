"""Lip analysis units: CIE Luv, FCMS, Liew's lip model, fitting a rendered lip, bad inputs,
the track file (method.md §8-§9, issue 4)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from nurbsface.core.errors import FileFormatError
from nurbsface.core.lips.fcm import SpatialFCM, srgb_to_lab_luv
from nurbsface.core.lips.model import (
    fit_lip_map,
    lower_curve,
    model_contour,
    render_lip_mask,
    upper_curve,
)
from nurbsface.core.lips.track import LipAnalyzer, LipFrame, LipTrack, analyze_video, lip_contour


def test_luv_of_srgb_red():
    lab, luv = srgb_to_lab_luv(np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(luv, [53.23, 175.06, 37.76], atol=0.05)
    np.testing.assert_allclose(lab, [53.24, 80.09, 67.20], atol=0.1)
    # uint8 path through the lookup table agrees
    _, luv8 = srgb_to_lab_luv(np.array([255, 0, 0], np.uint8))
    np.testing.assert_allclose(luv8, luv, atol=0.05)
    _, white = srgb_to_lab_luv(np.array([1.0, 1.0, 1.0]))
    np.testing.assert_allclose(white, [100.0, 0.0, 0.0], atol=0.05)


def test_fcms_converges_to_the_two_colours():
    img = np.zeros((30, 40, 2))
    img[:, :] = (10.0, -5.0)
    img[8:22, 10:30] = (40.0, 20.0)
    u, v, it = SpatialFCM(c=2, tol=1e-6, max_iter=200).fit(img)
    order = np.argsort(v[:, 0])
    np.testing.assert_allclose(v[order], [[10.0, -5.0], [40.0, 20.0]], atol=0.05)
    hard = np.argmax(u, axis=0)
    assert (hard[8:22, 10:30] == order[1]).all() and (hard[:5] == order[0]).all()


def test_lip_model_corners_and_peaks():
    w, h1, h2, xo, d = 30.0, 8.0, 11.0, 7.0, 1.6
    assert upper_curve([-w, w], w, h1, xo, d) == pytest.approx([0, 0])
    assert lower_curve([-w, w], w, h2, d) == pytest.approx([0, 0])
    assert upper_curve([-xo, xo], w, h1, xo, d) == pytest.approx([h1, h1])
    xi = np.linspace(-w, w, 2001)
    assert upper_curve(xi, w, h1, xo, d).max() == pytest.approx(h1, abs=1e-3)
    assert upper_curve(0.0, w, h1, xo, d) < h1  # Cupid's bow dip
    assert -lower_curve(0.0, w, h2, d) == pytest.approx(h2)
    # δ = 1: parabolas
    np.testing.assert_allclose(lower_curve(xi, w, h2, 1.0), -h2 * (1 - (xi / w) ** 2))
    c = model_contour((100.0, 50.0), math.radians(10), w, h1, h2, xo, d, n=11)
    np.testing.assert_allclose(
        c[0], [100 - w * math.cos(math.radians(10)), 50 - w * math.sin(math.radians(10))], atol=1e-9
    )


@pytest.mark.parametrize("angle_deg,skew", [(0.0, 0.0), (0.0, 0.1), (6.0, 0.0)])
def test_fit_recovers_rendered_lip(angle_deg, skew):
    H, W = 60, 100
    truth = dict(
        center=(50.3, 28.6),
        angle=math.radians(angle_deg),
        w=30.0,
        h1=8.0,
        h2=12.0,
        x_off=0.18 * 30,
        delta=1.5,
        skew=skew,
    )
    p = render_lip_mask((H, W), gap=5.0, gap_center=-1.0, inner_w=22.0, **truth)
    p = 0.03 + 0.94 * p
    fit = fit_lip_map(p, p > 0.5)
    assert fit is not None
    assert fit.w == pytest.approx(truth["w"], rel=0.04)
    assert fit.center[0] == pytest.approx(50.3, abs=1.0)
    assert fit.center[1] == pytest.approx(28.6, abs=1.0)
    assert math.degrees(fit.angle) == pytest.approx(angle_deg, abs=1.5)
    assert fit.h1 == pytest.approx(truth["h1"], abs=1.0)
    assert fit.h2 == pytest.approx(truth["h2"], abs=1.0)
    assert fit.gap == pytest.approx(5.0, abs=1.0)
    if angle_deg == 0.0:  # a residual rotation is confounded with shear (see report)
        assert fit.skew == pytest.approx(skew, abs=0.07)


def test_analyzer_on_blank_and_tiny_frames_reports_not_found():
    an = LipAnalyzer()
    for f in (
        np.zeros((360, 640, 3), np.uint8),
        np.full((8, 8, 3), 200, np.uint8),
        np.random.default_rng(1).integers(0, 255, (360, 640, 3), dtype=np.uint8),
    ):
        r = an.process(f, 0.0)
        assert not r.found and r.w is None and r.h1 is None and r.center is None


def test_analyze_video_bad_inputs(tmp_path):
    t = tmp_path / "readme.mp4"
    t.write_text("not a video")
    with pytest.raises(FileFormatError, match="readme.mp4"):
        analyze_video(t)
    with pytest.raises(FileFormatError, match="missing.mov"):
        analyze_video(tmp_path / "missing.mov")


def _track():
    fr = [
        LipFrame(0, 0.0),
        LipFrame(
            1,
            1 / 30,
            True,
            25.0,
            7.0,
            11.0,
            3.0,
            1.5,
            0.02,
            -2.0,
            (300.0, 250.0),
            4.0,
            0.8,
            h1_mid=6.5,
            gap_center=-1.0,
            inner_w=20.0,
        ),
    ]
    return LipTrack("v.mp4", 30.0, (640, 360), fr)


def test_track_roundtrip_and_validation(tmp_path):
    tr = _track()
    p = tmp_path / "t.json"
    tr.save(p)
    d = json.loads(p.read_text())
    assert d["format"] == "nurbsface-liptrack" and d["version"] == 1
    assert set(d["frames"][1]) >= {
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
        "center",
        "gap",
        "confidence",
    }
    assert d["frames"][0]["w"] is None and d["frames"][0]["found"] is False
    back = LipTrack.load(p)
    assert back.frames[1].w == 25.0 and back.frames[1].center == (300.0, 250.0)
    outer, inner = lip_contour(d["frames"][1])
    assert outer.shape[1] == 2 and inner.shape[1] == 2 and len(outer) > 10
    assert outer[:, 0].min() == pytest.approx(275.0, abs=0.6)
    o0, i0 = lip_contour(d["frames"][0])
    assert o0.shape == (0, 2)
    csv = tr.to_csv()
    assert csv.splitlines()[0].startswith("frame,time,found,w,h1")
    for bad, field in (
        (dict(d, format="x"), "format"),
        (dict(d, version=2), "version"),
        (dict(d, fps=-1), "fps"),
    ):
        q = tmp_path / "bad.json"
        q.write_text(json.dumps(bad))
        with pytest.raises(FileFormatError, match=field):
            LipTrack.load(q)
    d2 = json.loads(p.read_text())
    d2["frames"][1]["w"] = None
    q.write_text(json.dumps(d2))
    with pytest.raises(FileFormatError, match=r"frames\[1\]\.w"):
        LipTrack.load(q)
    q.write_text("{not json")
    with pytest.raises(FileFormatError, match="JSON"):
        LipTrack.load(q)


def test_redetection_is_paced_while_lost():
    """No face: every angle on the first lost frames, then one angle every few frames."""
    from nurbsface.core.lips import track as liptrack
    from nurbsface.core.lips.detect import FaceDetector

    calls = []

    class Counting(FaceDetector):
        def detect(self, frame_bgr, angles=None):
            calls.append(len(self.angles) if angles is None else len(angles))
            return super().detect(frame_bgr, angles)

    an = LipAnalyzer(detector=Counting())
    frames = np.full((30, 120, 160, 3), 128, np.uint8)
    assert not any(an.process(f, i / 30).found for i, f in enumerate(frames))
    full, every = liptrack.REDETECT_FULL, liptrack.REDETECT_EVERY
    assert calls[:full] == [3] * full
    assert all(c == 1 for c in calls[full:])
    assert len(calls) == full + math.ceil((30 - full) / every)


def test_region_fit_recovers_the_opening_from_a_poor_start():
    """method.md §8.3 region cost, soft indicator: the inner opening (gap, its centre, its
    half-width) is recovered from a start 50 % off, outer model held fixed."""
    from dataclasses import replace

    from nurbsface.core.lips.model import refine_region, region_indicator, region_indicator_jac

    H, W = 42, 68
    truth = dict(
        center=(34.3, 17.6),
        angle=math.radians(3.0),
        w=20.0,
        h1=6.0,
        h2=8.0,
        x_off=0.18 * 20,
        delta=1.5,
        skew=0.0,
    )
    p = 0.05 + 0.9 * render_lip_mask((H, W), gap=5.0, gap_center=-1.0, inner_w=15.0, **truth)
    fit = fit_lip_map(p, p > 0.5)
    start = replace(fit, gap=2.5, gap_center=0.5, inner_w=10.0)
    r = refine_region(p, start, free=(5, 6, 7))
    assert r.gap == pytest.approx(5.0, abs=0.6)
    assert r.gap_center == pytest.approx(-1.0, abs=0.6)
    assert r.inner_w == pytest.approx(15.0, abs=2.0)
    assert r.w == fit.w and r.h1 == fit.h1  # outer model untouched
    # the analytic Jacobian matches central differences
    yy, xx = np.mgrid[0:H, 0:W]
    X, Y = xx.ravel().astype(float), yy.ravel().astype(float)
    q = np.array([34.1, 17.2, 19.0, 6.5, 7.5, 3.0, -0.8, 14.0])
    args = (0.05, 0.18, 1.5, 0.05, 0.6)
    chi, J = region_indicator_jac(q, X, Y, *args)
    for k in range(8):
        d = np.zeros(8)
        d[k] = 1e-5
        fd = (region_indicator(q + d, X, Y, *args) - region_indicator(q - d, X, Y, *args)) / 2e-5
        assert np.abs(fd - J[:, k]).max() < 1e-4


@pytest.mark.shared_data
def test_tracker_that_drifted_off_the_mouth_is_put_back_by_face_verification():
    """A tracked mouth moved onto the nose is caught by the face check (liptrack VERIFY_*):
    the nearby face search finds the face, the mouth is not where that face's mouth is, and
    the analyser restarts on the real mouth within the same frame."""
    import cv2

    from nurbsface.core.lips.track import _Pose
    from nurbsface.core.video import open_video
    from tests.conftest import shared_file

    cv2.setNumThreads(1)
    frames = [f.copy() for _, f in zip(range(3), open_video(shared_file("video/single_face.mp4")))]
    det_box = LipAnalyzer().detector.detect(frames[0])
    assert det_box is not None
    near = LipAnalyzer().detector.detect_near(frames[0], det_box.center, det_box.size, 0.0)
    assert near is not None
    assert math.dist(near.center, det_box.center) < 0.1 * det_box.size
    assert 0.8 < near.size / det_box.size < 1.25
    an = LipAnalyzer()
    r0 = an.process(frames[0], 0.0)
    assert r0.found
    good = np.array(r0.center)
    # put the tracked mouth on the nose (0.22 face sizes up), then let a check fall due
    an._pose = _Pose(good - [0.0, 0.22 * an._face_w], an._pose.w, an._pose.angle)
    assert not an._consistent(an._pose, near)
    assert an._consistent(_Pose(good, r0.w, 0.0), near)
    an._verified = -math.inf
    r1 = an.process(frames[1], 1 / 30)
    assert r1.found and math.dist(r1.center, good) < 0.3 * r0.w


def _region_of(mask_lip, teeth, up=0.8):
    """Stage *regions* of the analyser on a synthetic patch: lips ``mask_lip``, teeth
    ``teeth`` (both (PH, PW) bool), skin elsewhere (balanced features: skin at the origin)."""
    from nurbsface.core.lips import track as T

    PH, PW = mask_lip.shape
    central = T._central_ellipse(PH, PW, up)
    patch = T._Patch(
        img=np.zeros((PH, PW, 3), np.uint8),
        A=np.eye(2, 3),
        S=1.0,
        up=up,
        central=central,
        around=~central,
    )
    x = np.zeros((PH, PW, 5), np.float32)
    x[..., 0] = 66.0 * T.L_WEIGHT
    x[teeth, 0] = 90.0 * T.L_WEIGHT
    x[mask_lip, 0], x[mask_lip, 1] = 55.0 * T.L_WEIGHT, 20.0
    # prototypes (balanced features): lips, skin, a third cluster
    v = np.array([[55.0 * T.L_WEIGHT, 20, 0, 20, 0], [66.0 * T.L_WEIGHT, 0, 0, 0, 0], [0.0] * 5])
    seg = T._Segmentation(x=x, ref_lab=np.array([60.0, 10.0, 15.0]), u=np.zeros((3, PH, PW)), v=v)
    cl = T._Clusters(
        lip=0,
        skin=1,
        p=mask_lip.astype(np.float64),
        skin_ab=np.array([10.0, 15.0]),
        sep=20.0,
        teeth=teeth,
    )
    return LipAnalyzer.__new__(LipAnalyzer)._lip_region(patch, seg, cl)


def test_teeth_above_a_lower_lip_alone_are_inside_the_mouth():
    """When colour finds only the lower lip (an upper lip pigmented like the skin, or under a
    moustache), the teeth that touch it from above stand out of its bounding box: they are
    still the mouth's (the outer model encloses them and the opening fit sees them), while a
    bright neutral patch beside the lips (a highlight on the cheek) is not."""
    from nurbsface.core.lips.track import PATCH_W

    PH, PW = int(2.1 * PATCH_W), int(3.4 * PATCH_W)
    cy, cx = int(0.8 * PATCH_W), PW // 2
    lip = np.zeros((PH, PW), bool)
    lip[cy + 1 : cy + 7, cx - 12 : cx + 13] = True  # the lower lip
    teeth = np.zeros((PH, PW), bool)
    teeth[cy - 4 : cy + 1, cx - 7 : cx + 8] = True  # upper teeth, above the lower lip's box
    region = _region_of(lip, teeth)
    assert region is not None and region.mask[teeth].all()
    side = np.zeros((PH, PW), bool)
    side[cy - 4 : cy + 2, cx + 13 : cx + 18] = True  # beside the lips, touching them
    region = _region_of(lip, side)
    assert region is not None and not region.mask[side].any()


def test_placed_upper_lip_turns_red_taller_than_a_lower_lip_into_opening():
    """On a face whose upper lip is placed (no colour of its own), the red is the lower lip and
    the mouth's inside: red taller than a lower lip (LOWER_VERMILION mouth widths) is opening
    above the lower lip, and the fit's opening ends at the lower lip's top; a red of a lower
    lip's height stays lip (a closed mouth stays closed)."""
    from nurbsface.core.lips import track as T

    H, W, w_px = 48, 60, 16.0  # mouth half-width 16 patch px
    low = T.LOWER_VERMILION * 2 * w_px  # a lower lip's height, patch px (8 at 0.25)
    for red_h, open_expected in ((low + 6.0, True), (low - 1.0, False)):
        p = np.zeros((H, W))
        bottom = 36.0
        rows = np.arange(H)[:, None] + 0.5
        p[:, 14:46] = np.clip(bottom - rows, 0, 1) * np.clip(rows - (bottom - red_h), 0, 1)
        mask = p > 0.5
        cols = T._lip_columns(mask)
        p2, m2, corners = T._place_upper_lip(p, mask, cols, cols, w_px)
        fit = T.fit_lip_map(p2, m2, corners=corners, lip_cols=T._lip_columns(m2))
        assert fit is not None
        c0, t0, b0 = cols
        edge = float(np.median(T._crossing_bottom(p, b0, c0)))  # the red's bottom edge
        if open_expected:
            # the opening runs from the red's top (the band's lower edge, half a row above the
            # red's first row) down to the lower lip's top, a lower lip above the red's bottom
            yb_open = fit.center[1] - fit.gap_center + 0.5 * fit.gap
            assert yb_open == pytest.approx(edge - low, abs=0.3)
            assert fit.gap == pytest.approx(edge - low - (float(np.median(t0)) - 0.5), abs=0.3)
        else:
            assert fit.gap == 0.0
        # the lower lip keeps its bottom
        assert (T._lip_columns(m2)[2] == b0).all()
