"""Accuracy of the lip tracker against the MediaPipe reference, per shared video (issue 4).

Run: OMP_NUM_THREADS=1 python benchmarks/lips_accuracy.py [--overlay-dir DIR [--zoom Z]] [--only NAME]
Prints found/rejected rates, w median relative error, h1/h2/gap median absolute errors as % of
the reference mouth width (2 x half_width), the correlation of the total opening, and how the
error grows as the confidence falls. ``--overlay-dir`` writes stills with the fitted contour
(outer green, inner magenta) and the reference's (outer blue, inner yellow); ``--zoom`` crops
them to the mouth and enlarges them (small mouths: GRID's is ~45 px wide).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = (ROOT / ".." / "shared" / "data" / "video").resolve()

VIDEOS = [  # (video, reference, first no-face frame or None)
    ("single_face.mp4", "single_face.mediapipe.json", None),
    ("face_noface.mov", "face_noface.mediapipe.json", 72),
    ("no_face.mp4", "no_face.mediapipe.json", None),
    ("variants/single_face_tilt18.mp4", "variants/single_face_tilt18.mediapipe.json", None),
    ("variants/single_face_closeup.mp4", "variants/single_face_closeup.mediapipe.json", None),
    ("variants/single_face_dimwarm.mp4", "variants/single_face_dimwarm.mediapipe.json", None),
    ("speakers/GRID_swiz3n.mp4", "speakers/GRID_swiz3n.mediapipe.json", None),
    ("speakers/VideoReTalking_face5.mp4", "speakers/VideoReTalking_face5.mediapipe.json", None),
]


def main(argv=None) -> int:
    import cv2

    cv2.setNumThreads(1)
    from nurbsface.core.lips.evaluate import compare_track, format_row, load_reference
    from nurbsface.core.lips.track import analyze_video
    from nurbsface.core.video import open_video

    ap = argparse.ArgumentParser()
    ap.add_argument("--overlay-dir", help="also write PNG stills with the fitted contour")
    ap.add_argument("--every", type=int, default=6, help="still every N frames")
    ap.add_argument("--zoom", type=float, default=0.0, help="crop stills to the mouth, scaled Z x")
    ap.add_argument("--only", help="only the clips whose name contains this")
    args = ap.parse_args(argv)
    if not DATA.exists():
        print(f"shared data missing: {DATA}", file=sys.stderr)
        return 2
    pooled = []  # (confidence, error) of every found frame with a reference face
    for vid, ref, nf in VIDEOS:
        if args.only and args.only not in vid:
            continue
        t0 = time.perf_counter()
        track = analyze_video(DATA / vid)
        dt = time.perf_counter() - t0
        refs = load_reference(DATA / ref)
        m = compare_track(track, refs, noface_from=nf)
        pooled += confidence_errors(track, refs, nf, Path(vid).stem)
        print(format_row(Path(vid).name, m) + f"  ({len(track.frames)} frames, {dt:.1f} s)")
        if "bias" in m:
            print(
                "    median signed error (% of mouth width): "
                + ", ".join(f"{k} {100 * v:+.1f}" for k, v in m["bias"].items())
            )
            b = boundary_offsets(track, refs, nf)
            if b:
                print(
                    "    boundaries at the centre line (tracked - reference, % of mouth width, "
                    "+ = lower in the picture): "
                    + ", ".join(f"{k} {100 * v:+.1f}" for k, v in b.items())
                )
        if args.overlay_dir:
            out = Path(args.overlay_dir)
            out.mkdir(parents=True, exist_ok=True)
            for i, img in enumerate(open_video(DATA / vid)):
                if i % args.every == 0 or (nf and nf - 2 <= i <= nf + 2):
                    r = refs[i] if i < len(refs) else {}
                    cv2.imwrite(
                        str(out / f"{Path(vid).stem}_{i:03d}.png"),
                        overlay_with_reference(img, track.frames[i], r, args.zoom),
                    )
    print_confidence_table(pooled)
    return 0


def boundary_offsets(track, refs, noface_from) -> dict:
    """Median signed offsets of the tracked boundaries from the reference's along the
    reference's corner-line normal at the mouth centre, as fractions of the reference mouth
    width (positive: the tracked one lies lower in the picture): the corner line, the outer
    top and bottom, the inner (opening) top and bottom. Says which curve is off where the
    h1/h2/gap errors only say that a height is."""
    import numpy as np

    by = {f.frame: f for f in track.frames}
    rows = []
    for r in refs:
        i = int(r["frame"])
        f = by.get(i)
        if not r.get("face") or f is None or not f.found or (noface_from and i >= noface_from):
            continue
        if not r.get("inner"):
            continue
        a = np.radians(r["angle_deg"])
        n, t = np.array([-np.sin(a), np.cos(a)]), np.array([np.cos(a), np.sin(a)])
        c = np.asarray(r["center"], dtype=np.float64)
        line = float((np.asarray(f.center) - c) @ n)
        inner = np.asarray(r["inner"], dtype=np.float64) - c
        near = np.argsort(np.abs(inner @ t))[:4]  # the inner points nearest the centre line
        r_it, r_ib = float((inner[near] @ n).min()), float((inner[near] @ n).max())
        gc = f.gap_center if f.gap_center is not None else 0.0
        rows.append(
            np.array(
                [
                    line,
                    line - f.h1_mid + r["h_upper"],
                    line + f.h2 - r["h_lower"],
                    line - gc - 0.5 * f.gap - r_it,
                    line - gc + 0.5 * f.gap - r_ib,
                ]
            )
            / (2 * r["half_width"])
        )
    if not rows:
        return {}
    med = np.median(np.array(rows), axis=0)
    keys = ("line", "outer top", "outer bottom", "inner top", "inner bottom")
    return {k: float(v) for k, v in zip(keys, med)}


def overlay_with_reference(img, frame, ref: dict, zoom: float = 0.0):
    """The still of :func:`~nurbsface.core.lips.track.draw_lip_overlay` with the reference's
    outer (blue) and inner (yellow) contours drawn too; ``zoom`` > 0 crops it to the mouth
    (2 half-widths each side, from the reference or else the track) and scales it by ``zoom``
    (cubic), drawing the contours at that scale."""
    import cv2
    import numpy as np

    from nurbsface.core.lips.track import draw_lip_overlay, lip_contour

    polys = []
    if ref.get("face") and ref.get("outer"):
        polys += [
            (np.asarray(ref["outer"]), (255, 128, 0)),
            (np.asarray(ref["inner"]), (0, 255, 255)),
        ]
    o, inner = lip_contour(frame)
    if len(o):
        polys += [(o, (0, 255, 0)), (inner, (255, 0, 255))]
    centre = ref.get("center") if ref.get("face") else frame.center
    hw = ref.get("half_width") if ref.get("face") else frame.w
    if zoom <= 0 or centre is None or not hw:
        out = draw_lip_overlay(img, frame)
        for pts, col in polys[:2] if ref.get("face") else []:
            cv2.polylines(out, [np.round(pts * 4).astype(np.int32)], True, col, 1, cv2.LINE_AA, 2)
        return out
    H, W = img.shape[:2]
    x0, y0 = int(max(centre[0] - 2 * hw, 0)), int(max(centre[1] - 1.6 * hw, 0))
    x1, y1 = int(min(centre[0] + 2 * hw, W)), int(min(centre[1] + 1.6 * hw, H))
    big = cv2.resize(img[y0:y1, x0:x1], None, fx=zoom, fy=zoom, interpolation=cv2.INTER_CUBIC)
    for pts, col in polys:
        q = np.round((pts - [x0, y0] + 0.5) * zoom * 4).astype(np.int32)
        cv2.polylines(big, [q], True, col, 1, cv2.LINE_AA, shift=2)
    d = frame.to_dict()
    txt = f"#{d['frame']} conf {d['confidence']:.2f}" if d["found"] else f"#{d['frame']} no lips"
    cv2.putText(big, txt, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(big, txt, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return big


#: Confidence bins of the confidence-versus-error table.
CONF_BINS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.01)
#: Number of equal-count confidence bins (quantiles) of the second table.
CONF_QUANTILES = 5
#: A frame "fails" when its error exceeds this (the tightest per-figure bar, 6 %).
FRAME_BAR = 0.06


def confidence_errors(track, refs, noface_from, clip=""):
    """``[(confidence, error, clip)]`` of the found frames that have a reference face; error =
    mean of |w - ref|/ref and |h1|, |h2|, |gap| errors as fractions of the reference mouth
    width."""
    out = []
    by = {f.frame: f for f in track.frames}
    for r in refs:
        i = int(r["frame"])
        f = by.get(i)
        if not r.get("face") or f is None or not f.found or (noface_from and i >= noface_from):
            continue
        mw = 2 * r["half_width"]
        e = (
            abs(f.w - r["half_width"]) / r["half_width"]
            + abs(f.h1_mid - r["h_upper"]) / mw
            + abs(f.h2 - r["h_lower"]) / mw
            + abs(f.gap - r["inner_gap"]) / mw
        ) / 4
        out.append((f.confidence, e, clip))
    return out


def print_confidence_table(pairs):
    """How the error grows as confidence falls (issue 10 item 3): fixed confidence bins, then
    equal-count bins (quantiles of confidence, so every row has the same weight), each with
    the median and 90th-percentile error and the share of frames over FRAME_BAR; the pooled
    Spearman correlation and the one within each clip."""
    import numpy as np

    if not pairs:
        return
    a = np.array([(c, e) for c, e, *_ in pairs], dtype=np.float64)
    clips = np.array([p[2] if len(p) > 2 else "" for p in pairs])

    def row(label, sel):
        print(
            f"    {label}: {len(sel):4d} frames, median error {100 * np.median(sel):5.1f} %, "
            f"90th percentile {100 * np.percentile(sel, 90):5.1f} %, "
            f"over {100 * FRAME_BAR:.0f} %: {100 * np.mean(sel > FRAME_BAR):3.0f} %"
        )

    print(
        "error against the reference by confidence (all clips pooled; error = mean of the w, "
        "h1, h2, gap errors):"
    )
    for lo, hi in zip(CONF_BINS[:-1], CONF_BINS[1:]):
        sel = a[(a[:, 0] >= lo) & (a[:, 0] < hi), 1]
        if len(sel):
            row(f"confidence {lo:.1f}-{min(hi, 1.0):.1f}", sel)
    print("  the same in equal-count bins, lowest confidence first:")
    order = np.argsort(a[:, 0], kind="stable")
    for k, idx in enumerate(np.array_split(order, CONF_QUANTILES)):
        if len(idx):
            c = a[idx, 0]
            row(f"quantile {k + 1} (conf {c.min():.2f}-{c.max():.2f})", a[idx, 1])
    print(f"    Spearman correlation of confidence and error: {_spearman(a[:, 0], a[:, 1]):+.2f}")
    within = []
    for name in dict.fromkeys(clips):
        m = clips == name
        if name and m.sum() >= 5:
            within.append(f"{name} {_spearman(a[m, 0], a[m, 1]):+.2f}")
    if within:
        print("    within each clip: " + ", ".join(within))


def _spearman(x, y):
    import numpy as np

    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


if __name__ == "__main__":
    raise SystemExit(main())
