"""``nurbsface export PROJECT --glb out.glb [--mp4 ...] [--png-seq DIR] [--obj-seq DIR] [--csv ...]``.

Several outputs in one call; every target is checked before any work starts, so a refused
overwrite writes nothing. PROJECT may be ``builtin``: the built-in head with an empty timeline.
"""

from __future__ import annotations

from pathlib import Path

from nurbsface.app.cliargs import (
    VIEWS,
    HelpFormatter,
    check_frame_count,
    fps_arg,
    int_range,
    out_path,
    project_inputs,
    size_arg,
)
from nurbsface.core.errors import NurbsfaceError


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        help="export a project: glTF with morph targets, MP4, PNG/OBJ sequences, CSV curves",
        description="Export PROJECT (a project file, or 'builtin' for the built-in head with an "
        "empty timeline). glTF 2.0 binary: the neutral head, one morph target per AU "
        "(and per muscle with --per-muscle), the timeline as a morph-weight "
        "animation; --baked makes the targets sampled frames of the exact muscle "
        "deformation; --expressions exports the eight expressions and a cycle "
        "through them instead.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("project", help="project file (.json) or 'builtin'")
    p.add_argument("--glb", type=out_path, help="glTF 2.0 binary to write")
    p.add_argument("--per-muscle", action="store_true", help="glb: one extra target per muscle")
    p.add_argument(
        "--baked",
        action="store_true",
        help="glb: targets are sampled frames of the exact deformation",
    )
    p.add_argument(
        "--inbetweens",
        metavar="L1,L2",
        default="",
        help="glb: extra AU/muscle targets at these intensities in (0, 1), e.g. "
        "0.25,0.5 (the muscles are not linear: in-betweens cut the rig's error)",
    )
    p.add_argument(
        "--max-targets",
        type=int_range(1, 4096),
        default=64,
        help="glb --baked: most sampled targets",
    )
    p.add_argument(
        "--expressions",
        action="store_true",
        help="glb: the expressions as targets and an animation cycling through them",
    )
    p.add_argument("--report", type=out_path, help="glb: write the summary and rig error as JSON")
    p.add_argument("--mp4", type=out_path, help="MP4 render of the timeline")
    p.add_argument("--png-seq", type=out_path, metavar="DIR", help="folder of one PNG per frame")
    p.add_argument("--obj-seq", type=out_path, metavar="DIR", help="folder of one OBJ per frame")
    p.add_argument(
        "--csv", type=out_path, help="CSV: one row per frame (AUs, muscles, lip parameters)"
    )
    p.add_argument("--fps", type=fps_arg, help="frame rate (default: the timeline's)")
    p.add_argument(
        "--size", type=size_arg, help="WIDTHxHEIGHT of MP4/PNG frames (default: the project's)"
    )
    p.add_argument(
        "--view", choices=VIEWS, help="camera preset of MP4/PNG frames (default: the project's)"
    )
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def _load_project(arg: str):
    from nurbsface.core.project import Project

    if arg == "builtin" and not Path(arg).exists():
        return Project()
    return Project.load(Path(arg))


