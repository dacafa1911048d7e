"""Accuracy of the lip tracker on every shared real video against the MediaPipe reference
(issue 10): on every clip, not on average, w median relative error <= 6 %, h1 <= 6 % and h2, gap
<= 8 % of the reference mouth width, correlation of the total opening >= 0.85, >= 99 % found on
face frames and >= 99 % rejected on no-face frames.

A clip that does not meet a bar yet is marked ``xfail(strict=True)`` with the figures it
measured when marked, so that the bar stays asserted and a fix shows up as an XPASS.
"""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np
import pytest

from nurbsface.core.lips.evaluate import compare_track, format_row, load_reference
from nurbsface.core.lips.track import analyze_video
from tests.conftest import shared_file

cv2.setNumThreads(1)

BARS = {"w_rel": 0.06, "h1_mid": 0.06, "h2": 0.08, "gap": 0.08}


def _case(rel, noface_from=None, marks=()):
    return pytest.param(rel, noface_from, marks=marks, id=rel.rsplit("/", 1)[-1])


CASES = [
    _case("video/single_face.mp4"),
    _case("video/face_noface.mov", 72),
    _case("video/variants/single_face_tilt18.mp4"),
    _case("video/variants/single_face_closeup.mp4"),
    _case("video/variants/single_face_dimwarm.mp4"),
    _case("video/speakers/GRID_swiz3n.mp4"),
    _case("video/speakers/VideoReTalking_face5.mp4"),
]


def _ref(rel):
    return rel.rsplit(".", 1)[0] + ".mediapipe.json"


@cache
def _track(rel):
    """The track of a shared clip, analysed once for every test of this module."""
    return analyze_video(shared_file(rel))


@pytest.mark.shared_data
@pytest.mark.parametrize("rel,noface_from", CASES)
def test_accuracy(rel, noface_from):
    track = _track(rel)
    m = compare_track(track, load_reference(shared_file(_ref(rel))), noface_from=noface_from)
    print("\n" + format_row(rel.rsplit("/", 1)[-1], m))
    assert m["found_rate"] >= 0.99
    if noface_from is not None:
        assert m["rejected_rate"] >= 0.99
    for k, bar in BARS.items():
        assert m[k] <= bar, f"{k} {100 * m[k]:.1f} % > {100 * bar:.0f} %"
    assert m["corr"] >= 0.85


@pytest.mark.shared_data
def test_no_face_video_all_not_found():
    track = analyze_video(shared_file("video/no_face.mp4"))
    n = len(track.frames)
    found = sum(f.found for f in track.frames)
    print(f"\nno_face.mp4: {found} of {n} frames reported found")
    assert n >= 90 and found <= 0.01 * n
    assert all(f.w is None and f.center is None and f.reason for f in track.frames if not f.found)


@pytest.mark.shared_data
def test_confidence_predicts_error():
    """Issue 10 item 3: over the found frames of every shared clip, pooled, the confidence ranks
    the error against the reference (Spearman correlation at most -0.2), the least confident
    fifth of the frames has a larger median error than the most confident fifth, and at least
    four times its share of frames over 6 %.

    Measured: -0.25, fifths over 6 % (lowest first) 19/5/1/2/3 %, median 4.0 vs 3.1 %. History:
    -0.10 with the confidence of the fit residual alone, -0.27 once the corner heights were
    followed from the commissure, -0.40 (64 % vs 3 % over 6 %) with the agreement with the face
    detector's mouth points while GRID_swiz3n's frames were all far off (10.5 % median error);
    with GRID's upper lip placed (its median error 5 %) the clips' errors are closer together
    and the pooled ranking weaker: across the six other clips the confidence ranks the error at
    only -0.09 (their errors are mostly per-state biases, closed vs open mouth)."""
    from scipy.stats import spearmanr

    pairs = []
    for p in CASES:
        rel, nf = p.values
        by = {f.frame: f for f in _track(rel).frames}
        for r in load_reference(shared_file(_ref(rel))):
            f = by.get(int(r["frame"]))
            if not r.get("face") or f is None or not f.found or (nf and r["frame"] >= nf):
                continue
            mw = 2 * r["half_width"]
            e = (
                abs(f.w - r["half_width"]) / r["half_width"]
                + abs(f.h1_mid - r["h_upper"]) / mw
                + abs(f.h2 - r["h_lower"]) / mw
                + abs(f.gap - r["inner_gap"]) / mw
            ) / 4  # the error of benchmarks/lips_accuracy.py
            pairs.append((f.confidence, e))
    a = np.array(pairs)
    rho = float(spearmanr(a[:, 0], a[:, 1])[0])
    order = np.argsort(a[:, 0], kind="stable")
    low, high = a[order[: len(a) // 5], 1], a[order[-(len(a) // 5) :], 1]
    print(
        f"\nSpearman(confidence, error) {rho:+.2f} over {len(a)} frames; median error "
        f"{100 * np.median(low):.1f} % (lowest fifth) vs {100 * np.median(high):.1f} % (highest)"
    )
    assert rho <= -0.2
    assert np.median(low) > np.median(high)
    assert np.mean(low > 0.06) >= 4 * np.mean(high > 0.06)
