"""Mouth-corner accuracy of the lip tracker against the MediaPipe reference, per shared clip.

Run: OMP_NUM_THREADS=1 python benchmarks/lips_corners.py [--tracks DIR] [--stills DIR [--n N]]
     [--only NAME]

For every shared clip with a face, per frame where both have lips:

- the signed offsets of each tracked mouth corner (the fitted contour's ends) from the
  reference's (``outer[0]`` on the image's left, ``outer[10]``), in the reference mouth's own
  rotated frame (x along its corner line, toward the other corner = inward; y along its normal,
  + = down the face), as % of the reference mouth width: median and spread (the half
  inter-quartile range);
- the tracked corner lift (``LipFrame.lift``) against the reference lift (issue 11's
  definition) -- correlation and median error after removing each series' median -- and two
  swaps that say which part leaks: the lift from the *tracked* corners with the *reference*
  inner midline point, and from the reference corners with the tracked midline point;
- the tracked width against the reference's (median relative error, correlation).

``--stills DIR`` writes zoomed overlay stills of the ``N`` frames per clip with the largest lift
error: tracked contour green / magenta with its corners as green dots and its inner midline
point magenta, the reference contours blue / yellow with its corners and ``inner[5]`` as
blue / yellow dots. ``--tracks DIR`` reuses ``DIR/<stem>.track.json`` (written on first use).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

# the clips, the correlation and the track cache of the end-to-end benchmark, so that both
# report on the same clips in the same way (run as a script: this folder is on sys.path)
from lipsync_fidelity import CLIPS, DATA, _corr  # noqa: E402
from lipsync_fidelity import _load_or_analyse as load_or_analyse  # noqa: E402


def tracked_points(f):
    """(left corner, right corner, inner upper midline point) of a found frame's contours, image
    px (the points :func:`nurbsface.core.lips.shape.lift_from_contours` uses)."""
    o = np.asarray(f.outer, np.float64)
    i = np.asarray(f.inner, np.float64)
    n_o, n_i = len(o) // 2, len(i) // 2
    upper = i[:n_i]
    k = (n_i - 1) / 2.0
    k0 = int(np.floor(k))
    k1 = min(k0 + 1, n_i - 1)
    mid = upper[k0] + (k - k0) * (upper[k1] - upper[k0])
    a, b = o[0], o[n_o - 1]
    if a[0] > b[0]:
        a, b = b, a
    return a, b, mid


def corner_rows(track, refs):
    """Per frame with lips in both: dict of arrays (offsets in mouth widths, lifts, widths)."""
    from nurbsface.core.lips.shape import lift_from_points

    rows = []
    for r in refs:
        i = int(r["frame"])
        if i >= len(track.frames) or not r.get("face"):
            continue
        f = track.frames[i]
        if not f.found or f.outer is None or f.inner is None or f.lift is None:
            continue
        outer, inner = np.asarray(r["outer"], float), np.asarray(r["inner"], float)
        ra, rb, rm = outer[0], outer[10], inner[5]
        if ra[0] > rb[0]:
            ra, rb = rb, ra
        ta, tb, tm = tracked_points(f)
        mw = float(np.linalg.norm(rb - ra))
        ax = (rb - ra) / mw
        nrm = np.array([-ax[1], ax[0]])  # + = down the face (image y down, ax to the right)
        ref_lift, _ = lift_from_points(ra, rb, rm)
        rows.append(
            {
                "frame": i,
                # left corner: + x = inward (right); right corner: + x = inward (left)
                "lx": float((ta - ra) @ ax) / mw,
                "ly": float((ta - ra) @ nrm) / mw,
                "rx": float(-(tb - rb) @ ax) / mw,
                "ry": float((tb - rb) @ nrm) / mw,
                "lift": float(f.lift),
                "ref_lift": float(ref_lift),
                "lift_tc": float(lift_from_points(ta, tb, rm)[0]),  # tracked corners
                "lift_tm": float(lift_from_points(ra, rb, tm)[0]),  # tracked midline
                "w": 2.0 * float(f.w),
                "ref_w": 2.0 * float(r["half_width"]),
            }
        )
    return {k: np.array([row[k] for row in rows]) for k in rows[0]} if rows else {}


def _err(a, b):
    return float(np.median(np.abs((a - np.median(a)) - (b - np.median(b)))))


def summary(d) -> dict:
    out = {"frames": len(d["frame"])}
    for k in ("lx", "ly", "rx", "ry"):
        q25, q50, q75 = np.percentile(d[k], [25, 50, 75])
        out[k] = (100 * q50, 100 * 0.5 * (q75 - q25))
    out["lift_r"] = _corr(d["lift"], d["ref_lift"])
    out["lift_e"] = _err(d["lift"], d["ref_lift"])
    out["tc_r"] = _corr(d["lift_tc"], d["ref_lift"])
    out["tm_r"] = _corr(d["lift_tm"], d["ref_lift"])
    out["w_rel"] = float(np.median(np.abs(d["w"] - d["ref_w"]) / d["ref_w"]))
    out["w_r"] = _corr(d["w"], d["ref_w"])
    return out


def format_summary(name: str, s: dict) -> str:
    c = "  ".join(f"{k} {s[k][0]:+5.1f}±{s[k][1]:4.1f}" for k in ("lx", "ly", "rx", "ry"))
    return (
        f"{name:24s} n {s['frames']:3d} | {c} | lift r {s['lift_r']:.3f} e {s['lift_e']:.4f}"
        f" (trk corners r {s['tc_r']:.3f}, trk mid r {s['tm_r']:.3f}) | w {100 * s['w_rel']:.1f}%"
        f" r {s['w_r']:.3f}"
    )


def write_stills(vid: Path, track, refs, d, out: Path, n: int, zoom: float = 6.0) -> list[Path]:
    import cv2

    from nurbsface.core.video import open_video

    e = np.abs((d["lift"] - np.median(d["lift"])) - (d["ref_lift"] - np.median(d["ref_lift"])))
    pick = set(int(d["frame"][j]) for j in np.argsort(-e)[:n])
    paths = []
    out.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(open_video(vid)):
        if i not in pick:
            continue
        r, f = refs[i], track.frames[i]
        c, hw = np.asarray(r["center"], float), float(r["half_width"])
        H, W = img.shape[:2]
        x0, y0 = int(max(c[0] - 1.7 * hw, 0)), int(max(c[1] - 1.3 * hw, 0))
        x1, y1 = int(min(c[0] + 1.7 * hw, W)), int(min(c[1] + 1.3 * hw, H))
        z = zoom * 45.0 / max(hw, 1.0) * 0.5
        big = cv2.resize(img[y0:y1, x0:x1], None, fx=z, fy=z, interpolation=cv2.INTER_CUBIC)

        def q(p, o=(x0, y0), z=z):
            return np.round((np.asarray(p) - o + 0.5) * z * 4).astype(np.int32)

        outer, inner = np.asarray(r["outer"], float), np.asarray(r["inner"], float)
        cv2.polylines(big, [q(outer)], True, (255, 128, 0), 1, cv2.LINE_AA, 2)
        cv2.polylines(big, [q(inner)], True, (0, 255, 255), 1, cv2.LINE_AA, 2)
        cv2.polylines(big, [q(f.outer)], True, (0, 255, 0), 1, cv2.LINE_AA, 2)
        cv2.polylines(big, [q(f.inner)], True, (255, 0, 255), 1, cv2.LINE_AA, 2)
        ta, tb, tm = tracked_points(f)
        for p, col in (
            (outer[0], (255, 128, 0)),
            (outer[10], (255, 128, 0)),
            (inner[5], (0, 255, 255)),
        ):
            cv2.circle(big, tuple(q(p)), 4 * 4, col, 2, cv2.LINE_AA, 2)
        for p, col in ((ta, (0, 255, 0)), (tb, (0, 255, 0)), (tm, (255, 0, 255))):
            cv2.circle(big, tuple(q(p)), 3 * 4, col, -1, cv2.LINE_AA, 2)
        j = int(np.nonzero(d["frame"] == i)[0][0])
        txt = f"#{i} lift trk {d['lift'][j]:+.3f} ref {d['ref_lift'][j]:+.3f}"
        cv2.putText(big, txt, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(
            big, txt, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
        )
        p = out / f"{vid.stem}_{i:03d}.png"
        cv2.imwrite(str(p), big)
        paths.append(p)
    return paths


def main(argv=None) -> int:
    import cv2

    cv2.setNumThreads(1)
    from nurbsface.core.lips.evaluate import load_reference

    ap = argparse.ArgumentParser()
    ap.add_argument("--tracks", help="reuse / write DIR/<stem>.track.json")
    ap.add_argument("--stills", help="write overlay stills of the worst-lift frames here")
    ap.add_argument("--n", type=int, default=4, help="stills per clip")
    ap.add_argument("--only", help="only the clips whose name contains this")
    args = ap.parse_args(argv)
    if not DATA.exists():
        print(f"shared data missing: {DATA}", file=sys.stderr)
        return 2
    print(
        "corner offsets tracked - reference, % of mouth width, median ± half-IQR, in the "
        "reference mouth's frame (x + = inward, y + = down the face); l/r = image left/right"
    )
    for clip in CLIPS:
        if args.only and args.only not in clip:
            continue
        vid = DATA / clip
        refs = load_reference(vid.with_name(vid.stem + ".mediapipe.json"))
        track = load_or_analyse(vid, Path(args.tracks) if args.tracks else None)
        d = corner_rows(track, refs)
        if not d:
            print(f"{vid.name:24s} no frames")
            continue
        print(format_summary(vid.stem, summary(d)), flush=True)
        if args.stills:
            write_stills(vid, track, refs, d, Path(args.stills), args.n)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
