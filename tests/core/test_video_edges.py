"""Video edge cases (issue 13 item 9): a damaged stretch, variable frame rate, grayscale."""

from __future__ import annotations

import warnings

import numpy as np

from nurbsface.core.errors import NurbsfaceWarning
from nurbsface.core.video import is_grayscale_video, open_video
from tests.app.test_cli_matrix import damage_middle, write_video


def _level(img) -> int:
    """The frame index (mod 32) a test frame encodes in its red channel (8 i mod 256)."""
    return int(round(float(np.median(img[:, :, 2])) / 8)) % 32


def test_damaged_middle_is_skipped_and_counted(tmp_path):
    write_video(tmp_path / "ok.mp4", n=60, fps=25)
    damage_middle(tmp_path / "ok.mp4", tmp_path / "bad.mp4")
    r = open_video(tmp_path / "bad.mp4")
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        frames = list(r)
    assert len(frames) == 60 and r.frames_read == 60  # the 3-failure stop read only 27
    assert 0 < r.frames_lost < 60
    assert any(
        issubclass(w.category, NurbsfaceWarning) and "damaged" in str(w.message) for w in got
    )
    levels = [_level(f) for f in frames]
    assert levels[:27] == list(range(27))  # before the damage: every frame
    # after it decoding went on: new pictures again at the end (not the last good one held)
    assert len({f.tobytes() for f in frames[-4:]}) >= 2
    clean = open_video(tmp_path / "ok.mp4")
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        assert len(list(clean)) == 60
    assert clean.frames_lost == 0 and not got


def test_variable_frame_rate_is_placed_by_timestamps(tmp_path):
    """Frames held 60 ms and 20 ms alternately: frame i of the reader is at i / fps s."""
    pts, t = [], 0
    for i in range(30):
        pts.append(t)
        t += 60 if i % 2 == 0 else 20
    write_video(tmp_path / "vfr.mp4", n=30, pts_ms=pts)
    r = open_video(tmp_path / "vfr.mp4")
    frames = list(r)
    assert r.variable_rate
    duration = (pts[-1] + 20) / 1000
    assert abs(len(frames) / r.fps - duration) <= 1.5 / r.fps  # no drift
    for k, img in enumerate(frames):  # the source frame shown at k / fps
        t = k / r.fps * 1000
        src = max(i for i, p in enumerate(pts) if p <= t + 0.5 * 1000 / r.fps)
        assert _level(img) == src % 32, (k, _level(img), src)


def test_constant_rate_frames_unchanged(tmp_path):
    write_video(tmp_path / "cfr.mp4", n=20, fps=10)
    r = open_video(tmp_path / "cfr.mp4")
    frames = list(r)
    assert not r.variable_rate and r.fps == 10 and len(frames) == 20


def test_grayscale_is_recognised(tmp_path):
    write_video(tmp_path / "g.mp4", gray=True)
    write_video(tmp_path / "c.mp4")
    assert is_grayscale_video(tmp_path / "g.mp4")
    assert not is_grayscale_video(tmp_path / "c.mp4")


def test_frame_reader_of_a_vfr_file_shows_the_same_frames(tmp_path):
    """The lip review shows frame i of the track beside frame i of the video: for a variable
    rate file both are the frame at i / fps s (within one frame: OpenCV seeks such a file by
    its average rate)."""
    from nurbsface.core.video import open_frames

    pts, t = [], 0
    for i in range(30):
        pts.append(t)
        t += 60 if i % 2 == 0 else 20
    write_video(tmp_path / "vfr.mp4", n=30, pts_ms=pts)
    seq = [_level(f) for f in open_video(tmp_path / "vfr.mp4")]
    with open_frames(tmp_path / "vfr.mp4") as fr:
        assert fr.frame_count == len(seq)
        got = [_level(fr.get(k)) for k in (0, 1, 3, 17, len(seq) - 1, 5)]
    want = [seq[k] for k in (0, 1, 3, 17, len(seq) - 1, 5)]
    assert all(abs(g - w) <= 1 for g, w in zip(got, want)), (got, want)
