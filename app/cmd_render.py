"""``nurbsface render``: render a head to PNG with no display (pyvista off-screen).

Neutral, an expression (``--expression happiness``), action units (``--au 12=0.8``), single
muscles (``--muscle zygomaticus_major_l=0.5``) or all expressions at once
(``--all-expressions --out-dir DIR``: neutral plus the eight expressions and a contact sheet),
optionally with the muscles drawn over the skin (``--show-muscles``). Any head works with
``--mesh FILE --landmarks FILE.json``: the muscle template is placed on it.
"""

from __future__ import annotations

from pathlib import Path

from nurbsface.app.cliargs import HelpFormatter, float_range, image_path, out_path, size_arg
from nurbsface.core.errors import NurbsfaceError
from nurbsface.core.render import VIEWS


def register(sub) -> None:
    p = sub.add_parser(
        "render",
        help="render a head (neutral, an expression, AUs or muscles) to PNG without a display",
        description="Render the built-in head (or --mesh FILE) to a PNG file, off-screen, "
        "neutral or with an expression / action units / muscle activations.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("--out", type=image_path, help="PNG file to write (not with --all-expressions)")
    p.add_argument(
        "--mesh", type=Path, help="head mesh (OBJ, PLY, STL, glTF/GLB); default: built-in head"
    )
    p.add_argument("--landmarks", type=Path, help="landmarks JSON for --mesh (needed for muscles)")
    p.add_argument("--size", type=size_arg, default="1024x1024", help="image size WIDTHxHEIGHT")
    p.add_argument("--view", default="front", choices=VIEWS, help="camera preset")
    p.add_argument(
        "--expression",
        help="expression name, e.g. happiness, sadness, surprise, fear, "
        "anger, disgust, 'bite lip', 'close mouth'",
    )
    p.add_argument(
        "--intensity",
        type=float_range(0.0, 1.0),
        default=1.0,
        help="expression intensity in [0, 1]",
    )
    p.add_argument(
        "--au",
        action="append",
        default=[],
        metavar="AU[=I]",
        help="FACS action unit with intensity in [0, 1] (default 1), repeatable: --au 12=0.8",
    )
    p.add_argument(
        "--muscle",
        action="append",
        default=[],
        metavar="NAME=A",
        help="muscle activation in [0, 1], repeatable: --muscle zygomaticus_major_l=0.6",
    )
    p.add_argument(
        "--all-expressions",
        action="store_true",
        help="render neutral and every expression into --out-dir, plus contact_sheet.png",
    )
    p.add_argument("--out-dir", type=out_path, help="folder for --all-expressions")
    p.add_argument("--force", action="store_true", help="overwrite existing images")
    p.add_argument(
        "--show-muscles", action="store_true", help="draw muscle curves and control points"
    )
    p.set_defaults(func=run)


def load_head(mesh_path: Path | None, landmarks: Path | None = None):
    """The built-in head, or a user's mesh (with its landmarks if given)."""
    from nurbsface.core.mesh import load_mesh

    if mesh_path is None:
        if landmarks is not None:
            raise NurbsfaceError("--landmarks needs --mesh (the built-in head has its own)")
        from nurbsface.core.head import load_default_head

        return load_default_head()
    return load_mesh(mesh_path, landmarks)


def _pairs(items, what) -> dict[str, float]:
    out = {}
    for it in items:
        name, eq, val = it.partition("=")
        if not name:
            raise NurbsfaceError(f"--{what} {it!r}: expected NAME=VALUE")
        try:
            v = float(val) if eq else 1.0
        except ValueError:
            raise NurbsfaceError(f"--{what} {it!r}: {val!r} is not a number") from None
        if not 0.0 <= v <= 1.0:  # NaN fails too
            raise NurbsfaceError(f"--{what} {it!r}: the value must be in [0, 1]")
        out[name.strip()] = v
    return out


def _safe_name(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name)


def activations_from_args(args, ms, facs) -> dict[str, float]:
    """Muscle activations asked for on the command line (expression, AUs, muscles combined)."""
    from nurbsface.core.facs import combine

    parts: dict[str, list[float]] = {}
    try:
        if args.expression:
            if not 0.0 <= args.intensity <= 1.0:
                raise ValueError("--intensity must be in [0, 1]")
            for k, a in facs.expression(args.expression, ms.names, args.intensity).items():
                parts.setdefault(k, []).append(a)
        aus = _pairs(args.au, "au")
        if aus:
            for k, a in facs.activations(aus, known=ms.names).items():
                parts.setdefault(k, []).append(a)
        for k, a in _pairs(args.muscle, "muscle").items():
            if k not in ms:
                raise ValueError(f"unknown muscle {k!r}; known: {', '.join(ms.names)}")
            parts.setdefault(k, []).append(a)
    except ValueError as exc:
        raise NurbsfaceError(str(exc)) from None
    return {k: combine(v) for k, v in parts.items()}


def run(args) -> int:
    from nurbsface.core.atomic import OutputPlan

    with OutputPlan(force=args.force, inputs=[args.mesh, args.landmarks]) as plan:
        return _run(args, plan)


def _run(args, plan) -> int:
    from nurbsface.core.render import OffscreenRenderer, contact_sheet, save_png

    size = args.size
    posed = bool(args.expression or args.au or args.muscle)
    if args.all_expressions:
        if args.out_dir is None:
            raise NurbsfaceError("--all-expressions needs --out-dir DIR")
        if posed or args.out is not None:
            raise NurbsfaceError(
                "--all-expressions renders every expression: drop --out, "
                "--expression, --au and --muscle"
            )
    elif args.out is None:
        raise NurbsfaceError("--out FILE.png is required (or --all-expressions --out-dir DIR)")
    else:
        plan.file(args.out)
    mesh = load_head(args.mesh, args.landmarks)
    need_muscles = posed or args.all_expressions or args.show_muscles
    ms = facs = None
    if need_muscles:
        from nurbsface.core.facs import load_facs
        from nurbsface.core.placement import muscles_for

        ms = muscles_for(mesh)
        facs = load_facs()
    jobs: list[tuple[str, dict, Path]] = []
    if args.all_expressions:
        from nurbsface.core.facs import EXPRESSION_NAMES

        names = ["neutral"] + [e for e in EXPRESSION_NAMES if e in facs.expressions]
        files = [f"{_safe_name(e)}.png" for e in names] + ["contact_sheet.png"]
        plan.folder(args.out_dir, names=files)
        tmp_dir = plan.temp(args.out_dir)
        for e, f in zip(names, files):
            acts = {} if e == "neutral" else facs.expression(e, ms.names)
            jobs.append((e, acts, tmp_dir / f))
    else:
        acts = activations_from_args(args, ms, facs) if posed else {}
        jobs.append((args.expression or "pose", acts, plan.temp(args.out)))
    images = []
    lines: list[str] = []
    with OffscreenRenderer(mesh, size, args.view) as r:
        overlay: list = []
        for label, acts, path in jobs:
            verts = ms.deform(acts) if ms is not None else mesh.vertices
            for a in overlay:
                r.plotter.remove_actor(a, render=False)
            overlay = []
            if args.show_muscles:
                from nurbsface.core.render_muscles import add_muscles

                overlay = add_muscles(r.plotter, ms, verts, mesh.faces, acts)
            img = r.render(verts)
            save_png(path, img)
            images.append((label, img))
            real = args.out if args.out is not None else args.out_dir / path.name
            lines.append(f"wrote {real} ({size[0]}x{size[1]}, view {args.view})")
    if args.all_expressions:
        sheet = plan.temp(args.out_dir) / "contact_sheet.png"
        save_png(
            sheet, contact_sheet([i for _, i in images], [lab for lab, _ in images], columns=3)
        )
        lines.append(f"wrote {args.out_dir / 'contact_sheet.png'}")
    plan.commit()
    for line in lines:
        print(line)
    return 0
