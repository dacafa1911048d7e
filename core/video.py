"""Video input and output, UI-free.

* :func:`open_video` -> :class:`VideoReader`: OpenCV ``VideoCapture`` with validation. Every
  reading problem (missing path, a folder, an empty file, a file that is not a video, a video
  whose first frame cannot be decoded) is a :class:`~nurbsface.core.errors.FileFormatError`
  naming the file. Iteration yields BGR ``uint8`` frames ``(h, w, 3)`` at the constant rate
  ``reader.fps``, placed by the frames' own timestamps (decoded with PyAV): a variable-frame-rate
  video is resampled (a frame held or dropped where the rate changes) so frame ``i`` is at
  ``i / fps`` s; a damaged stretch in the middle is skipped (the last good frame held over it)
  and decoding goes on after it (``reader.frames_lost`` counts the frames lost; a
  :class:`~nurbsface.core.errors.NurbsfaceWarning` says so); a truncated file never hangs
  (``reader.truncated`` tells). ``reader.grayscale`` is True for a video without colour.
* :class:`VideoWriter`: H.264 MP4 (yuv420p, even sizes, readable by OpenCV) with PyAV, written
  atomically through :func:`nurbsface.core.atomic.atomic_path`, with optional audio
  pass-through from a source file (copied when MP4 can hold the codec, else AAC).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .atomic import atomic_path
from .errors import FileFormatError, NurbsfaceError, NurbsfaceWarning

if TYPE_CHECKING:  # PyAV is imported lazily at run time
    from av.audio.stream import AudioStream
    from av.container import InputContainer

__all__ = [
    "VideoReader",
    "VideoWriter",
    "FrameReader",
    "open_video",
    "open_frames",
    "open_camera",
    "is_grayscale_video",
    "VIDEO_SUFFIXES",
]

VIDEO_SUFFIXES = (".mp4", ".mov", ".m4v", ".avi", ".mkv", ".webm", ".mpg", ".mpeg", ".wmv")

#: Frames OpenCV may fail to decode in a row before the reader gives up (a damaged packet in the
#: middle is skipped by FFmpeg itself; consecutive failures mean the data has ended).
_MAX_FAILED_READS = 3


def _cv2():
    import os

    # FFmpeg prints its own complaints ("moov atom not found") on stderr for damaged files;
    # the reader reports those as one clear error instead. Set before OpenCV opens a capture.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    import cv2

    return cv2


class VideoReader:
    """A validated video opened with OpenCV; iterate it for BGR ``uint8`` frames ``(h, w, 3)``.

    Attributes: ``path``, ``fps`` (frames per second, > 0; 30 when the container does not say),
    ``frame_count`` (the container's count; may be off by a few frames, ``frames_read`` is the
    real count after iterating), ``size`` ``(width, height)`` in pixels, ``truncated`` (True when
    decoding stopped well before ``frame_count``). Iterating twice re-opens the file.
    """

    def __init__(self, path, cap, first: np.ndarray):
        cv2 = _cv2()
        self.path = Path(path)
        self.frames_lost = 0
        self.variable_rate = False
        self.grayscale = _is_gray(first)
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if math.isfinite(fps) and 0.0 < fps < 1000.0 else 30.0
        n = cap.get(cv2.CAP_PROP_FRAME_COUNT)
        self.frame_count = int(n) if math.isfinite(n) and n > 0 else 0
        self.size = (int(first.shape[1]), int(first.shape[0]))
        self.frames_read = 0
        self.truncated = False
        self._cap = cap
        self._first: np.ndarray | None = first  # the frame read when opening, until iterated

    def __repr__(self) -> str:
        return (
            f"VideoReader({str(self.path)!r}, fps={self.fps:.3f}, "
            f"frame_count={self.frame_count}, size={self.size})"
        )

    def __len__(self) -> int:
        return self.frame_count

    def __iter__(self) -> Iterator[np.ndarray]:
        frames = self._iter_av()
        try:
            first = next(frames)
        except _NoAv:
            yield from self._iter_cv()
            return
        except StopIteration:
            return
        self.close()
        yield first
        yield from frames

    def _iter_av(self) -> Iterator[np.ndarray]:
        """Decode with PyAV, skip damaged packets, place frames by their timestamps."""
        try:
            import av
            import av.logging

            av.logging.set_level(av.logging.PANIC)  # damaged packets are counted, not printed
            container = av.open(str(self.path))
        except Exception:  # noqa: BLE001 - fall back to OpenCV's own decoding
            raise _NoAv() from None
        try:
            streams = container.streams.video
            if not streams:
                raise _NoAv()
            stream = streams[0]
            stream.thread_type = "AUTO"
            step = 1.0 / self.fps
            n_out = 0  # frames yielded
            errors = 0  # packets that failed to decode
            held = 0  # output slots filled by holding the previous frame
            t0 = None
            prev = None
            prev_t = None
            deltas: list[float] = []
            failed_run = 0
            for pkt in container.demux(stream):
                try:
                    decoded = pkt.decode()
                    failed_run = 0
                except av.error.FFmpegError:
                    errors += 1
                    failed_run += 1
                    if failed_run > 100000:
                        break
                    continue
                for fr in decoded:
                    img = fr.to_ndarray(format="bgr24")
                    if n_out == 0 and prev is None:
                        if (img.shape[1], img.shape[0]) != self.size:
                            raise _NoAv()  # rotated by OpenCV (display matrix): use OpenCV
                    t = fr.time
                    if t is None or not math.isfinite(t):
                        t = (prev_t + step) if prev_t is not None else 0.0
                    if t0 is None:
                        t0 = t
                    t -= t0
                    if prev_t is not None and t > prev_t:
                        deltas.append(t - prev_t)
                    if prev_t is not None and t <= prev_t - 0.5 * step:
                        continue  # out of order after damage: drop it
                    # hold the previous frame over slots this frame is late for
                    while prev is not None and n_out * step < t - 0.5 * step:
                        n_out += 1
                        held += 1
                        yield prev
                    prev, prev_t = img, t
                    if t >= n_out * step - 0.5 * step:
                        n_out += 1
                        yield img
                    # else: earlier than the next slot (a faster stretch): kept as prev only
            if prev is not None and n_out == 0:
                n_out += 1
                yield prev
        finally:
            container.close()
            self.frames_read = n_out if t0 is not None else 0
            if deltas and not self.variable_rate:
                d = np.asarray(deltas)
                med = float(np.median(d))
                self.variable_rate = bool(med > 0 and np.mean(np.abs(d - med) > 0.25 * med) > 0.05)
            self.frames_lost = int(errors) if t0 is not None else 0
            self.truncated = bool(
                self.frame_count and self.frames_read < 0.9 * self.frame_count - 2
            )
            if t0 is not None and errors:
                import warnings

                warnings.warn(
                    NurbsfaceWarning(
                        f"{self.path}: {errors} damaged frame{'s' if errors != 1 else ''} could not be "
                        f"decoded and were skipped (the previous frame is held over them)"
                    ),
                    stacklevel=2,
                )
            del held

    def _iter_cv(self) -> Iterator[np.ndarray]:
        cv2 = _cv2()
        cap, first = self._cap, self._first
        self._cap = self._first = None
        if cap is None:  # second pass: re-open
            cap = cv2.VideoCapture(str(self.path))
            ok, first = cap.read() if cap.isOpened() else (False, None)
            if not ok:
                cap.release()
                raise FileFormatError(self.path, "cannot be read again (has the file changed?)")
        n = 0
        try:
            frame = first
            failed = 0
            while True:
                if frame is not None:
                    failed = 0
                    n += 1
                    yield _as_bgr(frame)
                if self.frame_count and n >= self.frame_count + 1000:
                    break  # far beyond the container's count: a broken index, stop
                ok, frame = cap.read()
                if not ok or frame is None:
                    frame = None
                    failed += 1
                    if failed >= _MAX_FAILED_READS or not ok:
                        break
        finally:
            cap.release()
            self.frames_read = n
            self.truncated = bool(self.frame_count and n < 0.9 * self.frame_count - 2)

    def frames(self) -> Iterator[np.ndarray]:
        """Same as iterating the reader."""
        return iter(self)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = self._first = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class _NoAv(Exception):
    """PyAV cannot decode this file (or would give other frames than OpenCV): use OpenCV."""


def _is_gray(frame: np.ndarray) -> bool:
    """True when a BGR frame has no colour (every pixel's channels within 2 levels)."""
    f = np.asarray(frame)
    if f.ndim == 2 or f.shape[2] == 1:
        return True
    f = f[::4, ::4, :3].astype(np.int16)
    return bool(
        np.abs(f[..., 0] - f[..., 1]).max() <= 2 and np.abs(f[..., 1] - f[..., 2]).max() <= 2
    )


def is_grayscale_video(path) -> bool:
    """True when the first frame of the video at ``path`` has no colour."""
    r = open_video(path)
    try:
        return r.grayscale
    finally:
        r.close()


def _as_bgr(frame: np.ndarray) -> np.ndarray:
    if frame.ndim == 2:
        return np.repeat(frame[:, :, None], 3, axis=2)
    if frame.shape[2] == 4:
        return np.ascontiguousarray(frame[:, :, :3])
    if frame.dtype != np.uint8:
        return np.clip(frame, 0, 255).astype(np.uint8)
    return frame


def open_video(path) -> VideoReader:
    """Open and validate a video file; raise :class:`FileFormatError` naming it on any problem.

    The first frame is decoded here, so a file that opens but holds no decodable picture (a
    text file renamed ``.mp4``, a zero-length or badly truncated file) fails at once.
    """
    cv2 = _cv2()
    p = Path(path)
    if not p.exists():
        raise FileFormatError(p, "no such file")
    if p.is_dir():
        raise FileFormatError(p, "is a folder, not a video file")
    import stat

    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):  # a FIFO or device would block the read below
            raise FileFormatError(p, "is not a regular file (a device or pipe), not a video")
        size = st.st_size
        with open(p, "rb") as fh:
            head = fh.read(64)
    except OSError as exc:
        raise FileFormatError(p, f"cannot be read ({exc.strerror or exc})") from None
    if size == 0:
        raise FileFormatError(p, "is empty (0 bytes), not a video")
    if _looks_like_text(head):
        raise FileFormatError(p, "is a text file, not a video")
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        cap.release()
        raise FileFormatError(p, "is not a video OpenCV can read (unknown format or damaged file)")
    ok, first = cap.read()
    if not ok or first is None or first.size == 0:
        cap.release()
        raise FileFormatError(p, "holds no decodable frame (truncated, damaged or not a video)")
    reader = VideoReader(p, cap, first)
    _probe_rate(reader)
    return reader


