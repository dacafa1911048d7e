"""Side-by-side lip-sync render speed against the lip analysis alone, measured in the same run.

    python benchmarks/lipsync.py [VIDEO]

Prints the lip analysis time (the baseline: what any lip-sync needs), the side-by-side render
time (deform + 3D render + overlay + H.264 encode, the lip track given), frames per second of
each, their ratio, and the time per stage. Target: the render runs at >= 10 frames/s on the CPU
(software OpenGL, no GPU).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    from nurbsface.core.lips.track import analyze_video
    from nurbsface.core.lipsync_video import default_rig, render_lipsync

    video = (
        Path(sys.argv[1])
        if len(sys.argv) > 1
        else ROOT / ".." / "shared" / "data" / "video" / "single_face.mp4"
    )
    mesh, muscles = default_rig()
    t0 = time.perf_counter()
    track = analyze_video(video)
    t_lips = time.perf_counter() - t0
    n = len(track.frames)
    with tempfile.TemporaryDirectory() as d:
        render_lipsync(video, Path(d) / "warm.mp4", track=track, mesh=mesh, muscle_set=muscles)
        t0 = time.perf_counter()
        run = render_lipsync(video, Path(d) / "out.mp4", track=track, mesh=mesh, muscle_set=muscles)
        t_render = time.perf_counter() - t0
    s = run.seconds
    print(f"{video.name}: {n} frames, {run.fps:g} fps, head panel {int(track.frame_size[1])} px")
    print(f"  lip analysis (baseline)    {t_lips:7.2f} s  {n / t_lips:7.1f} frames/s")
    print(
        f"  side-by-side render        {t_render:7.2f} s  {n / t_render:7.1f} frames/s   "
        f"ratio render/analysis time = {t_render / t_lips:5.2f}"
    )
    loop = s["render_loop"]
    other = loop - s["deform"] - s["render_3d"]
    print(
        f"  per frame: deform {s['deform'] / n * 1e3:.1f} ms, 3D render {s['render_3d'] / n * 1e3:.1f} ms, "
        f"decode + overlay + encode {other / n * 1e3:.1f} ms"
    )


if __name__ == "__main__":
    main()
