"""The viewport: picture, camera presets, picking through the mouse path, lifetime."""

from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtCore import QPoint, Qt

from nurbsface.core.render import BACKGROUND


def _skin_fraction(img: np.ndarray) -> float:
    return float(np.mean(np.abs(img.astype(int) - BACKGROUND).sum(axis=2) > 60))


def test_head_is_in_view(viewport, head_mesh):
    img = viewport.screenshot()
    frac = _skin_fraction(img)
    assert 0.15 < frac < 0.9, frac
    # every face vertex projects inside the picture
    xy = viewport.world_to_display(head_mesh.vertices[::25])
    w, h = viewport.plotter.width(), viewport.plotter.height()
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < w) & (xy[:, 1] >= 0) & (xy[:, 1] < h)
    assert inside.mean() > 0.97


def test_presets_move_the_camera(viewport):
    front = np.array(viewport.plotter.camera.position)
    viewport.set_preset("side")
    side = np.array(viewport.plotter.camera.position)
    fp = np.array(viewport.plotter.camera.focal_point)
    d = (side - fp) / np.linalg.norm(side - fp)
    assert abs(d[0]) > 0.99  # looking along x
    viewport.plotter.camera.azimuth = 40
    viewport.reset_view()
    assert np.allclose(viewport.plotter.camera.position, front)


@pytest.mark.parametrize("which", ["nose", "cheek"])
def test_ctrl_click_picks_the_vertex_under_the_mouse(viewport, head_mesh, qtbot, which):
    v = head_mesh.vertices
    front = np.nonzero(v[:, 2] > np.percentile(v[:, 2], 80))[0]
    if which == "nose":
        target = int(front[np.argmax(v[front, 2])])
    else:
        target = int(front[np.argmax(v[front, 0] - 0.5 * np.abs(v[front, 1] - v[front, 1].mean()))])
    x, y = viewport.world_to_display(v[target])[0]
    with qtbot.waitSignal(viewport.vertexPicked, timeout=2000) as sig:
        qtbot.mouseClick(
            viewport.plotter, Qt.LeftButton, Qt.ControlModifier, QPoint(round(x), round(y))
        )
    got = sig.args[0]
    # the nearest vertex of the triangle under the pixel: the target or a neighbour < 1 px away
    assert got == target or np.linalg.norm(viewport.world_to_display(v[got])[0] - (x, y)) < 1.5


def test_plain_click_does_not_pick_and_miss_does_not_pick(viewport, qtbot):
    got = []
    viewport.vertexPicked.connect(got.append)
    qtbot.mouseClick(viewport.plotter, Qt.LeftButton, Qt.NoModifier, QPoint(320, 280))
    viewport.pick_mode = True
    qtbot.mouseClick(viewport.plotter, Qt.LeftButton, Qt.NoModifier, QPoint(3, 3))  # background
    assert got == []
    assert viewport.pick_vertex(3, 3) is None


def test_points_move_in_place_and_nothing_renders_after_close(viewport, head_mesh):
    poly = viewport.head.poly
    moved = head_mesh.vertices + (0.0, 0.1, 0.0)
    viewport.set_vertices(moved)
    assert viewport.head.poly is poly
    assert np.allclose(np.asarray(poly.points), moved)
    viewport.shutdown()
    n = viewport.render_count
    viewport.request_render()
    viewport.set_vertices(head_mesh.vertices)
    assert viewport.render_now() == 0.0 and viewport.render_count == n


def test_normals_follow_the_moved_points(viewport, head_mesh):
    from nurbsface.core.mesh import vertex_normals

    v = head_mesh.vertices.copy()
    v[:, 2] += 0.2 * np.sin(v[:, 1] / 7.0)  # a wavy deformation
    viewport.set_vertices(v)
    n = np.asarray(viewport.head.poly.point_data["Normals"])
    # FastNormals works in float32 (what OpenGL is given): within 1e-4 of the float64 normals
    assert np.allclose(n, vertex_normals(v, head_mesh.faces), atol=1e-4)


