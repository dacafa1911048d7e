"""Peak memory of `nurbsface lips` on a long video against a short one (issue 10 item 5).

Run: python benchmarks/lips_memory.py [--minutes 10] [--keep DIR]

Writes a ``--minutes`` long 640x360 30 fps video (single_face.mp4's frames played forwards and
backwards, so that the mouth keeps moving, encoded with OpenCV's mp4v) into a temporary folder,
then runs ``python -m nurbsface lips`` on it and, as the baseline of the same run, on the
2.4 s single_face.mp4 itself, each under ``/usr/bin/time -v``. Prints both peak resident
sizes and their ratio: analysis that keeps no frames beyond its current step has a peak that
does not grow with the video's length (goal: under 200 MB for 10 minutes).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLIP = (ROOT / ".." / "shared" / "data" / "video" / "single_face.mp4").resolve()


def write_long_video(path: Path, minutes: float) -> int:
    import cv2

    cap = cv2.VideoCapture(str(CLIP))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(cv2.resize(f, (640, 360), interpolation=cv2.INTER_AREA))
    cap.release()
    cycle = frames + frames[-2:0:-1]  # forwards, then backwards: no jump at the seam
    n = int(round(minutes * 60 * 30))
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (640, 360))
    for i in range(n):
        out.write(cycle[i % len(cycle)])
    out.release()
    return n


def peak_mb(video: Path, out: Path) -> tuple[float, float]:
    """(peak resident MB, wall seconds) of ``nurbsface lips video --out out``."""
    cmd = ["/usr/bin/time", "-v", sys.executable, "-m", "nurbsface", "lips", str(video)]
    cmd += ["--out", str(out), "--force", "--quiet"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"nurbsface lips failed on {video.name}:\n{r.stderr[-2000:]}")
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr)
    if m is None:
        raise SystemExit("no peak memory in /usr/bin/time's output")
    return int(m.group(1)) / 1024.0, dt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--keep", default="", help="write the long video and tracks here")
    args = ap.parse_args()
    if not Path("/usr/bin/time").exists():
        print("needs /usr/bin/time (Debian: apt-get install time)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(args.keep) if args.keep else Path(tmp)
        d.mkdir(parents=True, exist_ok=True)
        long = d / f"long_{args.minutes:g}min.mp4"
        n = write_long_video(long, args.minutes)
        base, tb = peak_mb(CLIP, d / "short.track.json")
        peak, tl = peak_mb(long, d / "long.track.json")
        size = (d / "long.track.json").stat().st_size / 2**20
        print(f"short clip ({CLIP.name}, 72 frames): peak {base:6.1f} MB  ({tb:.1f} s)")
        print(
            f"{args.minutes:g} min 640x360 ({n} frames):     peak {peak:6.1f} MB  ({tl:.1f} s), "
            f"{peak / base:.2f}x the short clip's; track file {size:.1f} MB"
        )
        print(f"goal: under 200 MB -> {'met' if peak < 200 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
