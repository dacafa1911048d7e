"""End-to-end lip-sync fidelity: the posed head's mouth against the clip's MediaPipe reference.

Run: OMP_NUM_THREADS=1 python benchmarks/lipsync_fidelity.py [--tracks DIR] [CLIP ...]

``--tracks DIR``: reuse ``DIR/<clip stem>.track.json`` (written there on the first run), so
re-measuring after a change of the mapping does not re-analyse the videos.

For each shared clip with a face: analyse the lips, drive the built-in head with the default
gains (the same ``drive`` the lip-sync render uses), deform the head at every frame, project its
lip landmarks through the lip-sync panel's camera and compare with the reference
(``*.mediapipe.json``), not with the project's own track:

- width: correlation of the head's corner-to-corner distance with the reference ``half_width``;
- corner lift: (mean height of the two mouth corners - height of the inner midline point of the
  upper lip) / mouth width; on the reference the corners are ``outer[0]``/``outer[10]`` and the
  inner midline point ``inner[5]``. Heights are taken along the corner line's normal (up), so a
  rolled head (tilt18) measures the same as an upright one. Correlation, and the median absolute
  error after removing each series' median (mouth widths);
- opening: correlation of the head's lip opening with ``inner_gap``.

Goals (issue 11): width corr >= 0.85, lift corr >= 0.85 with median error <= 0.015, opening
corr >= 0.9 on every clip. Correlations are scale-free, so the head's pixels and the video's
need no common unit. Frames count where both the track and the reference have lips.

The default gains carry the head's response table (``lipsync.LipTable``), so the head is
driven by the joint solve (``lipsync.solve_joint``). ``--linear``: the same gains without the
table, i.e. the linear mapping ``clip(S f, 0, 1)`` (the default before the joint solve).

Baseline in the same run: the linear mapping without the corner-lift and rounding rows
(``lipsync.SHAPE_FEATURES``), i.e. the mapping before issue 11 item 2; the ratios printed are
after / baseline of the lift error.

Where the correlation is lost, two more lines per clip split the chain in two:

- ``track``: the tracker's own measurement (``2 w``, ``LipFrame.lift``, ``gap``) against the
  reference, the same four figures: what the head can at best follow;
- ``head/trk``: the head (default gains) against the track it was driven from (width,
  lift and opening of the head's landmarks against the track's own values): what the
  mapping (features, gains, muscles) loses.

And ``own``: the fidelity of the head against the project's own track (``measure_result``,
the medians of ``fidelity_errors``: w relative, h1, h2, gap in mouth widths; the figures of
tests/core/test_lipsync_pipeline.py), which must not get worse.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = (ROOT / ".." / "shared" / "data" / "video").resolve()

CLIPS = [
    "single_face.mp4",
    "face_noface.mov",
    "variants/single_face_tilt18.mp4",
    "variants/single_face_closeup.mp4",
    "variants/single_face_dimwarm.mp4",
    "speakers/GRID_swiz3n.mp4",
    "speakers/VideoReTalking_face5.mp4",
]


def _lift_2d(corner_a, corner_b, inner_mid):
    """Corner lift in mouth widths from image points (y down): (..., 2) arrays -> (lift, width)."""
    from nurbsface.core.lips.shape import lift_from_points

    return lift_from_points(corner_a, corner_b, inner_mid)


def reference_series(ref_frames):
    """Per-frame reference (width, lift, opening) with NaN where MediaPipe found no face."""
    n = len(ref_frames)
    width, lift, gap = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    for i, r in enumerate(ref_frames):
        if not r.get("face"):
            continue
        outer, inner = np.asarray(r["outer"], float), np.asarray(r["inner"], float)
        lift[i], _ = _lift_2d(outer[0], outer[10], inner[5])
        width[i] = 2 * float(r["half_width"])
        gap[i] = float(r["inner_gap"])
    return width, lift, gap


def head_series(pts2d):
    """(T, 6, 2) projected lip landmarks (core.lipsync.LIP_LANDMARKS order) -> width, lift, gap."""
    from nurbsface.core import lipsync as L

    m = L.measure_2d(*(pts2d[:, k, :] for k in range(6)))
    lift, width = _lift_2d(pts2d[:, 0], pts2d[:, 1], pts2d[:, 3])
    return width, lift, m["gap"]


def _corr(a, b):
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.std(a[ok]) == 0 or np.std(b[ok]) == 0:
        return float("nan")
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def compare(a, b, use) -> dict:
    """The four figures of series ``a`` = (width, lift, opening) against ``b``, over ``use``."""
    aw, al, ag = (np.where(use, x, np.nan) for x in a)
    bw, bl, bg = (np.where(use, x, np.nan) for x in b)
    ok = use & np.isfinite(al) & np.isfinite(bl)
    dl = (al - np.nanmedian(al[ok])) - (bl - np.nanmedian(bl[ok])) if ok.any() else al
    return {
        "frames": int(use.sum()),
        "width_corr": _corr(aw, bw),
        "lift_corr": _corr(al, bl),
        "lift_err": float(np.median(np.abs(dl[ok]))) if ok.any() else float("nan"),
        "open_corr": _corr(ag, bg),
    }


def track_series(track, n: int):
    """The track's own (width = 2 w, lift, opening) per frame, NaN where no lips."""
    from nurbsface.core import lipsync as L

    a, _ = L.track_arrays(track)
    return 2 * a["w"][:n], a["lift"][:n], a["gap"][:n]


