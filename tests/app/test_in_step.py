"""Issue 11 item 4 (CLI side): a lip track must come from the video it is used with; animate,
export --mp4 carry the video's audio; the CSV has the lip columns whenever there is a track."""

from __future__ import annotations

import csv
from fractions import Fraction

import numpy as np
import pytest

from nurbsface.core.errors import FileFormatError


def make_video(path, *, fps=30, n=20, size=(64, 48), audio_s=None):
    """A small H.264 MP4 (moving gradient) with an optional 440 Hz AAC tone of ``audio_s`` s."""
    import av

    w, h = size
    with av.open(str(path), "w") as c:
        vs = c.add_stream("libx264", rate=Fraction(fps))
        vs.width, vs.height, vs.pix_fmt = w, h, "yuv420p"
        a_s = c.add_stream("aac", rate=44100) if audio_s else None
        for i in range(n):
            img = np.full((h, w, 3), 40, np.uint8)
            img[:, (i * 3) % w] = 255
            for p in vs.encode(av.VideoFrame.from_ndarray(img, format="bgr24")):
                c.mux(p)
        for p in vs.encode():
            c.mux(p)
        if a_s is not None:
            sr, t0, chunk = 44100, 0, 1024
            total = int(audio_s * sr)
            while t0 < total:
                k = min(chunk, total - t0)
                t = (t0 + np.arange(k)) / sr
                x = (0.3 * np.sin(2 * np.pi * 440 * t)).astype(np.float32)[None]
                fr = av.AudioFrame.from_ndarray(x, format="fltp", layout="mono")
                fr.sample_rate, fr.pts = sr, t0
                for p in a_s.encode(fr):
                    c.mux(p)
                t0 += k
            for p in a_s.encode():
                c.mux(p)
    return path


def fake_track(fps=30.0, n=20, size=(64, 48)):
    from nurbsface.core.lips.track import LipFrame, LipTrack

    frames = [LipFrame(frame=i, time=i / fps) for i in range(n)]
    return LipTrack(video="v.mp4", fps=fps, frame_size=size, frames=frames)


def test_track_video_mismatch_names_what_differs(tmp_path):
    from nurbsface.core.project import (
        FRAME_COUNT_SLACK,
        check_track_matches_video,
        track_video_mismatch,
    )

    v = make_video(tmp_path / "v.mp4")
    assert track_video_mismatch(fake_track(), v) is None
    # the container's count is an estimate: a frame or two of slack, no more
    assert track_video_mismatch(fake_track(n=20 - FRAME_COUNT_SLACK), v) is None
    assert "frames" in track_video_mismatch(fake_track(n=20 + FRAME_COUNT_SLACK + 1), v)
    assert "9 frames" in track_video_mismatch(fake_track(n=9), v)
    assert "frame size 80x48" in track_video_mismatch(fake_track(size=(80, 48)), v)
    assert "25 fps" in track_video_mismatch(fake_track(fps=25.0), v)
    with pytest.raises(FileFormatError) as e:
        check_track_matches_video(fake_track(fps=25.0), v, tmp_path / "t.json")
    msg = str(e.value)
    assert "\n" not in msg and "t.json" in msg and "v.mp4" in msg and "25 fps" in msg


def test_shared_clip_tracks_match_their_videos():
    """A real track made from a shared clip is accepted (constant and variable rate)."""
    from nurbsface.core.lips.track import LipTrack
    from nurbsface.core.project import track_video_mismatch
    from nurbsface.core.video import open_video
    from tests.conftest import shared_file

    for name in ("video/single_face.mp4", "video/no_face.mp4"):
        v = shared_file(name)
        with open_video(v) as r:
            n = sum(1 for _ in r)
            fps, size = r.fps, r.size
        tr = LipTrack(
            video=v.name, fps=fps, frame_size=size, frames=fake_track(fps, n, size).frames
        )
        assert track_video_mismatch(tr, v) is None, name


