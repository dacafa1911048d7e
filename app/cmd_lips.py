"""``nurbsface lips VIDEO --out track.json [--csv track.csv] [--overlay overlay.mp4]``.

Measures Liew's lip parameters in every frame (core/lips/track.py) and writes the track file
(``nurbsface-liptrack`` v1), optionally a CSV and an overlay video with the fitted contours.
Exit codes: 0 success, 1 bad input (one-line error), 2 no frame had lips (the track is still
written, every frame ``found: false``). Outputs are written atomically: a failed run leaves
existing files as they were.
"""

from __future__ import annotations

import sys
from pathlib import Path

from nurbsface.app.cliargs import out_path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "lips",
        help="measure lip shape (Liew's lip model) in every frame of a video",
        description="Track the mouth in VIDEO and fit Liew's two-curve lip model per frame "
        "(w, h1, h2, x_off, delta, skew, angle, centre, inner gap, confidence).",
    )
    p.add_argument("video", help="input video (mp4, mov, ...)")
    p.add_argument("--out", required=True, type=out_path, help="track file to write (JSON)")
    p.add_argument("--csv", type=out_path, help="also write the track as CSV")
    p.add_argument(
        "--overlay", type=out_path, help="also write a video with the fitted contour drawn (MP4)"
    )
    p.add_argument("--no-smooth", action="store_true", help="no temporal smoothing")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from nurbsface.app.progressbar import TerminalProgress
    from nurbsface.core.atomic import OutputPlan
    from nurbsface.core.lips.track import analyze_video, draw_lip_overlay
    from nurbsface.core.video import VideoWriter, open_video

    src = Path(args.video)
    out = Path(args.out)
    with OutputPlan(force=args.force, inputs=[src]) as plan:
        # all outputs checked (and their temporaries made) before the long analysis
        for o in (args.out, args.csv, args.overlay):
            if o is not None:
                plan.file(o)
        with TerminalProgress("lips", enabled=not args.quiet) as prog:
            track = analyze_video(src, progress=prog, smooth=not args.no_smooth)
        for note in track.notes:
            print(f"nurbsface: warning: {note}", file=sys.stderr)
        track.save(plan.temp(out))
        if args.csv:
            track.to_csv(plan.temp(args.csv))
        if args.overlay:
            reader = open_video(src)
            with (
                TerminalProgress("overlay", enabled=not args.quiet) as prog,
                VideoWriter(plan.temp(args.overlay), reader.fps, reader.size, audio_from=src) as vw,
            ):
                n = len(track.frames)
                for i, img in enumerate(reader):
                    if i >= n:
                        break
                    vw.write(draw_lip_overlay(img, track.frames[i], copy=False))
                    if i % 10 == 0:
                        prog(i + 1, n, "")
                prog(n, n, "")
    n_found = sum(f.found for f in track.frames)
    n = len(track.frames)
    print(f"{src.name}: lips found in {n_found} of {n} frames -> {out}", file=sys.stderr)
    if n_found == 0:
        hint = ""
        if getattr(track, "grayscale", False) or _is_grayscale(src):
            hint = " (the video is grayscale: lips are found by their colour, use a colour video)"
        print(f"nurbsface: no lips found in any frame of {src}{hint}", file=sys.stderr)
        return 2
    return 0


def _is_grayscale(src) -> bool:
    from nurbsface.core.video import is_grayscale_video

    try:
        return is_grayscale_video(src)
    except Exception:  # noqa: BLE001 - only a hint
        return False
