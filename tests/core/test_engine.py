"""The one-place engine pieces of issue 12: the streaming lip driver, the seeking frame reader,
the muscle-set decision and the validation layer."""

from __future__ import annotations

import numpy as np
import pytest

from nurbsface.core import lipsync as L
from nurbsface.core.errors import FileFormatError
from nurbsface.core.jsonio import Reader
from nurbsface.core.lips.track import LipFrame, LipTrack
from tests.conftest import shared_file


def _track(n=60, fps=25.0) -> LipTrack:
    rng = np.random.default_rng(3)
    frames = []
    for i in range(n):
        o = max(0.0, np.sin(i / 6.0))
        frames.append(
            LipFrame(
                i,
                i / fps,
                i % 9 != 4,
                w=60 + 6 * o + rng.normal(0, 0.3),
                h1=12.0,
                h2=14 + 5 * o,
                x_off=0.0,
                delta=0.0,
                skew=0.0,
                angle_deg=0.0,
                center=(320.0, 300.0),
                gap=16 * o,
                confidence=0.9,
            )
        )
    return LipTrack("synthetic.mp4", fps, (640, 480), frames)


def test_lip_stream_is_drive_with_a_running_neutral():
    tr = _track()
    g = L.default_gains()
    s = L.LipStream(g, warmup=8)
    got = [s.push(f) for f in tr.frames]
    arrays, found = L.track_arrays(tr)
    seen = np.nonzero(found)[0][:8]
    sub = {k: v[seen] for k, v in arrays.items()}
    p0 = L.neutral_reference(sub, np.ones(len(seen), bool), None, g.relaxed_fraction)
    assert s.p0 == pytest.approx(p0)
    want = L.activations(g, L.normalise(arrays, p0))  # the mapping LipStream and drive use
    want = L.ease_missing(want, found, L.frame_times(tr, len(found)))  # drive's easing
    # beyond the easing windows (< 0.3 s) of the frames before the neutral was frozen
    for i in range(seen[-1] + 10, len(found)):
        assert got[i] == pytest.approx({m: float(a[i]) for m, a in want.items()}, abs=1e-9), i
    assert max(v for a in got for v in a.values()) > 0.2  # it drives the mouth


@pytest.mark.shared_data
def test_frame_reader_seeks_to_the_frames_iteration_gives():
    from nurbsface.core.video import open_frames, open_video

    path = shared_file("video/single_face.mp4")
    with open_video(path) as r:
        frames = list(r)
    with open_frames(path) as fr:
        assert fr.fps == pytest.approx(30.0)
        for i in (0, 5, 6, 40, 3, 71):  # forwards, sequential, backwards, the last
            img = fr.get(i)
            assert img is not None and img.shape == frames[i].shape
            assert np.abs(img.astype(int) - frames[i]).mean() < 1.0, i
        assert fr.get(len(frames) + 5) is None


def test_muscles_for_is_the_one_decision(tmp_path):
    from nurbsface.core.head import load_default_head
    from nurbsface.core.mesh import FaceMesh
    from nurbsface.core.placement import default_muscle_set, muscles_for
    from nurbsface.core.project import Project

    head = load_default_head()
    shipped = muscles_for(head)
    acts = {n: 0.6 for n in shipped.names}
    np.testing.assert_allclose(shipped.deform(acts), default_muscle_set(head).deform(acts))
    p = Project(muscles=shipped.to_dict())
    p.muscles.set_param("zygomaticus_major_l", "K", 2.0)
    assert muscles_for(head, p) is p.muscles  # the project's own set wins
    bare = FaceMesh(head.vertices * 0.5, head.faces, source=tmp_path / "x.obj", name="x")
    with pytest.raises(FileFormatError, match="landmarks"):
        muscles_for(bare)
    empty = muscles_for(bare, empty_ok=True)
    assert empty.names == [] and np.isfinite(empty.face.origin).all()


def test_one_reader_names_file_and_field():
    r = Reader("f.json")
    assert r.numbers([[1, 2, 3]], "pts", (None, 3)).shape == (1, 3)
    for bad, msg in (([[1, 2]], "shape"), ([[1, "x", 3]], "numbers"), ([[1e300, 0, 0]], "beyond")):
        with pytest.raises(FileFormatError, match=f"f.json: pts: .*{msg}"):
            r.numbers(bad, "pts", (None, 3))
    g = L.Gains.from_dict({"rows": {"jaw": {"gap+": 1}}})
    assert g.rows == {"jaw": {"gap+": 1.0}} and g.relaxed_fraction == 0.2
    with pytest.raises(FileFormatError, match="gains.neutral_frame"):
        L.Gains.from_dict({"rows": {}, "neutral_frame": 0.5})
    with pytest.raises(FileFormatError, match="gains.relaxed_fraction: missing"):
        L.Gains.from_dict({"rows": {}, "neutral_frame": None}, complete=True)