def _probe_rate(reader: VideoReader) -> None:
    """A variable-frame-rate video gets the rate its timestamps need (FFmpeg's guessed rate,
    e.g. 30 for a clip mixing 30 and 24 fps stretches), not the average OpenCV reports: frames
    are then placed by their timestamps (held where the source is slower) and frame ``i`` is at
    ``i / fps`` s. Constant-rate videos are left as OpenCV opened them."""
    try:
        import av

        with av.open(str(reader.path)) as c:
            if not c.streams.video:
                return
            s = c.streams.video[0]
            avg = float(s.average_rate) if s.average_rate else 0.0
            guess = float(s.guessed_rate or s.base_rate or 0)
            if s.duration is not None and s.time_base is not None:
                dur = float(s.duration * s.time_base)
            elif c.duration is not None:
                dur = c.duration / 1e6
            else:
                dur = 0.0
    except Exception:  # noqa: BLE001 - keep OpenCV's view of the file
        return
    if not (avg > 0 and math.isfinite(guess) and 1.0 <= guess <= 240.0):
        return
    if abs(guess / avg - 1.0) > 0.01 and guess > avg:
        reader.variable_rate = True
        reader.fps = guess
        if dur > 0:
            reader.frame_count = int(round(dur * guess))


class FrameReader:
    """Frames of a video by index or one after another (live mode), BGR ``uint8`` ``(h, w, 3)``,
    with the same frame numbering as iterating :class:`VideoReader` (frame ``i`` at ``i / fps``
    s). Made by :func:`open_frames` (a validated file) or :func:`open_camera` (``fps`` 0: a
    camera has no clock of its own).

    A file is decoded in order by the reader's iterator; :meth:`seek` backwards (or far ahead)
    restarts it, except for a constant-rate file, where OpenCV seeks directly.
    """

    def __init__(self, reader: VideoReader | None = None, cap=None):
        self.reader = reader
        self.path = None if reader is None else reader.path
        self.fps = 0.0 if reader is None else float(reader.fps)
        self.frame_count = 0 if reader is None else int(reader.frame_count)
        self._cap = cap  # a camera, or OpenCV's capture of a constant-rate file
        self._it: Iterator[np.ndarray] | None = None  # the reader's frame iterator (in order)
        self._next = 0  # index of the frame the next read() returns

    def read(self) -> np.ndarray | None:
        """The next frame, or None at the end."""
        if self._cap is not None:
            ok, frame = self._cap.read()
            frame = _as_bgr(frame) if ok and frame is not None else None
        else:
            if self._it is None:
                assert self.reader is not None  # a FrameReader has a capture or a reader
                self._it = iter(self.reader)
            frame = next(self._it, None)
        if frame is not None:
            self._next += 1
        return frame

    def grab(self) -> bool:
        """Skip the next frame (False at the end)."""
        if self._cap is not None:
            ok = bool(self._cap.grab())
            self._next += ok
            return ok
        return self.read() is not None

    def seek(self, index: int) -> None:
        """Make frame ``index`` the next one :meth:`read` returns."""
        index = max(0, int(index))
        if index == self._next:
            return
        if self._cap is not None and self.reader is not None:
            self._cap.set(_cv2().CAP_PROP_POS_FRAMES, index)
            self._next = index
            return
        if self._cap is not None:
            raise NurbsfaceError("a camera cannot seek")
        if index < self._next or index - self._next > 250:
            self._it, self._next = None, 0
        while self._next < index and self.grab():
            pass

    def get(self, index: int) -> np.ndarray | None:
        """Frame ``index`` (None outside the video); for a variable-frame-rate file the frame
        shown at ``index / fps`` s, the same one iterating :class:`VideoReader` gives."""
        if index < 0 or (self.frame_count and index >= self.frame_count):
            return None
        self.seek(index)
        return self.read() if self._next == index else None

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
        if self.reader is not None:
            self.reader.close()
        self._it = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def open_frames(path) -> FrameReader:
    """A :class:`FrameReader` over a file validated by :func:`open_video`."""
    r = open_video(path)
    if r.variable_rate:
        fr = FrameReader(r)
        n = _resampled_count(r.path, r.fps)
        if n:
            fr.frame_count = n
        return fr
    cap, r._cap, r._first = r._cap, None, None  # constant rate: OpenCV's capture seeks
    cap.set(_cv2().CAP_PROP_POS_FRAMES, 0)
    return FrameReader(r, cap)


