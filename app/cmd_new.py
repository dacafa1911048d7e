"""``nurbsface new PROJECT``: make a project file from the command line (headless batches)."""

from __future__ import annotations

from pathlib import Path

from nurbsface.app.cliargs import HelpFormatter, float_range, fps_arg, out_path
from nurbsface.core.errors import NurbsfaceError

#: longest timeline ``new`` makes without a video (s)
MAX_DURATION = 3600.0


def register(sub) -> None:
    p = sub.add_parser(
        "new",
        help="create a project file (head, muscles, optional video and its lip track)",
        description="Create a project: the built-in head or --mesh with --landmarks (the muscle "
        "template is placed on it), optionally a --video whose lips are analysed and "
        "stored as the timeline's lip source (and --bake into muscle keyframes).",
        formatter_class=HelpFormatter,
    )
    p.add_argument("project", type=out_path, help="project file to write (.json)")
    p.add_argument("--mesh", type=Path, help="head mesh (default: the built-in head)")
    p.add_argument("--landmarks", type=Path, help="landmarks JSON for --mesh")
    p.add_argument("--video", type=Path, help="video to lip-sync to")
    p.add_argument("--calibrate", action="store_true", help="fit the gains S to the video")
    p.add_argument("--bake", action="store_true", help="bake the lip track into muscle keyframes")
    p.add_argument("--fps", type=fps_arg, default=25.0, help="timeline frame rate (video: its own)")
    p.add_argument(
        "--duration",
        type=float_range(0.0, MAX_DURATION, lo_open=True),
        default=5.0,
        help="timeline length in s (video: its own)",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing project file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from nurbsface.core.atomic import OutputPlan

    with OutputPlan(force=args.force, inputs=[args.mesh, args.landmarks, args.video]) as plan:
        plan.file(args.project)  # checked before the analysis starts
        project = _build(args)
        project.save(plan.temp(args.project))
    project.path = args.project.resolve()
    print(f"wrote {args.project}")
    return 0


def _build(args):
    from nurbsface.app.progressbar import TerminalProgress
    from nurbsface.core import lipsync as L
    from nurbsface.core.commands import BakeLipTrack
    from nurbsface.core.mesh import load_mesh
    from nurbsface.core.placement import muscles_for
    from nurbsface.core.project import Project
    from nurbsface.core.scene import Scene
    from nurbsface.core.timeline import LipSource, Timeline

    if args.mesh is not None:
        if args.landmarks is None:
            raise NurbsfaceError("--mesh needs --landmarks (the muscles are placed from them)")
        mesh = load_mesh(args.mesh, args.landmarks)
        muscles = muscles_for(mesh)
        # gains measured on this head's own lip response (the shipped ones suit the built-in head)
        gains = L.gains_for(None, mesh, muscles)
        project = Project(
            mesh=args.mesh.resolve(),
            landmarks=args.landmarks.resolve(),
            muscles=muscles.to_dict(),
            gains=gains,
        )
    else:
        project = Project()
    tl = Timeline(fps=args.fps, duration=args.duration)
    if args.video is not None:
        from nurbsface.core.lips.track import analyze_video

        with TerminalProgress("lips", enabled=not args.quiet) as bar:
            track = analyze_video(args.video, progress=bar)
        if not any(f.found for f in track.frames):
            from nurbsface.core.video import is_grayscale_video

            hint = (
                " (the video is grayscale: lips are found by their colour, use a colour video)"
                if is_grayscale_video(args.video)
                else ""
            )
            raise NurbsfaceError(f"{args.video}: no lips found in any frame{hint}")
        from nurbsface.core.project import video_timing

        fps, duration = video_timing(track)
        tl = Timeline(fps=fps, duration=duration, lip_source=LipSource(data=track.to_dict()))
        project.video = args.video.resolve()
    project.timeline = tl
    if args.video is not None and (args.calibrate or args.bake):
        scene = Scene.from_project(project)
        if args.calibrate:
            project.gains = L.calibrate(
                scene.lip_result,
                scene.mesh,
                scene.muscles.deform,
                scene.muscles.names,
                base=project.gains,
            )
            scene = Scene.from_project(project)
        if args.bake:
            BakeLipTrack(project.timeline, scene.lip_bake_tracks()).do()
    return project
