"""Muscles on any head: the landmark template placed and projected onto a mesh."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nurbsface.core.errors import FileFormatError
from nurbsface.core.mesh import FaceMesh, load_landmarks, load_mesh
from nurbsface.core.placement import (
    build_default_muscles,
    face_frame,
    load_template,
    place_muscles,
    ray_hits,
)
from nurbsface.resources import resource_path
from tests.conftest import TEST_DATA, shared_file

MH_LANDMARKS = TEST_DATA / "makehuman_head.landmarks.json"


@pytest.fixture(scope="module")
def mh():
    return load_mesh(shared_file("meshes/makehuman_head.obj"), MH_LANDMARKS)


def test_landmarks_file_is_what_the_rules_pick(mh):
    from tests.core.makehuman_landmarks import pick

    assert load_landmarks(MH_LANDMARKS, mh.n_vertices) == pick(
        shared_file("meshes/makehuman_head.obj")
    )


def test_makehuman_landmarks_are_anatomically_ordered(mh):
    o, axes, S = face_frame(mh.landmark_points())
    q = {k: (p - o) @ axes.T / S for k, p in mh.landmark_points().items()}
    assert q["forehead"][1] > q["brow_inner_l"][1] > q["eye_inner_l"][1] > q["nose_tip"][1]
    assert q["nose_tip"][1] > q["upper_lip_top"][1] > q["upper_lip_bottom"][1]
    assert (
        q["upper_lip_bottom"][1] > q["lower_lip_top"][1] > q["lower_lip_bottom"][1] > q["chin"][1]
    )
    for s, sx in (("l", 1), ("r", -1)):
        assert sx * q[f"eye_outer_{s}"][0] > sx * q[f"eye_inner_{s}"][0] > 0
        assert sx * q[f"mouth_corner_{s}"][0] > 0.2
    assert q["nose_tip"][2] == max(v[2] for v in q.values())  # the nose sticks out most
    # upper and lower lip are different vertices, less than 2 % of S apart
    assert (
        0
        < np.linalg.norm(
            mh.vertices[mh.landmarks["upper_lip_bottom"]]
            - mh.vertices[mh.landmarks["lower_lip_top"]]
        )
        < 0.03 * S
    )


def test_ray_hits_a_triangle():
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], float)
    t, i = ray_hits(tri, np.array([0.2, 0.2, 5.0]), np.array([0, 0, -1.0]))
    assert t.tolist() == pytest.approx([5.0]) and i.tolist() == [0]
    t, _ = ray_hits(tri, np.array([0.8, 0.8, 5.0]), np.array([0, 0, -1.0]))
    assert len(t) == 0


def test_placement_follows_the_head_in_any_units_and_position(mh):
    ms = place_muscles(mh)
    # the same head in millimetres, moved: every control point and radius moves/scales with it
    k, shift = 100.0, np.array([5.0, -700.0, 30.0])
    big = FaceMesh(
        mh.vertices * k + shift,
        mh.faces,
        dict(mh.groups),
        landmarks=dict(mh.landmarks),
        name="mh_mm",
    )
    ms2 = place_muscles(big)
    assert ms2.face.scale == pytest.approx(k * ms.face.scale)
    for n in ms.names:
        a, b = ms[n], ms2[n]
        assert np.allclose(b.control_points, a.control_points * k + shift, atol=1e-6 * k)
        for p in ("rs", "rf", "ra", "rb"):
            if hasattr(a, p):
                assert getattr(b, p) == pytest.approx(k * getattr(a, p))
    acts = {"zygomaticus_major_l": 0.8, "jaw": 0.5, "orbicularis_oris": 0.4}
    assert np.allclose(ms2.displacements(acts), k * ms.displacements(acts), atol=1e-6 * k)


def test_control_points_lie_on_or_under_the_skin(mh):
    from scipy.spatial import cKDTree

    ms = place_muscles(mh)
    skin = mh.group_vertices("body")
    tree = cKDTree(mh.vertices[skin])
    S = ms.face.scale
    for c in ms.muscles:
        d, _ = tree.query(c.control_points)
        assert d.max() < 0.12 * S, c.name  # within the skin's mesh spacing plus the depth offset


def test_builtin_set_is_the_template_placed_on_the_builtin_head():
    from nurbsface.core.muscles import MuscleSet

    # regenerate with: python -m nurbsface.core.placement
    shipped = MuscleSet.load(resource_path("muscles_default.json"))
    fresh = build_default_muscles()
    assert shipped.names == fresh.names
    tol = 0.02 * fresh.face.scale  # ~1.5 mm: small generator tweaks of the head are tolerated
    for n in fresh.names:
        assert np.allclose(shipped[n].control_points, fresh[n].control_points, atol=tol), n
    assert shipped.face.scale == pytest.approx(fresh.face.scale, rel=0.02)


def test_template_errors_name_the_field(tmp_path, mh):
    t = json.loads(resource_path("muscle_template.json").read_text())
    t["muscles"][0]["points"][0]["at"] = {"no_such_landmark": 1.0}
    p = tmp_path / "t.json"
    p.write_text(json.dumps(t))
    with pytest.raises(FileFormatError, match="unknown landmark 'no_such_landmark'"):
        place_muscles(mh, load_template(p))
    t["format"] = "x"
    p.write_text(json.dumps(t))
    with pytest.raises(FileFormatError, match="format"):
        load_template(p)


def test_missing_landmarks_is_a_clear_error(mh):
    bare = FaceMesh(mh.vertices, mh.faces, dict(mh.groups), name="bare")
    with pytest.raises(FileFormatError, match="missing landmarks"):
        place_muscles(bare)