def test_overlay_actors_are_reused_and_follow_the_selection(viewport, head_mesh):
    v = head_mesh.vertices
    a = v[[10, 20, 30]]
    b = v[[40, 50, 60, 70]]
    curves = [("a", a), ("b", b)]
    viewport.set_overlay(curves, [("a", a), ("b", b)], selected="a")
    viewport.render_now()
    sel = viewport.plotter.actors["cps_sel"]
    assert np.allclose(np.asarray(sel.GetMapper().GetInput().GetPoints().GetData()), a)
    viewport.set_overlay(curves, [("a", a), ("b", b)], selected="b")
    viewport.render_now()
    assert viewport.plotter.actors["cps_sel"] is sel  # the same actor, new geometry
    assert np.allclose(np.asarray(sel.GetMapper().GetInput().GetPoints().GetData()), b)
    assert sel.GetVisibility()
    viewport.set_overlay(curves, [("a", a), ("b", b)], selected=None)
    viewport.render_now()
    assert not sel.GetVisibility() and viewport.plotter.actors["cps"].GetVisibility()
    # an empty control-point array (a jaw control) draws nothing and does not fail
    viewport.set_overlay([("j", np.zeros((0, 3)))], [("j", np.zeros((0, 3)))], selected="j")
    viewport.render_now()
    assert not viewport.plotter.actors["cps"].GetVisibility()


def test_level_of_detail_follows_and_hands_back_the_latest_vertices(viewport, head_mesh):
    moved = head_mesh.vertices + np.array([0.0, 2.0, 0.0])
    viewport.set_lod(True)
    assert viewport.lod_active
    poly, actor, idx, _n = viewport._lod
    assert actor.GetVisibility() and not viewport.head.actor.GetVisibility()
    assert 0 < len(idx) < head_mesh.n_vertices / 2
    viewport.set_vertices(moved)
    viewport.render_now()
    assert np.allclose(np.asarray(poly.points), moved[idx])
    # its normals follow too (written into the VTK array in place)
    np.testing.assert_allclose(np.asarray(poly.point_data["Normals"]), _n(moved[idx]), atol=1e-6)
    assert np.allclose(viewport.vertices, moved)  # the latest, although the full head is stale
    viewport.set_lod(False)
    assert not actor.GetVisibility() and viewport.head.actor.GetVisibility()
    assert np.allclose(np.asarray(viewport.head.poly.points), moved)
    # the coarse head is the same surface: its points are vertices of the full one
    assert np.allclose(np.asarray(poly.points), moved[idx])


def test_normals_shared_between_views_of_one_head(viewport, head_mesh):
    """A second view of the same head takes the first one's normals only for the very same
    vertices (one normals computation per update instead of one per view)."""
    rest = np.array(head_mesh.vertices, dtype=float)  # a copy: the view may share the mesh's array
    moved = rest + np.array([0.0, 0.002, 0.0]) * (rest[:, 1:2] > rest[:, 1].mean())
    viewport.set_vertices(moved, render=False)
    shared = viewport.normals_for(moved)
    assert shared is not None
    np.testing.assert_allclose(shared, viewport._normals(moved), atol=1e-12)
    assert viewport.normals_for(rest) is None  # other vertices: compute them
    viewport.set_vertices(rest, render=False, normals=shared)  # taken as given
    np.testing.assert_array_equal(np.asarray(viewport.head.poly.point_data["Normals"]), shared)
    viewport.set_vertices(rest, render=False, normals=np.zeros((3, 3)))  # wrong shape: computed
    np.testing.assert_allclose(
        np.asarray(viewport.head.poly.point_data["Normals"]), viewport._normals(rest), atol=1e-12
    )


