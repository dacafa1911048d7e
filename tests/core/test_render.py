"""Offscreen rendering: the picture is not blank, and camera.project agrees with VTK's camera."""

import numpy as np
import pytest

from nurbsface.core.camera import project, view_camera
from nurbsface.core.mesh import FaceMesh
from nurbsface.core.render import OffscreenRenderer, contact_sheet, parse_size, render_png

trimesh = pytest.importorskip("trimesh")


def _scene():
    """A big grey 'head' sphere and a small red ball on it, off centre."""
    big = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    small = trimesh.creation.icosphere(subdivisions=2, radius=6.0)
    ball_centre = np.array([40.0, 25.0, 115.0])  # in front of the big sphere, unoccluded
    v = np.vstack([big.vertices, small.vertices + ball_centre])
    f = np.vstack([big.faces, small.faces + len(big.vertices)])
    col = np.zeros((len(v), 3), np.uint8)
    col[: len(big.vertices)] = (120, 120, 120)
    col[len(big.vertices) :] = (255, 0, 0)
    return FaceMesh(v, f, vertex_colors=col), ball_centre


def _red_centroid(img):
    r, g, b = (img[..., i].astype(int) for i in range(3))
    mask = (r > 30) & (r > 2 * g + 15) & (r > 2 * b + 15)  # shaded red too
    ys, xs = np.nonzero(mask)
    assert len(xs) > 20, "red ball not visible"
    return np.array([xs.mean(), ys.mean()])


@pytest.mark.parametrize("view", ["front", "three-quarter"])
def test_projection_matches_vtk_camera(view):
    mesh, ball = _scene()
    size = (400, 300)
    with OffscreenRenderer(mesh, size, view) as r:
        img = r.render()
        cam = r.camera
    assert img.shape == (300, 400, 3)
    got = _red_centroid(img)
    expected = project(ball[None], cam, size)[0]
    assert np.linalg.norm(got - expected) < 1.5, (got, expected)


def test_render_png_not_blank(tmp_path, makehuman_obj):
    from nurbsface.core.mesh import load_mesh

    m = load_mesh(makehuman_obj)
    out = render_png(tmp_path / "mh.png", m, size=(200, 200), view="front")
    import cv2

    img = cv2.imread(str(out))
    assert img.shape == (200, 200, 3)
    bg = np.array([48, 41, 38])  # BACKGROUND in BGR
    fg = np.any(np.abs(img.astype(int) - bg) > 12, axis=2)
    assert 0.15 < fg.mean() < 0.95  # the head fills a good part of the picture


def test_view_camera_rejects_unknown_view():
    mesh, _ = _scene()
    with pytest.raises(ValueError, match="unknown view"):
        view_camera(mesh, "top")


def test_parse_size_and_contact_sheet():
    assert parse_size("640x360") == (640, 360)
    with pytest.raises(ValueError):
        parse_size("big")
    sheet = contact_sheet([np.zeros((50, 60, 3), np.uint8)] * 4, list("abcd"), columns=3)
    assert sheet.shape[1] == 180 and sheet.shape[0] > 100
