"""``nurbsface render``: render a head to PNG with no display (pyvista off-screen)."""

from __future__ import annotations

import argparse
from pathlib import Path

from nurbsface.core.errors import NurbsfaceError
from nurbsface.core.render import VIEWS, parse_size


def register(sub) -> None:
    p = sub.add_parser(
        "render",
        help="render a head to PNG without a display",
        description="Render the built-in head (or --mesh FILE) to a PNG file, off-screen.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--out", required=True, type=Path, help="PNG file to write")
    p.add_argument("--mesh", type=Path, help="head mesh (OBJ, PLY, STL, glTF/GLB); default: built-in head")
    p.add_argument("--landmarks", type=Path, help="landmarks JSON for --mesh")
    p.add_argument("--size", default="1024x1024", help="image size WIDTHxHEIGHT")
    p.add_argument("--view", default="front", choices=VIEWS, help="camera preset")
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


def run(args) -> int:
    from nurbsface.core.render import render_png

    try:
        size = parse_size(args.size)
    except ValueError as exc:
        raise NurbsfaceError(str(exc)) from None
    mesh = load_head(args.mesh, args.landmarks)
    out = render_png(args.out, mesh, size=size, view=args.view)
    print(f"wrote {out} ({size[0]}x{size[1]}, view {args.view})")
    return 0
