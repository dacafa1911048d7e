"""Accuracy of the lip tracker on the shared real videos against the MediaPipe reference (issue 4).

Prints the figures; thresholds are the issue's: w median relative error <= 7 %, h1 <= 6 % and
h2, gap <= 8 % of the reference mouth width, correlation of the total opening >= 0.85, presence
>= 99 % found on face frames and >= 99 % rejected on no-face frames.
"""

from __future__ import annotations

import cv2
import pytest

from nurbsface.core.lips.evaluate import compare_track, format_row, load_reference
from nurbsface.core.lips.track import analyze_video
from tests.conftest import shared_file

cv2.setNumThreads(1)

CASES = [
    ("video/single_face.mp4", None),
    ("video/face_noface.mov", 72),
    ("video/variants/single_face_tilt18.mp4", None),
    ("video/variants/single_face_closeup.mp4", None),
    ("video/variants/single_face_dimwarm.mp4", None),
]


def _ref(rel):
    return rel.rsplit(".", 1)[0] + ".mediapipe.json"


@pytest.mark.shared_data
@pytest.mark.parametrize("rel,noface_from", CASES, ids=[c[0].rsplit("/", 1)[-1] for c in CASES])
def test_accuracy(rel, noface_from):
    track = analyze_video(shared_file(rel))
    m = compare_track(track, load_reference(shared_file(_ref(rel))), noface_from=noface_from)
    print("\n" + format_row(rel.rsplit("/", 1)[-1], m))
    assert m["found_rate"] >= 0.99
    if noface_from is not None:
        assert m["rejected_rate"] >= 0.99
    assert m["w_rel"] <= 0.07
    assert m["h1_mid"] <= 0.06
    assert m["h2"] <= 0.08
    assert m["gap"] <= 0.08
    assert m["corr"] >= 0.85


@pytest.mark.shared_data
def test_no_face_video_all_not_found():
    track = analyze_video(shared_file("video/no_face.mp4"))
    n = len(track.frames)
    found = sum(f.found for f in track.frames)
    print(f"\nno_face.mp4: {found} of {n} frames reported found")
    assert n >= 90 and found <= 0.01 * n
    assert all(f.w is None and f.center is None for f in track.frames if not f.found)
