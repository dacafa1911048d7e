"""``nurbsface animate PROJECT --out anim.mp4``: render a project's timeline."""

from __future__ import annotations

from pathlib import Path

from nurbsface.app.cliargs import (
    VIEWS,
    HelpFormatter,
    check_frame_count,
    fps_arg,
    out_path,
    project_inputs,
    size_arg,
)


def register(sub) -> None:
    p = sub.add_parser(
        "animate",
        help="render a project's timeline to MP4",
        description="Render the timeline of PROJECT (AU keyframes and events, muscle tracks, the "
        "lip track) to an MP4 with the project's render settings.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("project", type=Path, help="project file (.json)")
    p.add_argument("--out", required=True, type=out_path, help="MP4 to write")
    p.add_argument("--fps", type=fps_arg, help="frame rate (default: the timeline's)")
    p.add_argument("--size", type=size_arg, help="WIDTHxHEIGHT (default: the project's)")
    p.add_argument("--view", choices=VIEWS, help="camera preset (default: the project's)")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from nurbsface.app.progressbar import TerminalProgress
    from nurbsface.core.atomic import OutputPlan
    from nurbsface.core.project import Project
    from nurbsface.core.scene import Scene, render_animation

    size = args.size
    with OutputPlan(force=args.force, inputs=[args.project]) as plan:
        plan.file(args.out)  # checked before the project is even read
        project = Project.load(args.project)
        for p in project_inputs(project):
            plan.add_input(p)
        check_frame_count(project, args.fps)
        scene = Scene.from_project(project)
        with TerminalProgress("animate", enabled=not args.quiet) as bar:
            n = render_animation(
                scene,
                plan.temp(args.out),
                fps=args.fps,
                size=size,
                view=args.view,
                progress=bar,
                force=True,
            )
    from nurbsface.core.scene import animation_audio

    audio = animation_audio(project)
    sound = f", with the audio of {Path(audio).name}" if audio is not None else ""
    print(f"wrote {args.out}: {n} frames{sound}")
    return 0