def _resampled_count(path: Path, fps: float) -> int:
    """How many frames iterating a variable-rate file yields at ``fps`` (one per slot up to the
    last frame's timestamp, as :meth:`VideoReader._iter_av` places them), from the packets'
    timestamps alone (nothing decoded); 0 when unknown."""
    try:
        import av

        with av.open(str(path)) as c:
            s = c.streams.video[0]
            pts = [
                float(p.pts * p.time_base)
                for p in c.demux(s)
                if p.pts is not None and p.time_base is not None
            ]
    except Exception:  # noqa: BLE001 - the container's estimate stays
        return 0
    if not pts:
        return 0
    return int(math.floor((max(pts) - min(pts)) * fps + 0.5)) + 1


def open_camera(index: int) -> FrameReader:
    """A :class:`FrameReader` over camera ``index`` (NurbsfaceError when it cannot be opened)."""
    cv2 = _cv2()
    cap = cv2.VideoCapture(int(index))
    if not cap.isOpened():
        cap.release()
        raise NurbsfaceError(f"camera {index}: cannot open it")
    return FrameReader(None, cap)


def _looks_like_text(head: bytes) -> bool:
    """True when the first bytes are plain printable text (no video container starts so)."""
    if not head:
        return False
    if b"\x00" in head:
        return False
    printable = sum(32 <= b < 127 or b in (9, 10, 13) for b in head)
    return printable == len(head)


