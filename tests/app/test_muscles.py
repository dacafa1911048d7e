"""Placing muscles by picking vertices through the viewport, editing and undoing them."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QPoint, Qt
from PySide6.QtTest import QTest

POINTS = ("cheekbone_l", "cheek_l", "modiolus_l")


def _click_vertex(window, qtbot, vid, modifier=Qt.NoModifier):
    vp = window.viewport
    window.flush_overlay()
    vp.render_now()
    x, y = vp.world_to_display(vp.vertices[vid])[0]
    qtbot.mouseClick(vp.plotter, Qt.LeftButton, modifier, QPoint(round(x), round(y)))
    return x, y


def _near_click(window, got, xy):
    return np.linalg.norm(window.viewport.world_to_display(window.ctl.rest[got])[0] - xy) < 2.0


def _add_muscle(window, qtbot, name="zyg_test_l"):
    ctl = window.ctl
    window.muscle_panel.btn_add_linear.click()
    assert ctl.pending_kind == "linear" and window.viewport.pick_mode
    lm = ctl.mesh.landmarks
    clicks = [_click_vertex(window, qtbot, lm[k]) for k in POINTS]
    assert len(ctl.pending) == 3
    for got, xy in zip(ctl.pending, clicks):
        assert _near_click(window, got, xy)
    picked = list(ctl.pending)
    window.muscle_panel.new_name.setText(name)
    window.muscle_panel.btn_finish.click()
    return picked


def test_picked_vertices_become_the_control_points_of_a_new_muscle(window, qtbot):
    ctl = window.ctl
    n_before = len(ctl.muscles.names)
    rest = ctl.vertices.copy()
    picked = _add_muscle(window, qtbot)
    assert ctl.muscles.names[-1] == "zyg_test_l" and ctl.selected == "zyg_test_l"
    assert np.allclose(ctl.muscles.control_points("zyg_test_l"), ctl.rest[picked])
    assert window.muscle_panel.list.count() == n_before + 1
    assert ("muscle", "zyg_test_l") in window.au_panel.rows
    # it deforms the mesh, inside its influence region only
    ctl.set_slider("muscle", "zyg_test_l", 1.0)
    ctl.flush()
    d = np.linalg.norm(ctl.vertices - rest, axis=1)
    assert d.max() > 1.0
    region = set(ctl.muscles.muscle_set.influenced("zyg_test_l"))
    assert set(np.nonzero(d > 1e-9)[0]) <= region
    # the highlight tints the region on the skin
    window.flush_overlay()
    rgb = np.asarray(window.viewport.head.poly.point_data["rgb"]).astype(int)
    base = window.viewport._base_rgb.astype(int)
    tinted = np.nonzero(np.abs(rgb - base).sum(axis=1) > 0)[0]
    assert len(tinted) and set(tinted) <= region
    # undo: the pose, then the muscle
    ctl.undo_stack.undo()
    ctl.undo_stack.undo()
    ctl.flush()
    assert "zyg_test_l" not in ctl.muscles.names
    assert np.allclose(ctl.vertices, rest)
    ctl.undo_stack.redo()
    assert "zyg_test_l" in ctl.muscles.names


def test_dragging_a_control_point_slides_it_over_the_skin(window, qtbot):
    ctl = window.ctl
    _add_muscle(window, qtbot)
    vp = window.viewport
    window.flush_overlay()
    vp.render_now()
    start = vp.world_to_display(ctl.muscles.control_points("zyg_test_l")[1])[0]
    target = ctl.mesh.landmarks["nostril_l"]
    end = vp.world_to_display(ctl.rest[target])[0]
    n_cmds = ctl.undo_stack.count()
    before = ctl.muscles.control_points("zyg_test_l")[1].copy()
    # Pick on Skin went off with Finish: Ctrl+drag moves a control point
    assert not vp.pick_mode
    QTest.mousePress(
        vp.plotter, Qt.LeftButton, Qt.ControlModifier, QPoint(round(start[0]), round(start[1]))
    )
    assert vp._dragging == ("zyg_test_l", 1)
    for f in (0.3, 0.7, 1.0):
        p = start + f * (end - start)
        QTest.mouseMove(vp.plotter, QPoint(round(p[0]), round(p[1])))
    QTest.mouseRelease(
        vp.plotter, Qt.LeftButton, Qt.ControlModifier, QPoint(round(end[0]), round(end[1]))
    )
    cp = ctl.muscles.control_points("zyg_test_l")[1]
    vid = int(np.argmin(np.linalg.norm(ctl.rest - cp, axis=1)))
    assert np.allclose(cp, ctl.rest[vid])  # on a skin vertex
    assert _near_click(window, vid, end)
    assert ctl.undo_stack.count() == n_cmds + 1  # the whole drag is one undo step
    ctl.undo_stack.undo()
    assert np.allclose(ctl.muscles.control_points("zyg_test_l")[1], before)


def test_list_operations_and_parameters(window, qtbot):
    ctl = window.ctl
    _add_muscle(window, qtbot)
    mp = window.muscle_panel
    # parameter editor -> SetMuscleParam
    mp.editors["K"].setValue(2.5)
    assert ctl.muscles.control("zyg_test_l").K == 2.5
    ctl.undo_stack.undo()
    assert ctl.muscles.control("zyg_test_l").K == 1.0
    # mirror: the copy is on the other side, named _r
    mp.btn_mirror.click()
    assert ctl.selected == "zyg_test_r"
    left = ctl.muscles.control_points("zyg_test_l")
    right = ctl.muscles.control_points("zyg_test_r")
    assert np.all(np.sign(left[:, 0]) == -np.sign(right[:, 0]))
    assert np.allclose(np.abs(left[:, 0]), np.abs(right[:, 0]), atol=3.0)
    # rename through the list (edit the item)
    item = mp.list.currentItem()
    item.setText("zyg_right")
    assert "zyg_right" in ctl.muscles.names and "zyg_test_r" not in ctl.muscles.names
    # duplicate, then delete
    mp.btn_dup.click()
    assert "zyg_right_copy" in ctl.muscles.names
    mp.btn_del.click()
    assert "zyg_right_copy" not in ctl.muscles.names
    # a name clash is refused with a message, nothing changes
    assert ctl.rename_muscle("zyg_right", "zyg_test_l") is False
    assert "already" in window.messages.text
    # undo everything back to the template
    while ctl.undo_stack.canUndo():
        ctl.undo_stack.undo()
    assert "zyg_test_l" not in ctl.muscles.names and "zyg_right" not in ctl.muscles.names


def test_landmark_picking_and_template_placement(window, qtbot):
    ctl = window.ctl
    lm = dict(ctl.mesh.landmarks)
    ctl._set_landmarks({})  # as for an imported mesh without landmarks
    ctl.muscles.set_data(
        {"format": "nurbsface-muscles", "muscles": []}
        | {k: v for k, v in ctl.muscles.data().items() if k != "muscles"}
    )
    assert ctl.muscles.names == []
    assert not window.au_panel.hint.isHidden() and "no muscles" in window.au_panel.hint.text()
    window.muscle_panel.btn_lm_pick.setChecked(True)
    assert ctl.landmark_target == "forehead"
    for k, name in enumerate(list(ctl.missing_landmarks())):
        assert ctl.landmark_target == name
        ctl.pick_vertex(lm[name])  # the picking path itself is covered above
        if k == 1:  # the dots picked so far are named in the view
            window.flush_overlay()
            assert "forehead" in window.viewport.labels and len(window.viewport.labels) == 2
    assert ctl.missing_landmarks() == [] and ctl.landmark_target is None
    assert window.muscle_panel.btn_place.isEnabled()
    window.muscle_panel.btn_place.click()
    assert "zygomaticus_major_l" in ctl.muscles.names


def test_imported_mesh_landmarks_picked_in_the_viewport_then_template(window, qtbot):
    import json
    from pathlib import Path

    from tests.conftest import shared_file

    obj = shared_file("meshes/makehuman_head.obj")
    marks = json.loads(
        (Path(__file__).resolve().parents[1] / "data" / "makehuman_head.landmarks.json").read_text()
    )["landmarks"]
    ctl = window.ctl
    assert window.file_import_mesh(str(obj))
    assert ctl.mesh.n_vertices == 4727 and ctl.muscles.names == []
    assert not window.muscle_panel.btn_place.isEnabled()
    window.muscle_panel.btn_lm_pick.setChecked(True)
    assert window.viewport.pick_mode
    # the first landmark through the real picking path (a click on the skin)
    first = ctl.landmark_target
    xy = _click_vertex(window, qtbot, marks[first])
    assert _near_click(window, ctl.mesh.landmarks[first], xy)
    for name in list(ctl.missing_landmarks()):
        ctl.pick_vertex(marks[name])
    assert window.muscle_panel.btn_place.isEnabled()
    window.muscle_panel.btn_place.click()
    assert "zygomaticus_major_l" in ctl.muscles.names
    rest = ctl.vertices.copy()
    window.au_panel.expression_buttons["happiness"].click()
    ctl.flush()
    lm = ctl.mesh.landmarks
    assert ctl.vertices[lm["mouth_corner_l"], 1] > rest[lm["mouth_corner_l"], 1]


def test_imported_mesh_without_muscles_saves_and_reopens(window, tmp_path):
    """Work lost before: a project on an imported head with no muscles yet saved fine but could
    not be reopened ("muscles.muscles: must be a non-empty list")."""
    from tests.conftest import shared_file

    ctl = window.ctl
    assert window.file_import_mesh(str(shared_file("meshes/makehuman_head.obj")))
    assert ctl.muscles.names == []
    window.muscle_panel.btn_lm_pick.setChecked(True)
    ctl.pick_vertex(10)  # some work: one landmark picked
    window.muscle_panel.btn_lm_pick.setChecked(False)
    picked = dict(ctl.mesh.landmarks)
    assert picked
    target = tmp_path / "imported.nfproj"
    assert ctl.save_project(target)
    assert ctl.open_project(target), window.messages.text
    assert ctl.mesh.n_vertices == 4727 and ctl.muscles.names == []
    assert dict(ctl.mesh.landmarks) == picked
    # a muscle set whose 'muscles' is not a list is still refused
    import json

    import pytest

    from nurbsface.core.errors import FileFormatError
    from nurbsface.core.project import Project

    data = json.loads(target.read_text())
    data["muscles"]["muscles"] = {}
    target.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match="muscles.muscles"):
        Project.load(target)


def test_dragging_a_sphincter_driven_point(window, qtbot):
    """The orbicularis oris's driven NURBS control points are picked and dragged like a linear
    muscle's (Ctrl+drag in the view), as one undo step, and the mouth follows the moved point."""
    ctl = window.ctl
    name = next(n for n in ctl.muscles.names if ctl.muscles.kind(n) == "sphincter")
    ctl.select_muscle(name)
    ring = ctl.muscles.control(name)
    k = int(ring.current[0])  # a driven point
    vp = window.viewport
    window.flush_overlay()
    vp.render_now()
    before = ctl.muscles.control_points(name)[k].copy()
    disp0 = ctl.muscles.muscle_set.displacements({name: 1.0}).copy()
    start = vp.world_to_display(before)[0]
    end = start + np.array([14.0, 10.0])
    n_cmds = ctl.undo_stack.count()
    QTest.mousePress(
        vp.plotter, Qt.LeftButton, Qt.ControlModifier, QPoint(round(start[0]), round(start[1]))
    )
    assert vp._dragging == (name, k)
    for f in (0.5, 1.0):
        p = start + f * (end - start)
        QTest.mouseMove(vp.plotter, QPoint(round(p[0]), round(p[1])))
    QTest.mouseRelease(
        vp.plotter, Qt.LeftButton, Qt.ControlModifier, QPoint(round(end[0]), round(end[1]))
    )
    cp = ctl.muscles.control_points(name)[k]
    assert not np.allclose(cp, before)
    vid = int(np.argmin(np.linalg.norm(ctl.rest - cp, axis=1)))
    assert np.allclose(cp, ctl.rest[vid])  # on a skin vertex
    assert list(ring.current) == list(ctl.muscles.control(name).current)  # still driven
    disp1 = ctl.muscles.muscle_set.displacements({name: 1.0})
    assert np.abs(disp1 - disp0).max() > 1e-6  # the mouth's motion follows the moved point
    assert ctl.undo_stack.count() == n_cmds + 1
    ctl.undo_stack.undo()
    assert np.allclose(ctl.muscles.control_points(name)[k], before)
    np.testing.assert_allclose(ctl.muscles.muscle_set.displacements({name: 1.0}), disp0, atol=1e-9)


