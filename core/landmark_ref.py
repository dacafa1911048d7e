"""Reference pictures of the landmarks: the built-in head with one landmark's dot highlighted,
shown beside the landmark being picked on an imported head (issue 15). Rendered on demand by the
project's own renderer and cached as PNG files keyed by the built-in head's content."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from .errors import NurbsfaceError
from .mesh import LANDMARK_NAMES

__all__ = ["landmark_reference", "cache_dir", "DOT_RGB"]

DOT_RGB = np.array((230, 30, 40), dtype=np.uint8)
#: landmarks around the lips are shown in the closer mouth view (they lie a few mm apart)
_MOUTH = {
    "mouth_corner_l",
    "mouth_corner_r",
    "upper_lip_top",
    "upper_lip_bottom",
    "lower_lip_top",
    "lower_lip_bottom",
}


def cache_dir() -> Path:
    """``$NURBSFACE_CACHE`` or ``$XDG_CACHE_HOME/nurbsface`` (``~/.cache/nurbsface``)."""
    env = os.environ.get("NURBSFACE_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "nurbsface"


def _head_key(mesh) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(repr(sorted(mesh.landmarks.items())).encode())
    return h.hexdigest()[:16]


def landmark_reference(
    name: str, size: tuple[int, int] = (160, 160), *, cache: Path | None = None
) -> Path:
    """PNG path of the built-in head with landmark ``name`` marked (a red dot of skin vertices
    around it), rendered once and cached. Raises NurbsfaceError for an unknown landmark."""
    if name not in LANDMARK_NAMES:
        raise NurbsfaceError(f"unknown landmark {name!r} (one of {', '.join(LANDMARK_NAMES)})")
    from .head import load_default_head
    from .render import head_colors, render_image, save_png

    mesh = load_default_head()
    view = "mouth" if name in _MOUTH else "front"
    w, h = int(size[0]), int(size[1])
    out = (
        (Path(cache) if cache is not None else cache_dir())
        / "landmarks"
        / _head_key(mesh)
        / f"{name}_{view}_{w}x{h}.png"
    )
    if out.is_file():
        return out
    v = np.asarray(mesh.vertices, dtype=float)
    c = v[mesh.landmarks[name]]
    extent = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    radius = extent * (0.006 if name in _MOUTH else 0.012)
    rgb = head_colors(mesh).copy()
    rgb[np.linalg.norm(v - c, axis=1) <= radius] = DOT_RGB
    img = render_image(mesh, size=(w, h), view=view, colors=rgb)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_png(out, img)
    return out
