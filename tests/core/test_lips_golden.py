"""Golden track: pins the lip track of ``single_face.mp4`` (issue 10 item 6) so that refactoring
the per-frame analysis cannot silently change what it measures.

Tolerances, not bit identity: the found flags may differ on at most 2 frames, and the median
absolute difference of w, h1_mid, h2 and gap over the frames found in both stays within 2 % of
the mouth width (2 w), the centre within 2 %. A deliberate behaviour change regenerates the file:
``NURBSFACE_REGEN_GOLDEN=1 python -m pytest tests/core/test_lips_golden.py`` and says so in the
commit message.
"""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest

from nurbsface.core.lips.track import analyze_video
from tests.conftest import TEST_DATA, shared_file

cv2.setNumThreads(1)

GOLDEN = TEST_DATA / "lips_golden_single_face.json"
KEYS = ("w", "h1_mid", "h2", "gap")


def _rows(track):
    return [
        {
            "frame": f.frame,
            "found": f.found,
            **({k: round(getattr(f, k), 3) for k in KEYS} if f.found else {}),
            **({"center": [round(c, 2) for c in f.center]} if f.found else {}),
        }
        for f in track.frames
    ]


@pytest.mark.shared_data
def test_golden_track_single_face():
    track = analyze_video(shared_file("video/single_face.mp4"))
    rows = _rows(track)
    if os.environ.get("NURBSFACE_REGEN_GOLDEN"):
        GOLDEN.write_text(json.dumps({"video": "single_face.mp4", "frames": rows}, indent=None))
    gold = json.loads(GOLDEN.read_text())["frames"]
    assert len(rows) == len(gold)
    flips = sum(a["found"] != b["found"] for a, b in zip(rows, gold))
    assert flips <= 2, f"found flag differs on {flips} frames"
    both = [(a, b) for a, b in zip(rows, gold) if a["found"] and b["found"]]
    assert len(both) >= 0.9 * len(gold)
    mw = np.array([2 * b["w"] for _, b in both])
    for k in KEYS:
        d = np.median(np.abs(np.array([a[k] - b[k] for a, b in both])) / mw)
        assert d <= 0.02, f"{k}: median difference {100 * d:.1f} % of the mouth width"
    dc = np.median(
        np.hypot(*np.array([np.subtract(a["center"], b["center"]) for a, b in both]).T) / mw
    )
    assert dc <= 0.02, f"centre: median difference {100 * dc:.1f} % of the mouth width"
