"""AU / muscle sliders and expression buttons: the head follows, one drag is one undo step."""

from __future__ import annotations

import numpy as np


def _drag(row, values):
    row.slider.setSliderDown(True)
    for v in values:
        row.slider.setValue(int(v * 1000))
    row.slider.setSliderDown(False)
    row.slider.sliderReleased.emit()


def test_au_slider_drag_deforms_the_head_and_undoes_in_one_step(window, qtbot):
    ctl = window.ctl
    row = window.au_panel.rows[("au", "12")]
    rest = ctl.vertices.copy()
    corner = ctl.mesh.landmarks["mouth_corner_l"]
    _drag(row, [0.2, 0.5, 0.9])
    ctl.flush()
    assert ctl.overrides[("au", "12")] == 0.9
    assert ctl.vertices[corner, 1] > rest[corner, 1] + 0.5  # the lip corner rises (mm)
    # the viewport shows the same points (moved in place)
    qtbot.waitUntil(lambda: np.allclose(window.viewport.vertices, ctl.vertices), timeout=2000)
    assert ctl.undo_stack.count() == 1  # the drag merged into one step
    ctl.undo_stack.undo()
    ctl.flush()
    assert np.allclose(ctl.vertices, rest)
    assert row.value() == 0.0
    ctl.undo_stack.redo()
    ctl.flush()
    assert ctl.vertices[corner, 1] > rest[corner, 1] + 0.5


def test_expression_button_sets_the_pose(window):
    ctl = window.ctl
    rest = ctl.vertices.copy()
    window.au_panel.expression_buttons["happiness"].click()
    ctl.flush()
    expected = ctl.facs.expression("happiness")
    for au, v in expected.items():
        assert window.au_panel.rows[("au", au)].value() == v
    lm = ctl.mesh.landmarks
    assert ctl.vertices[lm["mouth_corner_l"], 1] > rest[lm["mouth_corner_l"], 1]
    assert ctl.vertices[lm["mouth_corner_r"], 1] > rest[lm["mouth_corner_r"], 1]
    # the forehead does not move for a smile
    assert np.allclose(ctl.vertices[lm["forehead"]], rest[lm["forehead"]], atol=1e-6)
    window.au_panel.btn_reset.click()
    ctl.flush()
    assert np.allclose(ctl.vertices, rest)


def test_muscle_slider_drives_that_muscle_only(window):
    ctl = window.ctl
    rest = ctl.vertices.copy()
    _drag(window.au_panel.rows[("muscle", "zygomaticus_major_l")], [1.0])
    ctl.flush()
    moved = np.linalg.norm(ctl.vertices - rest, axis=1) > 1e-6
    region = ctl.muscles.muscle_set.influenced("zygomaticus_major_l")
    assert moved.any() and set(np.nonzero(moved)[0]) <= set(region)