def head_points(result, mesh, muscle_set, n: int):
    """(n, 6, 2) lip landmarks of the head posed at each frame, through the lip-sync camera."""
    from nurbsface.core import lipsync as L

    camera = L.default_camera(mesh)
    idx = L.lip_landmarks(mesh)
    pts = np.repeat(mesh.vertices[idx][None], n, axis=0)
    for i in range(n):
        if result.found[i]:
            pts[i] = muscle_set.deform(result.activation_at(i))[idx]
    return L.project(pts.reshape(-1, 3), camera, (480, 480)).reshape(n, 6, 2)


def fidelity(track, ref_frames, mesh, muscle_set, gains=None, split: bool = False) -> dict:
    """The issue-11 figures of one clip (see the module docstring). ``split``: also the
    tracker against the reference (``"track"``) and the head against the track
    (``"head_vs_track"``), each a dict of the same four figures."""
    from nurbsface.core import lipsync as L

    result = L.drive(track, gains if gains is not None else L.default_gains())
    n = min(len(track.frames), len(ref_frames))
    head = head_series(head_points(result, mesh, muscle_set, n))
    ref = reference_series(ref_frames[:n])
    use = result.found[:n] & np.isfinite(ref[0])
    out = compare(head, ref, use)
    if split:
        trk = track_series(track, n)
        out["track"] = compare(trk, ref, use)
        out["head_vs_track"] = compare(head, trk, use)
    return out


def own_fidelity(track, mesh, muscle_set, gains) -> dict:
    """Median fidelity errors of the head against the project's own track (w relative, h1,
    h2, gap in mouth widths), as ``nurbsface lipsync --report`` gives them."""
    from nurbsface.core import lipsync as L

    r = L.drive(track, gains)
    L.measure_result(r, mesh, muscle_set.deform, L.default_camera(mesh), (640, 640))
    return L.summarise(r.errors)


def video_lift(track, ref_frames) -> dict:
    """The tracker's own per-frame corner lift against the reference (correlation, median error
    after median removal): what the head can at best follow."""
    _, rl, _ = reference_series(ref_frames)
    n = min(len(track.frames), len(rl))
    vl = np.array(
        [f.lift if f.found and f.lift is not None else np.nan for f in track.frames[:n]], float
    )
    use = np.isfinite(vl) & np.isfinite(rl[:n])
    d = (vl - np.nanmedian(vl[use])) - (rl[:n] - np.nanmedian(rl[:n][use])) if use.any() else vl
    return {
        "lift_corr": _corr(np.where(use, vl, np.nan), rl[:n]),
        "lift_err": float(np.median(np.abs(d[use]))) if use.any() else float("nan"),
    }


def without_shape_rows(gains):
    """The gains without the corner-lift / rounding features (the pre-issue-11 mapping)."""
    from nurbsface.core import lipsync as L

    rows = {
        m: {f: g for f, g in r.items() if f not in L.SHAPE_FEATURES} for m, r in gains.rows.items()
    }
    return L.Gains(
        {m: r for m, r in rows.items() if r}, gains.neutral_frame, gains.relaxed_fraction
    )


def _load_or_analyse(vid: Path, cache: Path | None):
    from nurbsface.core.lips.track import LipTrack, analyze_video

    if cache is None:
        return analyze_video(vid)
    p = cache / (vid.stem + ".track.json")
    if p.exists():
        return LipTrack.load(p)
    track = analyze_video(vid)
    cache.mkdir(parents=True, exist_ok=True)
    track.save(p)
    return track


def main(argv=None) -> int:
    import argparse

    import cv2

    cv2.setNumThreads(1)
    from nurbsface.core import lipsync as L
    from nurbsface.core.lips.evaluate import load_reference
    from nurbsface.core.lipsync_video import default_rig

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("clips", nargs="*")
    ap.add_argument("--tracks", type=Path, help="cache folder of lip tracks")
    ap.add_argument(
        "--linear",
        action="store_true",
        help="drive with the linear mapping of the default gains (their rows without the "
        "response table, i.e. without the joint solve)",
    )
    args = ap.parse_args(argv)
    clips = args.clips or CLIPS
    if not DATA.exists():
        print(f"shared data missing: {DATA}", file=sys.stderr)
        return 2
    mesh, muscle_set = default_rig()
    gains = L.default_gains()
    base = without_shape_rows(gains)
    if args.linear:
        gains = L.Gains(gains.rows, gains.neutral_frame, gains.relaxed_fraction, gains.lift_per_gap)
    print(
        f"{'clip':28s} {'':8s} {'frames':>6s} {'width r':>8s} {'lift r':>7s} {'lift err':>9s} "
        f"{'open r':>7s}   (goals: >=0.85, >=0.85, <=0.015, >=0.9)"
    )
    for clip in clips:
        vid = DATA / clip
        ref = load_reference(vid.with_name(vid.stem + ".mediapipe.json"))
        t0 = time.perf_counter()
        track = _load_or_analyse(vid, args.tracks)
        f0 = fidelity(track, ref, mesh, muscle_set, base)
        f = fidelity(track, ref, mesh, muscle_set, gains, split=True)
        own = own_fidelity(track, mesh, muscle_set, gains)
        name = Path(clip).stem
        rows = (("baseline", f0), ("default", f), ("track", f["track"]))
        for label, x in rows + (("head/trk", f["head_vs_track"]),):
            print(
                f"{name:28s} {label:8s} {x['frames']:6d} {x['width_corr']:8.3f} {x['lift_corr']:7.3f} "
                f"{x['lift_err']:9.4f} {x['open_corr']:7.3f}"
            )
        print(
            f"{name:28s} {'own':8s} "
            + ", ".join(f"{k} {v:.2%}" for k, v in own.items())
            + f"   lift err after/baseline {f['lift_err'] / f0['lift_err']:.2f}"
            f"  ({time.perf_counter() - t0:.1f} s)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