def test_incremental_normals_match_a_full_computation(head_mesh):
    """FastNormals recomputes only the faces around moved vertices: after a sequence of partial
    moves (one region, another, back, a large change) it equals core.mesh.vertex_normals."""
    from nurbsface.core.mesh import vertex_normals
    from nurbsface.widgets.viewport import FastNormals

    rest = np.array(head_mesh.vertices, dtype=float)
    fnorm = FastNormals(head_mesh.faces, len(rest))
    rng = np.random.default_rng(3)
    v = rest.copy()
    np.testing.assert_allclose(fnorm(v), vertex_normals(v, head_mesh.faces), atol=1e-4)
    for k in range(6):
        region = rng.choice(len(rest), size=2000 if k != 4 else 50000, replace=False)
        v = v.copy()
        v[region] += rng.normal(scale=0.3, size=(len(region), 3))
        got = fnorm(v)
        # float32 sums over randomly jolted triangles: a few normals ~2e-4 off (a wrong
        # partial update is off by ~1)
        np.testing.assert_allclose(got, vertex_normals(v, head_mesh.faces), atol=1e-3)
    # the returned array is the caller's: changing it does not change later results
    got[:] = 0.0
    np.testing.assert_allclose(fnorm(v), vertex_normals(v, head_mesh.faces), atol=1e-3)
    np.testing.assert_allclose(fnorm(rest), vertex_normals(rest, head_mesh.faces), atol=1e-4)


def _shot(qtbot, vp):
    vp.render_now()
    return vp.screenshot().astype(int)


def test_a_view_culled_to_its_camera_draws_the_same_picture(qtbot, head_mesh):
    """The review panel's fixed lower-face view draws only the triangles its camera can see: the
    picture is the one of the whole head, the mesh it draws much smaller, and it follows moved
    vertices given for the whole mesh."""
    from nurbsface.widgets.viewport import Viewport

    views = [
        Viewport(view="lower-face", interactive=False, cull_to_view=cull) for cull in (False, True)
    ]
    try:
        for vp in views:
            vp.resize(300, 340)
            vp.show()
            qtbot.waitExposed(vp)
            vp.set_mesh(head_mesh)
        full, culled = views
        assert culled.mesh.n_faces < 0.7 * head_mesh.n_faces
        assert full.mesh.n_faces == head_mesh.n_faces
        v = head_mesh.vertices.copy()
        v[:, 1] -= 0.3 * np.exp(-(((v[:, 1] - v[:, 1].min()) / 20.0) ** 2))  # the chin drops
        for vp in views:
            vp.set_vertices(v)
        a, b = _shot(qtbot, full), _shot(qtbot, culled)
        differ = (np.abs(a - b).max(axis=2) > 24).mean()
        assert differ < 0.002, differ
        np.testing.assert_allclose(culled.vertices, v)
    finally:
        for vp in views:
            vp.close()


def test_backface_culling_does_not_change_the_built_in_head(viewport, qtbot):
    """Back faces are skipped (a software renderer paid a third of a frame for them); the
    closed built-in head looks the same from every preset."""
    for view in ("front", "three-quarter", "side"):
        viewport.set_preset(view)
        viewport.head.set_backface_culling(True)
        a = _shot(qtbot, viewport)
        viewport.head.set_backface_culling(False)
        b = _shot(qtbot, viewport)
        viewport.head.set_backface_culling(True)
        assert (np.abs(a - b).max(axis=2) > 24).mean() < 0.001, view
    assert viewport.head.actor.GetProperty().GetBackfaceCulling()


