"""Speed of the lip analysis on one core at 640x360 (issue 4).

Run: OMP_NUM_THREADS=1 python benchmarks/lips_speed.py [VIDEO]
Decodes the frames once (baseline, timed), then analyses the same in-memory frames with a
fresh LipAnalyzer; prints decode fps, analysis fps, the ratio, and milliseconds per stage.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = (ROOT / ".." / "shared" / "data" / "video" / "single_face.mp4").resolve()


def main(argv=None) -> int:
    import cv2

    cv2.setNumThreads(1)
    from nurbsface.core.lips.track import LipAnalyzer
    from nurbsface.core.video import open_video

    argv = sys.argv[1:] if argv is None else argv
    path = Path(argv[0]) if argv else DEFAULT
    reps = 3
    t0 = time.perf_counter()
    frames = [f.copy() for f in open_video(path)]
    t_dec = time.perf_counter() - t0
    n = len(frames)
    h, w = frames[0].shape[:2]
    if (w, h) != (640, 360):
        frames = [cv2.resize(f, (640, 360), interpolation=cv2.INTER_AREA) for f in frames]
    best = None
    for _ in range(reps):
        an = LipAnalyzer()
        t0 = time.perf_counter()
        found = 0
        for i, f in enumerate(frames):
            found += an.process(f, i / 30.0).found
        dt = time.perf_counter() - t0
        if best is None or dt < best[0]:
            best = (dt, dict(an.timings), found)
    dt, timings, found = best
    print(f"video {path.name}: {n} frames at 640x360, lips found in {found}")
    print(f"decode (baseline): {n / t_dec:8.1f} fps  {1000 * t_dec / n:6.2f} ms/frame")
    print(f"lip analysis     : {n / dt:8.1f} fps  {1000 * dt / n:6.2f} ms/frame")
    print(f"ratio analysis/decode time: {dt / t_dec:.2f}  (decode + analysis: "
          f"{n / (dt + t_dec):.1f} fps)")
    print("per stage (ms/frame): " + ", ".join(
        f"{k} {1000 * v / n:.3f}" for k, v in sorted(timings.items(), key=lambda kv: -kv[1])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