def test_lipsync_track_of_another_video_is_refused(tmp_path, capsys):
    from nurbsface.app.cli import main

    v = make_video(tmp_path / "v.mp4")
    t = tmp_path / "other.json"
    fake_track(size=(96, 48)).save(t)
    rc = main(["lipsync", str(v), "--track", str(t), "--out", str(tmp_path / "o.mp4"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and not (tmp_path / "o.mp4").exists()
    assert len(err) == 1 and "other.json" in err[0] and "v.mp4" in err[0] and "96x48" in err[0]


def test_project_with_a_track_of_another_video_does_not_load(tmp_path):
    from nurbsface.core.project import Project
    from nurbsface.core.timeline import LipSource, Timeline

    v = make_video(tmp_path / "v.mp4")
    for track, ok in ((fake_track(), True), (fake_track(n=40), False)):
        p = Project()
        p.timeline = Timeline(
            fps=30.0, duration=len(track.frames) / 30.0, lip_source=LipSource(data=track.to_dict())
        )
        p.video = v
        p.save(tmp_path / "p.json")
        if ok:
            assert len(Project.load(tmp_path / "p.json").timeline.lip_source.track.frames) == 20
        else:
            with pytest.raises(
                FileFormatError, match=r"p\.json.*v\.mp4.*40 frames, the video has 20"
            ):
                Project.load(tmp_path / "p.json")


def speaking_video(path, tone_s=2.4):
    """The shared 30 fps face clip (72 frames) with its sound replaced by a 440 Hz AAC tone of
    ``tone_s`` s (the video packets copied as they are)."""
    import av

    from tests.conftest import shared_file

    src = shared_file("video/single_face.mp4")
    with av.open(str(src)) as inp, av.open(str(path), "w") as out:
        vin = inp.streams.video[0]
        vout = out.add_stream_from_template(vin)
        a_s = out.add_stream("aac", rate=44100)
        for pkt in inp.demux(vin):
            if pkt.dts is None:
                continue
            pkt.stream = vout
            out.mux(pkt)
        sr, t0, chunk, total = 44100, 0, 1024, int(tone_s * 44100)
        while t0 < total:
            k = min(chunk, total - t0)
            x = (0.3 * np.sin(2 * np.pi * 440 * (t0 + np.arange(k)) / sr)).astype(np.float32)[None]
            fr = av.AudioFrame.from_ndarray(x, format="fltp", layout="mono")
            fr.sample_rate, fr.pts = sr, t0
            for p in a_s.encode(fr):
                out.mux(p)
            t0 += k
        for p in a_s.encode():
            out.mux(p)
    return path


def audio_seconds(path) -> float:
    """Seconds of decoded audio in ``path`` (0 without an audio stream)."""
    import av

    with av.open(str(path)) as c:
        if not c.streams.audio:
            return 0.0
        a = c.streams.audio[0]
        return sum(f.samples for f in c.decode(a)) / float(a.codec_context.sample_rate)


@pytest.fixture(scope="module")
def video_project(tmp_path_factory):
    """``nurbsface new P --video V`` (V: 72 frames at 30 fps with a 2.4 s tone) and the same with
    ``--bake``."""
    from nurbsface.app.cli import main

    d = tmp_path_factory.mktemp("instep")
    v = speaking_video(d / "speech.mp4")
    p, pb = d / "p.json", d / "baked.json"
    assert main(["new", str(p), "--video", str(v), "--quiet"]) == 0
    assert main(["new", str(pb), "--video", str(v), "--bake", "--quiet"]) == 0
    return d, v, p, pb


def test_animate_and_export_mp4_carry_the_videos_audio(video_project, capsys):
    from nurbsface.app.cli import main
    from nurbsface.core.project import Project, timeline_is_the_videos
    from nurbsface.core.video import open_video

    d, v, p, _ = video_project
    assert timeline_is_the_videos(Project.load(p))
    a = d / "a.mp4"
    assert main(["animate", str(p), "--out", str(a), "--size", "64x64", "--quiet"]) == 0
    assert "audio of speech.mp4" in capsys.readouterr().out
    with open_video(a) as r:
        assert sum(1 for _ in r) == 72
    assert abs(audio_seconds(a) - 2.4) < 0.1
    e = d / "e.mp4"
    # another output rate over the same seconds keeps the sound in step
    assert (
        main(["export", str(p), "--mp4", str(e), "--size", "64x64", "--fps", "10", "--quiet"]) == 0
    )
    assert "audio of speech.mp4" in capsys.readouterr().out
    assert abs(audio_seconds(e) - 2.4) < 0.1
    # a timeline that is not the video's (another length) gets no sound
    proj = Project.load(p)
    proj.timeline.set_duration(1.0)
    assert not timeline_is_the_videos(proj)
    proj.save(d / "short.json")
    s = d / "s.mp4"
    assert (
        main(
            [
                "animate",
                str(d / "short.json"),
                "--out",
                str(s),
                "--size",
                "64x64",
                "--fps",
                "10",
                "--quiet",
            ]
        )
        == 0
    )
    assert audio_seconds(s) == 0.0


def test_csv_has_the_lip_columns_also_after_bake(video_project):
    from nurbsface.app.cli import main
    from nurbsface.core.lipsync import SHAPE_PARAMS

    d, _, p, pb = video_project
    want = [f"lip_{k}" for k in ("w", "h1", "h2", "x_off", "delta", "gap", *SHAPE_PARAMS)]
    for proj in (p, pb):
        out = d / f"{proj.stem}.csv"
        assert main(["export", str(proj), "--csv", str(out), "--quiet"]) == 0
        with open(out, newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == 72
        assert all(c in rows[0] for c in want), (proj.name, list(rows[0])[-8:])
        w = [float(r["lip_w"]) for r in rows if r["lip_w"]]
        assert len(w) > 36 and max(w) > min(w) > 0  # the video's measured widths, frame by frame