def test_head_materials_follow_the_moved_points_without_a_pipeline(viewport, head_mesh):
    """Each material is its own PolyData fed by copies from the whole head's arrays."""
    pieces = viewport.head.pieces
    assert {"skin", "teeth", "eyes"} <= set(pieces)
    v = head_mesh.vertices + np.array([0.0, 0.0, 1.5])
    viewport.set_vertices(v, render=False)
    for kind, (poly, used, faces) in pieces.items():
        np.testing.assert_allclose(np.asarray(poly.points), v[used], err_msg=kind)
        n = np.asarray(poly.point_data["Normals"])
        np.testing.assert_allclose(n, viewport._normals(v)[used], atol=1e-6, err_msg=kind)
        # the piece's cells are the mesh's faces (picking maps a cell back to the mesh face)
        tri = used[np.asarray(poly.faces).reshape(-1, 4)[:, 1:]]
        np.testing.assert_array_equal(tri, head_mesh.faces[faces])
    # the tint reaches the skin piece
    w = np.zeros(head_mesh.n_vertices)
    w[pieces["skin"][1][:50]] = 1.0
    viewport.set_highlight(w)
    rgb = np.asarray(pieces["skin"][0].point_data["rgb"])
    assert (rgb[:50] != viewport._base_rgb[pieces["skin"][1][:50]]).any()


def test_the_coarse_head_is_decimated_in_the_background(qtbot, head_mesh, monkeypatch):
    """With PREBUILD_LOD the coarse head's triangles are computed off the GUI thread as soon as
    the mesh is shown; the first set_lod uses them (the same triangles as on first use)."""
    from nurbsface.widgets.viewport import Viewport, coarse_faces

    monkeypatch.setattr(Viewport, "PREBUILD_LOD", True)
    vp = Viewport()
    try:
        vp.resize(400, 400)
        vp.show()
        qtbot.waitExposed(vp)
        vp.set_mesh(head_mesh)
        mesh, thread, box = vp._lod_job
        assert mesh is head_mesh and thread.daemon
        thread.join(30)
        assert "faces" in box
        vp.set_lod(True)
        assert vp.lod_active and vp._lod_job is None
        groups = [np.asarray(g) for g in head_mesh.groups.values() if len(g)]
        want = coarse_faces(
            head_mesh.vertices,
            head_mesh.faces,
            groups,
            vp.LOD_KEEP,
            vp.LOD_KEEP_SMALL,
            vp.LOD_MIN_FACES,
        )
        assert vp._lod[0].n_cells == len(want) < 0.3 * head_mesh.n_faces
    finally:
        vp.close()


def test_a_view_too_small_for_its_triangles_shows_the_coarse_head(viewport, qtbot, head_mesh):
    """More triangles than pixels: the coarse head, whose picture is the same at that size."""
    v = head_mesh.vertices + np.array([0.0, 0.5, 0.0])
    viewport.set_vertices(v)
    assert not viewport.lod_active  # 640x560 px for 127k triangles
    viewport.resize(150, 200)
    qtbot.waitUntil(lambda: viewport.lod_active, timeout=3000)
    np.testing.assert_allclose(viewport.vertices, v)
    viewport.set_lod(False)  # a drag ending does not bring the full head back while small
    assert viewport.lod_active
    viewport.resize(640, 560)
    qtbot.waitUntil(lambda: not viewport.lod_active, timeout=3000)
    np.testing.assert_allclose(np.asarray(viewport.head.poly.points), v)


def test_a_new_head_replaces_every_material_of_the_old_one(viewport, head_mesh):
    """Importing a head without teeth or gums after the built-in head left the built-in gums
    floating in the scene (a pink ring seen from above): every old head actor goes."""
    import pyvista as pv

    from nurbsface.core.mesh import FaceMesh

    before = {k for k in viewport.plotter.actors if k.startswith("head")}
    assert {"head", "head_gums", "head_teeth"} <= before  # the built-in head has them
    sphere = pv.Sphere(radius=80.0).triangulate()
    plain = FaceMesh(np.asarray(sphere.points, float), sphere.faces.reshape(-1, 4)[:, 1:])
    viewport.set_mesh(plain)
    after = {k for k in viewport.plotter.actors if k.startswith("head")}
    assert after == {"head"}, after
    viewport.set_mesh(head_mesh)
    assert {k for k in viewport.plotter.actors if k.startswith("head")} == before
