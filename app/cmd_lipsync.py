"""``nurbsface lipsync VIDEO --out result.mp4``: the headless side-by-side lip-sync render."""

from __future__ import annotations

from pathlib import Path

from nurbsface.app.cliargs import HelpFormatter, int_range, out_path, project_inputs


def register(sub) -> None:
    p = sub.add_parser(
        "lipsync",
        help="drive the head from a video's lips and render video and head side by side",
        description=(
            "Analyse the lips in VIDEO (or reuse the project's lip track), drive the mouth muscles "
            "with weight = S * p, and write an MP4 with the same frame count and rate: the video "
            "with its extracted lip contour on the left, the 3D head on the right. The report "
            "holds the per-frame fidelity (the 3D lips measured through the render camera against "
            "the video) and its median."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument("video", type=Path, help="input video (MP4, MOV, ...)")
    p.add_argument("--out", required=True, type=out_path, help="side-by-side MP4 to write")
    p.add_argument(
        "--project", type=Path, help="project file: its head, muscles, gains and lip track"
    )
    p.add_argument("--report", type=out_path, help="write the fidelity report (JSON) here")
    p.add_argument("--track", type=Path, help="reuse a lip track JSON made by 'nurbsface lips'")
    p.add_argument(
        "--calibrate",
        action="store_true",
        help="fit the gains S to this video by least squares before rendering",
    )
    p.add_argument(
        "--head-size",
        type=int_range(64, 4096),
        help="side of the 3D panel in pixels (default: video height)",
    )
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from nurbsface.app.progressbar import TerminalProgress
    from nurbsface.core.atomic import OutputPlan
    from nurbsface.core.lipsync_video import render_lipsync, write_report

    with OutputPlan(force=args.force, inputs=[args.video, args.project, args.track]) as plan:
        plan.file(args.out)
        if args.report:
            plan.file(args.report)
        track = mesh = muscles = gains = None
        if args.track is not None:
            from nurbsface.core.lips.track import LipTrack

            track = LipTrack.load(args.track)
        if args.project is not None:
            from nurbsface.core.project import Project
            from nurbsface.core.scene import Scene

            project = Project.load(args.project)
            for p in project_inputs(project):
                plan.add_input(p)
            scene = Scene.from_project(project)
            mesh, muscles, gains = scene.mesh, scene.muscles, scene.project.gains
            if track is None and scene.lip_track is not None:
                src = scene.project.video
                if src is None or Path(src).resolve() == args.video.resolve():
                    track = scene.lip_track
        if track is not None:
            from nurbsface.core.project import check_track_matches_video

            where = args.track if args.track is not None else args.project
            check_track_matches_video(track, args.video, where)
        with TerminalProgress("lipsync", enabled=not args.quiet) as bar:
            run_ = render_lipsync(
                args.video,
                plan.temp(args.out),
                track=track,
                mesh=mesh,
                muscle_set=muscles,
                gains=gains,
                calibrate=args.calibrate,
                progress=bar,
                force=True,
                head_size=args.head_size,
            )
        rep = run_.report()
        if args.report:
            write_report(plan.temp(args.report), run_)
    med = rep.get("median_error", {})
    print(
        f"wrote {args.out}: {run_.frames} frames at {run_.fps:g} fps "
        f"({rep.get('render_fps', 0):.1f} frames/s rendered)"
    )
    if med:
        print(
            "median fidelity error: w {w:.1%} (relative), h1 {h1:.1%}, h2 {h2:.1%}, "
            "opening {gap:.1%} (of the mouth width)".format(**med)
        )
    if args.report:
        print(f"wrote {args.report}")
    return 0
