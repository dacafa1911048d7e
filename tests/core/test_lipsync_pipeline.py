"""Lip-sync end to end on real video: the 3D lips follow the speaker (fidelity measured through
the render camera), calibration lowers the error, the side-by-side MP4 has the input's frames."""

import json

import numpy as np
import pytest

from nurbsface.core import lipsync as L
from tests.conftest import shared_file


@pytest.fixture(scope="module")
def rig():
    from nurbsface.core.head import load_default_head
    from nurbsface.core.placement import muscles_for

    mesh = load_default_head()
    return mesh, muscles_for(mesh)  # the set the app, the CLI and the gains file use


@pytest.fixture(scope="module")
def single_track():
    from nurbsface.core.lips.track import analyze_video

    return analyze_video(shared_file("video/single_face.mp4"))


def _fidelity(track, gains, mesh, ms):
    cam = L.default_camera(mesh)
    r = L.drive(track, gains)
    L.measure_result(r, mesh, ms.deform, cam, (640, 640))
    return r, L.summarise(r.errors)


def test_default_gains_follow_the_video(rig, single_track):
    mesh, ms = rig
    r, med = _fidelity(single_track, L.default_gains(), mesh, ms)
    print(
        "\nsingle_face.mp4, default gains: median fidelity error "
        + ", ".join(f"{k} {v:.2%}" for k, v in med.items())
    )
    assert med["w"] <= 0.05  # relative to the neutral half-width
    for k in ("h1", "h2", "gap"):
        assert med[k] <= 0.05, k  # in mouth widths
    # the 3D mouth opening rises and falls with the speaker's
    ok = r.found
    c = np.corrcoef(
        r.q_video["gap"][ok] + r.q_video["h2"][ok], r.q_3d["gap"][ok] + r.q_3d["h2"][ok]
    )[0, 1]
    print(f"correlation of video and 3D mouth opening over time: {c:.3f}")
    assert c > 0.8


def test_calibration_lowers_the_error(rig, single_track):
    mesh, ms = rig
    _, med0 = _fidelity(single_track, L.default_gains(), mesh, ms)
    g = L.calibrate(L.drive(single_track, L.default_gains()), mesh, ms.deform, ms.names)
    _, med1 = _fidelity(single_track, g, mesh, ms)
    print("\ncalibrated: " + ", ".join(f"{k} {v:.2%}" for k, v in med1.items()))
    assert sum(med1.values()) < sum(med0.values())


def test_default_gains_file_matches_the_built_in_head(rig):
    """resources/lipsync_gains.json is what derive_default_gains gives on today's head and
    muscles (regenerate with python -m nurbsface.core.lipsync)."""
    mesh, ms = rig
    shipped = L.default_gains()
    derived = L.derive_default_gains(mesh, ms.deform, ms.names)
    assert set(shipped.rows) == set(derived.rows)
    for m, row in derived.rows.items():
        for f, g in row.items():
            assert shipped.rows[m].get(f, 0.0) == pytest.approx(g, rel=0.05, abs=0.02), (m, f)
    assert shipped.lift_per_gap == pytest.approx(derived.lift_per_gap, abs=0.01)
    # and it is what the head's jaw does to its corners: lift per opening at small and large
    meas = L.LipMeasurer(mesh, L.default_camera(mesh), (640, 640))
    for a in (0.15, 0.9):
        q = meas.q(ms.deform({"jaw": a}))
        assert float(q["gap"]) > 0.05
        assert float(q["lift"]) / float(q["gap"]) == pytest.approx(shipped.lift_per_gap, rel=0.08)
    assert shipped.lift_per_gap < -0.2  # the built-in head's jaw drags its corners down


def test_lipsync_command_writes_side_by_side_video_and_report(tmp_path, single_track):
    import cv2

    from nurbsface.app.cli import main

    video = shared_file("video/single_face.mp4")
    track = tmp_path / "t.json"
    single_track.save(track)
    out, rep = tmp_path / "out.mp4", tmp_path / "rep.json"
    assert (
        main(
            [
                "lipsync",
                str(video),
                "--out",
                str(out),
                "--report",
                str(rep),
                "--track",
                str(track),
                "--quiet",
            ]
        )
        == 0
    )
    cap = cv2.VideoCapture(str(out))
    src = cv2.VideoCapture(str(video))
    n_out, n_in = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), int(src.get(cv2.CAP_PROP_FRAME_COUNT))
    assert n_out == n_in == 72
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(src.get(cv2.CAP_PROP_FPS), rel=1e-3)
    w_in, h_in = int(src.get(3)), int(src.get(4))
    assert int(cap.get(3)) == w_in + h_in and int(cap.get(4)) == h_in
    # left half is the video (with the contour drawn), right half the head on a dark background
    cap.set(cv2.CAP_PROP_POS_FRAMES, 30)
    ok, frame = cap.read()
    src.set(cv2.CAP_PROP_POS_FRAMES, 30)
    ok2, orig = src.read()
    assert ok and ok2
    left = frame[:, :w_in].astype(int)
    assert np.median(np.abs(left - orig.astype(int))) < 8
    right = frame[:, w_in:]
    assert (right.mean(axis=2) > 60).mean() > 0.3  # the skin fills the panel
    report = json.loads(rep.read_text())
    assert report["frames"] == 72 and len(report["per_frame"]) == 72
    assert set(report["median_error"]) == {"w", "h1", "h2", "gap"}
    # refuses to overwrite without --force
    assert main(["lipsync", str(video), "--out", str(out), "--track", str(track), "--quiet"]) == 1