# Audio codecs an MP4 container holds as they are (others are re-encoded to AAC).
_MP4_AUDIO = {"aac", "mp3", "alac", "opus", "ac3", "eac3", "flac"}


class VideoWriter:
    """Write BGR ``uint8`` frames to an H.264 MP4 with PyAV, atomically.

    ``VideoWriter(path, fps, size, audio_from=None, crf=20)`` where ``size = (width, height)``
    in pixels. Odd sizes are padded to even ones (yuv420p needs them). Frames of another size
    are resized. ``audio_from`` copies the first audio stream of that file (if any) into the
    output. Use as a context manager: on an exception nothing is written and an existing
    ``path`` is left untouched; on success the file appears at once (temp file + rename).
    """

    def __init__(
        self, path, fps: float, size, audio_from=None, *, crf: int = 20, force: bool = True
    ):
        import av

        self.path = Path(path)
        w, h = int(size[0]), int(size[1])
        if w <= 0 or h <= 0:
            raise NurbsfaceError(f"{self.path}: invalid video size {w}x{h}")
        if not (math.isfinite(fps) and fps > 0):
            raise NurbsfaceError(f"{self.path}: invalid frame rate {fps}")
        self.size = (w, h)
        self.enc_size = (w + (w & 1), h + (h & 1))
        self.fps = float(fps)
        self.frames_written = 0
        self._atomic = atomic_path(self.path, force=force, suffix=".mp4")
        tmp = self._atomic.__enter__()
        self._closed = False
        try:
            self._out = av.open(str(tmp), mode="w", format="mp4")
            rate = Fraction(self.fps).limit_denominator(1001)
            self._vs = self._out.add_stream("libx264", rate=rate)
            self._vs.width, self._vs.height = self.enc_size
            self._vs.pix_fmt = "yuv420p"
            self._vs.options = {"crf": str(int(crf)), "preset": "veryfast"}
            self._audio_in: tuple[InputContainer, AudioStream] | None = None
            self._as: AudioStream | None = None
            if audio_from is not None:
                self._open_audio(audio_from)
        except BaseException as exc:
            self._abort(exc)
            raise

    def _open_audio(self, src) -> None:
        import av

        src = Path(src)
        self._audio_src = src
        if not src.exists():
            raise FileFormatError(src, "no such file (audio source)")
        try:
            inp = av.open(str(src))
        except (av.error.FFmpegError, OSError) as exc:
            raise FileFormatError(src, f"cannot be opened for its audio ({exc})") from None
        streams = list(inp.streams.audio)
        if not streams:
            inp.close()
            return
        a = streams[0]
        self._audio_in = (inp, a)
        if a.codec_context.name in _MP4_AUDIO:
            self._as = self._out.add_stream_from_template(a)
            self._audio_copy = True
        else:
            self._as = self._out.add_stream("aac", rate=a.codec_context.sample_rate or 48000)
            self._audio_copy = False

    def write(self, frame_bgr: np.ndarray) -> None:
        """Append one BGR ``uint8`` frame ``(h, w, 3)``."""
        import av

        cv2 = _cv2()
        f = np.asarray(frame_bgr)
        if f.ndim == 2:
            f = np.repeat(f[:, :, None], 3, axis=2)
        if f.dtype != np.uint8:
            f = np.clip(f, 0, 255).astype(np.uint8)
        if (f.shape[1], f.shape[0]) != self.size:
            f = cv2.resize(f, self.size, interpolation=cv2.INTER_AREA)
        if self.enc_size != self.size:
            f = cv2.copyMakeBorder(
                f,
                0,
                self.enc_size[1] - self.size[1],
                0,
                self.enc_size[0] - self.size[0],
                cv2.BORDER_REPLICATE,
            )
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="bgr24")
        for pkt in self._vs.encode(vf):
            self._out.mux(pkt)
        self.frames_written += 1

    def _mux_audio(self) -> None:
        if self._audio_in is None:
            return
        import av

        inp, a = self._audio_in
        out = self._as
        assert out is not None  # made with _audio_in
        limit = self.frames_written / self.fps  # seconds of video written
        if self._audio_copy:
            for pkt in inp.demux(a):
                if pkt.dts is None:
                    continue
                if (
                    pkt.pts is not None
                    and pkt.time_base is not None
                    and float(pkt.pts * pkt.time_base) > limit
                ):
                    break
                pkt.stream = out
                self._out.mux(pkt)
        else:
            for frame in inp.decode(a):
                if frame.time is not None and frame.time > limit:
                    break
                frame.pts = None
                for pkt in out.encode(frame):
                    self._out.mux(pkt)
            for pkt in out.encode(None):
                self._out.mux(pkt)
        del av

    def close(self) -> None:
        """Flush the encoder, finish the file and move it into place."""
        if self._closed:
            return
        try:
            if self.frames_written == 0:
                raise NurbsfaceError(f"{self.path}: no frames to write")
            for pkt in self._vs.encode(None):
                self._out.mux(pkt)
            try:
                self._mux_audio()
            except av_errors() as exc:
                src = getattr(self, "_audio_src", None)
                raise FileFormatError(
                    src,
                    f"its audio cannot be copied (damaged audio stream: "
                    f"{getattr(exc, 'strerror', None) or exc})",
                ) from None
            self._out.close()
            self._close_audio_in()
        except BaseException as exc:
            self._abort(exc)
            raise
        self._closed = True
        self._atomic.__exit__(None, None, None)

    def _close_audio_in(self) -> None:
        audio_in = getattr(self, "_audio_in", None)
        if audio_in is not None:
            audio_in[0].close()
            self._audio_in = None

    def _abort(self, exc: BaseException) -> None:
        """Drop the temp file; leave any existing output untouched."""
        if self._closed:
            return
        self._closed = True
        out = getattr(self, "_out", None)
        if out is not None:
            try:
                out.close()
            except Exception:  # noqa: BLE001 - the file is being thrown away
                pass
        self._close_audio_in()
        try:
            self._atomic.__exit__(type(exc), exc, exc.__traceback__)
        except BaseException:  # atomic_path re-raises the exception it was given
            pass

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        if et is None:
            self.close()
        else:
            self._abort(ev if ev is not None else et())
        return False


def av_errors() -> tuple[type[BaseException], ...]:
    """The exception types PyAV raises for damaged media."""
    try:
        import av

        return (av.error.FFmpegError, ValueError)
    except ImportError:  # pragma: no cover
        return (ValueError,)


def is_video_path(path) -> bool:
    """True when ``path`` has a common video suffix."""
    return os.path.splitext(str(path))[1].lower() in VIDEO_SUFFIXES