def test_sphincter_driven_points_edited_in_the_form(window, qtbot):
    """Which of the ring's control points are driven (and their gains) is edited in the
    parameter form, as one undo step; a bad index is refused and changes nothing."""
    ctl = window.ctl
    name = next(n for n in ctl.muscles.names if ctl.muscles.kind(n) == "sphincter")
    ctl.select_muscle(name)
    qtbot.wait(50)
    box = window.muscle_panel.editors["driven"]
    ring = ctl.muscles.control(name)
    before = (list(ring.current), list(ring.gains))
    assert box.text() == ", ".join(f"{i}:{g:g}" for i, g in zip(*before))
    disp0 = ctl.muscles.muscle_set.displacements({name: 1.0}).copy()
    n = len(ring.control_points)
    new = sorted({(before[0][0] + 1) % n, (before[0][0] + 3) % n})
    box.setText(", ".join(f"{i}:0.7" for i in new))
    box.editingFinished.emit()
    ring = ctl.muscles.control(name)
    assert list(ring.current) == new and ring.gains == [0.7] * len(new)
    assert np.abs(ctl.muscles.muscle_set.displacements({name: 1.0}) - disp0).max() > 1e-6
    ctl.undo_stack.undo()
    ring = ctl.muscles.control(name)
    assert (list(ring.current), list(ring.gains)) == before
    # an index past the ring: refused with a message, nothing changes
    idx = ctl.undo_stack.index()
    box = window.muscle_panel.editors["driven"]
    box.setText(f"{n + 5}:1")
    box.editingFinished.emit()
    assert ctl.undo_stack.index() == idx and not ctl.undo_stack.canUndo()
    ring = ctl.muscles.control(name)
    assert (list(ring.current), list(ring.gains)) == before
    assert window.messages.text


