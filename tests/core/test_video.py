"""core/video.py: validation of bad inputs, reading, H.264 writing (atomic, audio pass-through)."""

from __future__ import annotations

import numpy as np
import pytest

from nurbsface.core.errors import FileFormatError
from nurbsface.core.video import VideoWriter, open_video
from tests.conftest import shared_file


def _frames(n=12, size=(64, 48)):
    w, h = size
    out = []
    for i in range(n):
        f = np.zeros((h, w, 3), np.uint8)
        f[:, : (i * 5) % w] = (40, 120, 220)
        f[h // 3 : h // 2, w // 4 : w // 2] = (255, 255, 255)
        out.append(f)
    return out


def test_missing_path_names_file(tmp_path):
    p = tmp_path / "nope.mp4"
    with pytest.raises(FileFormatError, match="nope.mp4: no such file"):
        open_video(p)


def test_text_file_renamed_mp4(tmp_path):
    p = tmp_path / "notes.mp4"
    p.write_text("this is not a video\n" * 20)
    with pytest.raises(FileFormatError, match="notes.mp4"):
        open_video(p)


def test_binary_garbage_and_empty(tmp_path):
    p = tmp_path / "garbage.mov"
    p.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(FileFormatError, match="garbage.mov"):
        open_video(p)
    e = tmp_path / "empty.mp4"
    e.write_bytes(b"")
    with pytest.raises(FileFormatError, match="empty"):
        open_video(e)
    with pytest.raises(FileFormatError, match="folder"):
        open_video(tmp_path)


def test_truncated_shared_video(tmp_path):
    src = shared_file("video/single_face.mp4").read_bytes()
    for frac in (0.05, 0.5, 0.97):
        p = tmp_path / f"cut{frac}.mp4"
        p.write_bytes(src[: int(len(src) * frac)])
        try:
            r = open_video(p)
        except FileFormatError as exc:
            assert p.name in str(exc)
            continue
        n = sum(1 for _ in r)  # must terminate, frames decodable up to the cut
        assert n <= 72


def test_write_read_roundtrip_odd_size(tmp_path):
    out = tmp_path / "o.mp4"
    frames = _frames(size=(65, 47))
    with VideoWriter(out, 25.0, (65, 47)) as vw:
        for f in frames:
            vw.write(f)
    r = open_video(out)
    assert r.size == (66, 48)  # padded to even
    assert abs(r.fps - 25.0) < 1e-3
    got = list(r)
    assert len(got) == len(frames)
    err = np.abs(got[5][:47, :65].astype(int) - frames[5].astype(int)).mean()
    assert err < 8.0, err


def test_writer_failure_keeps_existing_file(tmp_path):
    out = tmp_path / "keep.mp4"
    out.write_bytes(b"old content")
    with pytest.raises(RuntimeError):
        with VideoWriter(out, 30.0, (32, 32)) as vw:
            vw.write(np.zeros((32, 32, 3), np.uint8))
            raise RuntimeError("boom")
    assert out.read_bytes() == b"old content"
    assert [p.name for p in tmp_path.iterdir()] == ["keep.mp4"]


def test_audio_pass_through(tmp_path):
    import av

    src = tmp_path / "with_audio.mp4"
    with av.open(str(src), "w") as c:
        vs = c.add_stream("libx264", rate=25)
        vs.width, vs.height, vs.pix_fmt = 32, 32, "yuv420p"
        aus = c.add_stream("aac", rate=44100)
        for f in _frames(10, (32, 32)):
            for pkt in vs.encode(av.VideoFrame.from_ndarray(f, format="bgr24")):
                c.mux(pkt)
        for pkt in vs.encode(None):
            c.mux(pkt)
        t = np.arange(44100 // 2) / 44100.0
        samples = (0.2 * np.sin(2 * np.pi * 440 * t)).astype(np.float32)[None, :]
        for k in range(0, samples.shape[1], 1024):
            fr = av.AudioFrame.from_ndarray(
                samples[:, k : k + 1024].copy(), format="fltp", layout="mono"
            )
            fr.sample_rate = 44100
            for pkt in aus.encode(fr):
                c.mux(pkt)
        for pkt in aus.encode(None):
            c.mux(pkt)
    out = tmp_path / "out.mp4"
    with VideoWriter(out, 25.0, (32, 32), audio_from=src) as vw:
        for f in _frames(10, (32, 32)):
            vw.write(f)
    with av.open(str(out)) as c:
        kinds = sorted(s.type for s in c.streams)
        vcodec = c.streams.video[0].codec_context.name
    assert kinds == ["audio", "video"]
    assert vcodec == "h264"