def run(args) -> int:
    from nurbsface.app.progressbar import TerminalProgress
    from nurbsface.core import export as E

    outs = [
        (k, getattr(args, k))
        for k in ("glb", "mp4", "png_seq", "obj_seq", "csv")
        if getattr(args, k) is not None
    ]
    if not outs:
        raise NurbsfaceError("nothing to export: give --glb, --mp4, --png-seq, --obj-seq or --csv")
    if (
        args.per_muscle or args.baked or args.expressions or args.report or args.inbetweens
    ) and args.glb is None:
        raise NurbsfaceError(
            "--per-muscle, --baked, --expressions, --inbetweens and --report need --glb"
        )
    try:
        levels = tuple(float(x) for x in args.inbetweens.split(",") if x.strip()) or (1.0,)
    except ValueError:
        raise NurbsfaceError(
            f"--inbetweens must be numbers like 0.25,0.5, got {args.inbetweens!r}"
        ) from None
    if not all(0 < x <= 1 for x in levels):
        raise NurbsfaceError(f"--inbetweens must be in (0, 1), got {args.inbetweens!r}")
    from nurbsface.core.atomic import OutputPlan
    from nurbsface.core.scene import Scene

    size = args.size
    inputs = [] if args.project == "builtin" and not Path(args.project).exists() else [args.project]
    with OutputPlan(force=args.force, inputs=inputs) as plan:
        # every output checked (exists, is an input, folder writable, space) before any work
        for kind, path in outs:
            if kind == "png_seq":
                plan.folder(path, "frame_*.png")
            elif kind == "obj_seq":
                plan.folder(path, "frame_*.obj")
            else:
                plan.file(path)
        if args.report:
            plan.file(args.report)
        project = _load_project(args.project)
        for p in project_inputs(project):
            plan.add_input(p)
        check_frame_count(project, args.fps)
        scene = Scene.from_project(project)
        common = {"fps": args.fps, "force": True}
        lines = []
        for kind, path in outs:
            tmp = plan.temp(path)
            with TerminalProgress(
                f"export {kind.replace('_', '-')}", enabled=not args.quiet
            ) as bar:
                if kind == "glb":
                    res = E.export_glb(
                        scene,
                        tmp,
                        per_muscle=args.per_muscle,
                        baked=args.baked,
                        expressions=args.expressions,
                        max_targets=args.max_targets,
                        levels=levels,
                        progress=bar,
                        **common,
                    )
                elif kind == "mp4":
                    res = E.export_mp4(
                        scene, tmp, size=size, view=args.view, progress=bar, **common
                    )
                elif kind == "png_seq":
                    res = E.export_png_sequence(
                        scene, tmp, size=size, view=args.view, progress=bar, **common
                    )
                elif kind == "obj_seq":
                    res = E.export_obj_sequence(scene, tmp, progress=bar, **common)
                else:
                    res = E.export_csv(scene, tmp, progress=bar, **common)
            res["path"] = str(path)
            lines.append(_summary(kind, path, res))
            if kind == "glb" and args.report:
                from nurbsface.core.atomic import atomic_write_json

                atomic_write_json(plan.temp(args.report), res, force=True)
                lines.append(f"wrote {args.report}")
    # printed once every output is in place (a failure above leaves all of them as they were)
    for line in lines:
        print(line)
    return 0


def _summary(kind: str, path: Path, res: dict) -> str:
    if kind == "glb":
        line = (
            f"wrote {path}: {res['mode']}, {len(res['targets'])} morph targets, "
            f"{res['vertices']} vertices, "
            + (
                f"{res['keys']} keys over {res['duration']:.2f} s"
                if res["keys"]
                else "no animation"
            )
            + f", {res['bytes'] / 1e6:.1f} MB"
        )
        if "rig_error" in res:
            e = res["rig_error"]
            line += (
                f"\n  per-AU rig vs exact deformation over {e['frames']} frames: max "
                f"{e['max_mm']:.3f} mm (frame {e['worst_frame']}), RMS {e['rms_mm']:.3f} mm "
                f"(moving vertices {e['rms_moving_mm']:.3f} mm); --baked gives the exact result"
            )
        if "baked_error" in res:
            e = res["baked_error"]
            line += (
                f"\n  baked: {len(e['samples'])} sampled frames of {len(e['per_frame_max_mm'])}; "
                f"error at the frames max {e['max_mm']:.3f} mm, RMS {e['rms_mm']:.4f} mm"
            )
        for n in res.get("notes", []):
            line += f"\n  note: {n}"
        return line
    if kind == "csv":
        return f"wrote {path}: {res['rows']} rows, {len(res['columns'])} columns"
    sound = f", with the audio of {Path(res['audio']).name}" if res.get("audio") else ""
    return f"wrote {path}: {res['frames']} frames{sound}"
