"""Speed of the lip analysis on one core, every shared clip (issue 10).

Run: OMP_NUM_THREADS=1 python benchmarks/lips_speed.py [VIDEO ...]
For each clip: decodes the frames once (timed: the decode baseline), brings them to 360 px
height (640x360 for the 16:9 clips; the others keep their aspect), then analyses the same
in-memory frames with a fresh LipAnalyzer (best of 5: on a shared machine the minimum is the
steadiest figure). Prints decode fps, analysis fps, the ratio analysis/decode, milliseconds per
stage, how many analyses and detector runs the clip took (a frame where tracking fails costs
a whole-frame detection and two more analyses), and the slowest clip (the figure of the issue).
Times are CPU times of this single-threaded process (CLOCK); the per-stage figures are wall
times (the analyser's own timings), so on a loaded machine they add up to more.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

#: CPU time of this process: the benchmark runs single-threaded (OMP_NUM_THREADS=1,
#: cv2.setNumThreads(1)), so this is one core's time, and unlike wall time it does not count the
#: time other processes on a shared machine take the core away.
CLOCK = time.process_time

ROOT = Path(__file__).resolve().parents[1]
DATA = (ROOT / ".." / "shared" / "data" / "video").resolve()
CLIPS = [
    "single_face.mp4",
    "face_noface.mov",
    "no_face.mp4",
    "variants/single_face_tilt18.mp4",
    "variants/single_face_closeup.mp4",
    "variants/single_face_dimwarm.mp4",
    "speakers/GRID_swiz3n.mp4",
    "speakers/VideoReTalking_face5.mp4",
]


def bench(path: Path, reps: int = 5):
    import cv2

    from nurbsface.core.lips.track import LipAnalyzer
    from nurbsface.core.video import open_video

    t0 = CLOCK()
    frames = [f for f in open_video(path)]
    t_dec = CLOCK() - t0
    n = len(frames)
    h, w = frames[0].shape[:2]
    if h != 360:
        size = (int(round(w * 360 / h)), 360)
        frames = [cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in frames]
    best = None
    for _ in range(reps):
        an = LipAnalyzer()
        t0 = CLOCK()
        found = 0
        for i, f in enumerate(frames):
            found += an.process(f, i / 30.0).found
        dt = CLOCK() - t0
        if best is None or dt < best[0]:
            best = (dt, dict(an.timings), found, dict(an.counts))
    dt, timings, found, counts = best
    size = frames[0].shape[1], frames[0].shape[0]
    return dict(
        name=path.name,
        n=n,
        size=size,
        found=found,
        dec_fps=n / t_dec,
        fps=n / dt,
        ratio=dt / t_dec,
        stages=", ".join(
            f"{k} {1000 * v / n:.2f}" for k, v in sorted(timings.items(), key=lambda kv: -kv[1])
        ),
        runs=f"{counts.get('warp', 0)} analyses, {counts.get('detect', 0)} whole-frame "
        f"detections, {counts.get('verify', 0)} face searches near the track",
    )


def main(argv=None) -> int:
    import cv2

    cv2.setNumThreads(1)
    argv = sys.argv[1:] if argv is None else argv
    paths = [Path(a) for a in argv] or [DATA / c for c in CLIPS]
    rows = []
    for p in paths:
        r = bench(p)
        rows.append(r)
        print(
            f"{r['name']:28s} {r['n']:4d} frames {r['size'][0]}x{r['size'][1]} found "
            f"{r['found']:4d} | decode {r['dec_fps']:7.1f} fps | analysis {r['fps']:7.1f} fps"
            f" | analysis/decode time {r['ratio']:.2f}\n    per stage (ms/frame): "
            f"{r['stages']}\n    {r['runs']} in {r['n']} frames"
        )
    slow = min(rows, key=lambda r: r["fps"])
    print(f"slowest: {slow['name']} {slow['fps']:.1f} fps of analysis")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
