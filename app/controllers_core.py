"""Thin adapters from the editor to core APIs that are still landing (or may be absent).

Everything the editor needs from core goes through here, so that a core API change is fixed in
one place. Each function imports its core module lazily and raises a one-line
:class:`~nurbsface.core.errors.NurbsfaceError` when the piece is not there yet.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from nurbsface.core.errors import NurbsfaceError

ROOT = Path(__file__).resolve().parents[1]
MAKEHUMAN_HEAD = (ROOT / ".." / "shared" / "data" / "meshes" / "makehuman_head.obj").resolve()


def core_module(name: str):
    """``nurbsface.core.<name>`` or None when that module is not available."""
    try:
        return importlib.import_module(f"nurbsface.core.{name}")
    except ImportError:
        return None


def load_builtin_head():
    """The built-in head (core.head.load_default_head), else the MakeHuman head from shared data."""
    head = core_module("head")
    if head is not None and hasattr(head, "load_default_head"):
        try:
            return head.load_default_head()
        except (NurbsfaceError, OSError):
            pass
    from nurbsface.core.mesh import load_mesh

    if MAKEHUMAN_HEAD.exists():
        return load_mesh(MAKEHUMAN_HEAD)
    raise NurbsfaceError("no built-in head: resources/default_head.npz is missing (core/head.py)")


def load_mesh_file(path):
    from nurbsface.core.mesh import load_mesh

    return load_mesh(path)
