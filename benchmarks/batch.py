"""Throughput of ``nurbsface batch`` on Dask: 1 worker against 2, and Dask's cost per video.

Run: OMP_NUM_THREADS=1 python benchmarks/batch.py [--n 40] [--frames 48] [--jobs lips] [--repeat R]
     [--keep DIR]

The corpus (``--n`` videos, default 40) is made in a temp folder from the shared clips
(single_face, its tilt18 / closeup / dimwarm variants, the two speakers, face_noface): video
``i`` takes clip ``i mod 7``, cuts ``--frames`` frames from a start that moves with ``i``
(wrapping round a short clip), mirrors it left-right when ``(i // 7)`` is odd, scales it by
0.75, 1 or 1.25 (``i // 14 mod 3``, even sizes), and re-encodes it as H.264 with PyAV at CRF
18, 23 or 28 (``i mod 3``), in sub-folders of 10 videos.

Then, in the same run:
  * direct: :func:`nurbsface.core.batch.process_video` called in this process for each video,
    one after the other (the same work and files as a batch task, no Dask: the baseline);
  * batch with a LocalCluster of 1 worker, then of 2 (one thread each; the cluster's start is
    timed apart and not counted);
and prints videos/s of each, the speedup of 2 workers over 1 (the goal on a 2-core machine is
>= 1.7x), the cost of Dask per video ((1-worker time - direct time) / n) and the part of it
that is Dask's own (1-worker wall time - the time spent inside its tasks); on a busy machine
the first also holds the noise of the tasks' own run times.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
SHARED = (ROOT / ".." / "shared" / "data" / "video").resolve()
CLIPS = [
    "single_face.mp4",
    "variants/single_face_tilt18.mp4",
    "variants/single_face_closeup.mp4",
    "variants/single_face_dimwarm.mp4",
    "speakers/GRID_swiz3n.mp4",
    "speakers/VideoReTalking_face5.mp4",
    "face_noface.mov",
]


def _decode(path: Path):
    import av

    with av.open(str(path)) as inp:
        vs = inp.streams.video[0]
        rate = Fraction(vs.average_rate or 25).limit_denominator(1001)
        return [f.to_ndarray(format="bgr24") for f in inp.decode(vs)], rate


def make_corpus(folder: Path, n: int, frames: int) -> list[Path]:
    """``n`` videos under ``folder`` as the module docstring says."""
    import av
    import cv2
    import numpy as np

    sources = [_decode(SHARED / c) for c in CLIPS]
    out = []
    for i in range(n):
        imgs, rate = sources[i % len(CLIPS)]
        start = (i * 7) % max(len(imgs) - 1, 1)
        picked = [imgs[(start + k) % len(imgs)] for k in range(frames)]
        flip = (i // len(CLIPS)) % 2 == 1
        scale = (1.0, 0.75, 1.25)[(i // (2 * len(CLIPS))) % 3]
        crf = (18, 23, 28)[i % 3]
        h, w = picked[0].shape[:2]
        W, H = int(round(w * scale / 2)) * 2, int(round(h * scale / 2)) * 2
        dst = folder / f"part{i // 10:02d}" / f"v{i:03d}_{Path(CLIPS[i % len(CLIPS)]).stem}.mp4"
        dst.parent.mkdir(parents=True, exist_ok=True)
        with av.open(str(dst), "w") as oc:
            st = oc.add_stream("libx264", rate=rate)
            st.width, st.height, st.pix_fmt = W, H, "yuv420p"
            st.options = {"crf": str(crf)}
            for k, img in enumerate(picked):
                if flip:
                    img = img[:, ::-1]
                if (W, H) != (w, h):
                    img = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
                vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="bgr24")
                vf.pts, vf.time_base = k, 1 / rate
                for p in st.encode(vf):
                    oc.mux(p)
            for p in st.encode():
                oc.mux(p)
        out.append(dst)
    return out


def run_cluster(items, out_dir: Path, n_workers: int, options) -> tuple[float, float, list]:
    from dask.distributed import Client

    from nurbsface.core import batch as B

    t = time.perf_counter()
    cluster = B.local_cluster(n_workers, dashboard=False)
    client = Client(cluster)
    client.register_plugin(B.single_thread_plugin())
    t_start = time.perf_counter() - t
    try:
        res = B.run_batch(items, out_dir, client, options=options)
    finally:
        client.close()
        cluster.close()
    return t_start, res.seconds, res.rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40, help="videos in the corpus")
    ap.add_argument("--frames", type=int, default=48, help="frames per video")
    ap.add_argument("--jobs", default="lips", help="jobs per video (as nurbsface batch --jobs)")
    ap.add_argument("--keep", type=Path, help="make the corpus and outputs here and keep them")
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="run each of the three that many times and keep the best (a busy machine)",
    )
    args = ap.parse_args(argv)

    import cv2

    cv2.setNumThreads(1)
    from nurbsface.core import batch as B

    options = B.BatchOptions(jobs=tuple(args.jobs.split(",")))
    work = args.keep or Path(tempfile.mkdtemp(prefix="nurbsface-batch-bench-"))
    try:
        t = time.perf_counter()
        make_corpus(work / "corpus", args.n, args.frames)
        print(
            f"corpus: {args.n} videos of {args.frames} frames in {work / 'corpus'} "
            f"({time.perf_counter() - t:.1f} s to make)"
        )
        items = B.find_videos([work / "corpus"])
        opts = options.to_dict()

        B._warm_worker()  # imports outside the timing, as the workers' plugin does
        best: dict = {}
        for rep in range(max(1, args.repeat)):
            t = time.perf_counter()
            direct = [
                B.process_video(str(it.path), str(work / f"direct{rep}"), it.rel, opts)
                for it in items
            ]
            runs = {
                "direct": (0.0, time.perf_counter() - t, direct),
                "w1": run_cluster(items, work / f"w1-{rep}", 1, options),
                "w2": run_cluster(items, work / f"w2-{rep}", 2, options),
            }
            for k, v in runs.items():
                if k not in best or v[1] < best[k][1]:
                    best[k] = v
        _, t_direct, direct = best["direct"]
        s1, t1, rows1 = best["w1"]
        s2, t2, rows2 = best["w2"]

        n = len(items)
        ok = sum(r["status"] == "done" for r in direct)
        frames = sum((r.get("figures") or {}).get("frames", 0) for r in direct)
        for rows in (rows1, rows2):
            assert sorted((r["rel"], r["status"]) for r in rows) == sorted(
                (r["rel"], r["status"]) for r in direct
            ), "runs disagree"
        print(
            f"{ok} of {n} videos done, {n - ok} failed (no lips / unreadable), {frames} frames "
            f"analysed; jobs {','.join(options.jobs)}; {os.cpu_count()} cores"
        )
        print(f"{'run':24s} {'seconds':>8s} {'videos/s':>9s} {'vs direct':>10s}")
        print(f"{'direct (no Dask)':24s} {t_direct:8.2f} {n / t_direct:9.2f} {1.0:9.2f}x")
        print(
            f"{'dask, 1 worker':24s} {t1:8.2f} {n / t1:9.2f} {t_direct / t1:9.2f}x"
            f"   (cluster start {s1:.1f} s, not counted)"
        )
        print(
            f"{'dask, 2 workers':24s} {t2:8.2f} {n / t2:9.2f} {t_direct / t2:9.2f}x"
            f"   (cluster start {s2:.1f} s, not counted)"
        )
        print(f"speedup 2 workers / 1 worker: {t1 / t2:.2f}x (goal >= 1.7x on 2 quiet cores)")
        inside = {
            name: sum((r.get("timings") or {}).get("total", 0.0) for r in rows)
            for name, rows in (("direct", direct), ("1 worker", rows1))
        }
        print(
            f"time inside the task, summed: direct {inside['direct']:.2f} s, "
            f"1 worker {inside['1 worker']:.2f} s (the rest of the 1-worker time is Dask's)"
        )
        print(
            f"Dask's own cost per video (1-worker wall time - time inside its tasks): "
            f"{(t1 - inside['1 worker']) / n * 1000:.0f} ms"
        )
        print(
            f"Dask cost per video: {(t1 - t_direct) / n * 1000:+.0f} ms "
            f"({(t1 - t_direct) / t_direct:+.1%} of the direct time; "
            f"direct {t_direct / n * 1000:.0f} ms a video)"
        )
        try:
            load = os.getloadavg()
            print(f"load average during the run: {load[0]:.1f} (1 min), {load[1]:.1f} (5 min)")
        except OSError:
            pass
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