def test_landmark_reference_picture_beside_the_landmark_being_picked(window, tmp_path, monkeypatch):
    """Picking landmarks on an imported head shows the built-in head with that landmark's dot
    (rendered by core.landmark_ref, cached), and follows the next landmark."""
    from PIL import Image

    from tests.conftest import shared_file

    monkeypatch.setenv("NURBSFACE_CACHE", str(tmp_path))
    ctl = window.ctl
    mp = window.muscle_panel
    assert window.file_import_mesh(str(shared_file("meshes/makehuman_head.obj")))
    assert mp.lm_ref.isHidden()
    mp.btn_lm_pick.setChecked(True)
    first = ctl.landmark_target
    assert not mp.lm_ref.isHidden() and mp.lm_ref_name == first
    pngs = list(tmp_path.rglob(f"{first}_*.png"))
    assert len(pngs) == 1
    img = np.asarray(Image.open(pngs[0]).convert("RGB")).astype(int)
    red = (img[..., 0] > 180) & (img[..., 1] < 90) & (img[..., 2] < 90)
    assert red.sum() > 5  # the dot is in the picture
    ctl.pick_vertex(10)
    assert ctl.landmark_target != first and mp.lm_ref_name == ctl.landmark_target
    mp.btn_lm_pick.setChecked(False)
    assert mp.lm_ref.isHidden()


def test_a_new_document_drops_the_old_heads_landmark_picking_and_messages(window, qtbot):
    """After landmark picking on an imported head, a new project on the built-in head showed
    the landmark box with Pick still pressed (clicks set landmarks of the built-in head), and
    the import's note ('... undo to restore') stayed although the undo stack was new."""
    from tests.conftest import shared_file

    ctl, mp = window.ctl, window.muscle_panel
    assert window.file_import_mesh(str(shared_file("meshes/makehuman_head.obj")))
    mp.btn_lm_pick.setChecked(True)
    assert ctl.landmark_target is not None and mp.btn_lm_pick.isChecked()
    window.show_info("imported.obj: ... (undo to restore)")
    assert window.messages.isVisible()
    ctl.undo_stack.setClean()  # nothing to ask about
    window.file_new()
    assert ctl.landmark_target is None and ctl.pending_kind is None
    assert not mp.btn_lm_pick.isChecked()
    assert not mp.lm_box.isVisibleTo(window)  # the built-in head has its landmarks
    assert not window.messages.isVisible()
    marks = dict(ctl.mesh.landmarks)
    ctl.pick_vertex(10)
    assert dict(ctl.mesh.landmarks) == marks
