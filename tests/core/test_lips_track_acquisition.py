"""Acquisition of the lip tracker (issue 10 item 3: never a confident wrong contour).

The first frame of a clip is an acquisition: the face detector's mouth prior, a colour fit near
it, and the refinement on a patch centred on that fit, which must find the lips again before
the fit is reported (core/lips/track.py, ``LipAnalyzer._process``). On the dim warm copy of
single_face the first fit used to lie over the nostrils and the upper lip, turned 21 degrees,
at confidence 0.53 (centre 0.32 mouth widths above the reference's): its refinement lost it,
and it was reported anyway.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from nurbsface.core.lips import track as lip_track
from nurbsface.core.lips.evaluate import load_reference
from nurbsface.core.lips.track import LipAnalyzer
from nurbsface.core.video import open_video
from tests.conftest import FACE_CLIPS, shared_file

cv2.setNumThreads(1)

#: A frame is "on the lips" when its centre is within CENTRE_TOL mouth widths of the
#: reference's, its half-width within W_TOL (relative) and its corner line within ANGLE_TOL
#: degrees of the reference's.
CENTRE_TOL, W_TOL, ANGLE_TOL = 0.1, 0.15, 10.0
#: ... or else it must not be found, or found with at most this confidence (the lowest bin of
#: benchmarks/lips_accuracy.py's confidence table).
LOW_CONF = 0.2

FACE_CLIPS = FACE_CLIPS


def _first_frame(rel):
    for img in open_video(shared_file(rel)):
        return img
    raise AssertionError(f"{rel}: no frame")


def _on_lips(rec, ref) -> tuple[bool, str]:
    mw = 2 * ref["half_width"]
    dc = float(np.hypot(*np.subtract(rec.center, ref["center"]))) / mw
    dw = abs(rec.w / ref["half_width"] - 1)
    da = abs(rec.angle_deg - ref["angle_deg"])
    msg = (
        f"centre off {dc:.2f} mouth widths, w off {100 * dw:.0f} %, angle off {da:.1f} deg, "
        f"confidence {rec.confidence:.2f}"
    )
    return dc <= CENTRE_TOL and dw <= W_TOL and da <= ANGLE_TOL, msg


@pytest.mark.shared_data
@pytest.mark.parametrize("rel", FACE_CLIPS, ids=lambda r: r.rsplit("/", 1)[-1])
def test_acquisition_frame_is_on_the_lips_or_not_trusted(rel):
    """Frame 0 of every face clip, analysed alone (an acquisition): on the lips, or not found,
    or found with a low confidence -- never a confident wrong contour."""
    ref = load_reference(shared_file(rel.rsplit(".", 1)[0] + ".mediapipe.json"))[0]
    assert ref.get("face")
    rec = LipAnalyzer().process(_first_frame(rel), 0.0)
    if not rec.found:
        print(f"\n{rel}: frame 0 not found ({rec.reason})")
        return
    ok, msg = _on_lips(rec, ref)
    print(f"\n{rel}: frame 0 {msg}")
    assert ok or rec.confidence <= LOW_CONF, msg


@pytest.mark.shared_data
def test_dimwarm_acquisition_is_on_the_lips():
    """The case of the issue: dim warm light, frame 0 now lies on the lips (the first shift's
    fit is not confirmed by its refinement, the next one is), and so do the next frames."""
    rel = "video/variants/single_face_dimwarm.mp4"
    refs = load_reference(shared_file(rel.rsplit(".", 1)[0] + ".mediapipe.json"))
    an = LipAnalyzer()
    for i, img in enumerate(open_video(shared_file(rel))):
        if i > 3:
            break
        rec = an.process(img, i / 30.0)
        assert rec.found, rec.reason
        ok, msg = _on_lips(rec, refs[i])
        assert ok, f"frame {i}: {msg}"


def test_unconfirmed_acquisition_is_reported_with_a_lower_confidence(monkeypatch):
    """When no refinement confirms an acquisition fit, the first fit is still reported (the
    best guess there is) with its confidence scaled by UNCONFIRMED_CONF; the tracker then
    carries on from it."""
    img = _first_frame("video/single_face.mp4")
    base = LipAnalyzer().process(img, 0.0)
    assert base.found

    an = LipAnalyzer()
    real = an._analyse

    def no_refinement(frame, pose, initial, lazy=False):
        if not initial:  # every refinement (and every tracked frame) fails
            return an._fail("the lip model does not fit the region")
        return real(frame, pose, initial, lazy)

    monkeypatch.setattr(an, "_analyse", no_refinement)
    rec = an.process(img, 0.0)
    assert rec.found
    assert rec.confidence < base.confidence
    # the fallback is the first shift's own fit, scaled (not the refined one)
    assert rec.confidence <= lip_track.UNCONFIRMED_CONF * 1.0 + 1e-9
    assert math.isfinite(rec.w) and rec.w > 0


# -- verification: the corner line's angle (VERIFY_TURN) ------------------------------------


def _raw_angle_errors(rel, last):
    """``[(frame, tracked - reference corner-line angle, degrees)]`` of the found frames up to
    ``last``, unsmoothed (LipAnalyzer.process, as the tracker sees them)."""
    refs = load_reference(shared_file(rel.rsplit(".", 1)[0] + ".mediapipe.json"))
    an, out = LipAnalyzer(), []
    for i, img in enumerate(open_video(shared_file(rel))):
        if i > last:
            break
        rec = an.process(img, i / 30.0)
        if rec.found and refs[i].get("face"):
            out.append((i, (rec.angle_deg - refs[i]["angle_deg"] + 180.0) % 360.0 - 180.0))
    return out


@pytest.mark.shared_data
def test_a_corner_line_turned_from_the_face_is_reacquired(monkeypatch):
    """face_noface, frames 48-53: after a re-acquisition at 47 the tracked corner line turned
    frame by frame to 20-24 degrees off the reference while the mouth's centre and width stayed
    within the verification's tolerances. The verification's turn check (the corner line
    against YuNet's roll, relative to the two at acquisition) re-acquires it: no frame of the
    face part is then more than VERIFY_TURN off. Without the check (VERIFY_TURN infinite) the
    same frames are, so the test can fail."""
    rel = "video/face_noface.mov"
    limit = lip_track.VERIFY_TURN
    bad = [(i, round(a, 1)) for i, a in _raw_angle_errors(rel, 71) if abs(a) > limit]
    assert not bad, f"frames whose corner line is over {limit} deg off: {bad}"
    monkeypatch.setattr(lip_track, "VERIFY_TURN", math.inf)
    bad = [(i, round(a, 1)) for i, a in _raw_angle_errors(rel, 71) if abs(a) > limit]
    assert bad, "without the turn check no frame drifted: this test no longer tests it"


@pytest.mark.shared_data
def test_turn_check_compares_the_change_since_acquisition(monkeypatch):
    """A verification whose corner line turned from the detector's roll by more than
    VERIFY_TURN since acquisition restarts the tracker from the verifying face (a fresh
    acquisition: the reference offset is measured again); a smaller turn, or a bias of the
    detector's roll that was already there at acquisition, does not."""
    imgs = []
    for i, img in enumerate(open_video(shared_file("video/single_face.mp4"))):
        if i > 1:
            break
        imgs.append(img)

    def second_frame(turn_deg):
        an = LipAnalyzer()
        assert an.process(imgs[0], 0.0).found
        off0 = an._turn_off
        assert off0 is not None  # YuNet: a measured roll
        # as if the tracked line had turned by turn_deg since acquisition
        an._turn_off = off0 - math.radians(turn_deg)
        an._verified = -math.inf  # verify on the next frame
        acquisitions = []
        real = an.detector.detect_near

        def near(*a, **k):
            box = real(*a, **k)
            acquisitions.append(box)
            return box

        monkeypatch.setattr(an.detector, "detect_near", near)
        rec = an.process(imgs[1], 1 / 30.0)
        assert acquisitions and acquisitions[0] is not None  # the verification ran
        return rec, an._turn_off, off0

    rec, off, off0 = second_frame(lip_track.VERIFY_TURN + 5.0)
    assert rec.found
    # re-acquired: the offset is the fresh one (near the first acquisition's), not the shifted
    assert abs(off - off0) < math.radians(lip_track.VERIFY_TURN)
    rec, off, off0 = second_frame(lip_track.VERIFY_TURN - 5.0)
    assert rec.found
    assert off == pytest.approx(off0 - math.radians(lip_track.VERIFY_TURN - 5.0))  # kept
