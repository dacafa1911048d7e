"""Mesh loading: real OBJ with quads and groups, other formats, bad files, landmarks files."""

import json

import numpy as np
import pytest

from nurbsface.core.errors import FileFormatError
from nurbsface.core.mesh import (
    LANDMARK_NAMES,
    FaceMesh,
    load_landmarks,
    load_mesh,
    save_landmarks,
)
from tests.conftest import TEST_DATA


def test_makehuman_obj_quads_and_groups(makehuman_obj):
    m = load_mesh(makehuman_obj)
    assert m.n_vertices == 4727
    # every quad becomes two triangles
    n_quads = sum(1 for line in makehuman_obj.read_text().splitlines() if line.startswith("f "))
    assert m.n_faces == 2 * n_quads
    assert {"body", "helper-l-eye", "helper-r-eye", "helper-tongue"} <= set(m.groups)
    assert sum(len(g) for g in m.groups.values()) == m.n_faces
    # face looks toward +z: the nose (front-most) is near the midline
    i = int(np.argmax(m.vertices[m.group_vertices("body")][:, 2]))
    assert abs(m.vertices[m.group_vertices("body")][i, 0]) < 0.05


def test_makehuman_landmarks_file(makehuman_obj):
    p = TEST_DATA / "makehuman_head.landmarks.json"
    if not p.exists():
        pytest.skip("landmarks file for the MakeHuman head not made yet")
    m = load_mesh(makehuman_obj, p)
    assert set(LANDMARK_NAMES) <= set(m.landmarks)
    v = m.landmark_points()
    assert v["mouth_corner_l"][0] > 0 > v["mouth_corner_r"][0]
    assert v["forehead"][1] > v["nose_tip"][1] > v["upper_lip_top"][1] > v["chin"][1]


def _write_obj(path, verts, faces):
    lines = [f"v {x} {y} {z}" for x, y, z in verts] + [
        "f " + " ".join(str(i + 1) for i in f) for f in faces
    ]
    path.write_text("\n".join(lines) + "\n")


def test_obj_with_nan_is_clear_error(tmp_path):
    p = tmp_path / "nan.obj"
    _write_obj(p, [(0, 0, 0), (1, 0, 0), ("nan", 1, 0)], [(0, 1, 2)])
    with pytest.raises(FileFormatError, match=r"nan\.obj.*NaN"):
        load_mesh(p)


def test_obj_with_bad_index_is_clear_error(tmp_path):
    p = tmp_path / "bad.obj"
    _write_obj(p, [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 7)])
    with pytest.raises(FileFormatError, match=r"bad\.obj.*face 0"):
        load_mesh(p)


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".glb"])
def test_garbage_files_give_one_clear_error(tmp_path, suffix):
    p = tmp_path / f"junk{suffix}"
    p.write_bytes(b"\x00\x01this is not a mesh\xff" * 10)
    with pytest.raises(FileFormatError) as ei:
        load_mesh(p)
    assert str(p) in str(ei.value)


def test_missing_and_unknown_format(tmp_path):
    with pytest.raises(FileFormatError, match="no such file"):
        load_mesh(tmp_path / "nope.obj")
    (tmp_path / "x.fbx").write_text("x")
    with pytest.raises(FileFormatError, match="unknown mesh format"):
        load_mesh(tmp_path / "x.fbx")


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".glb"])
def test_other_formats_round_trip(tmp_path, suffix):
    trimesh = pytest.importorskip("trimesh")
    tm = trimesh.creation.icosphere(subdivisions=2, radius=50.0)
    p = tmp_path / f"sphere{suffix}"
    tm.export(p)
    m = load_mesh(p)
    assert m.n_faces == len(tm.faces)
    # STL stores triangle soup; positions of the faces' corners agree
    np.testing.assert_allclose(
        np.sort(m.vertices[m.faces].reshape(-1, 3), axis=0),
        np.sort(tm.vertices[tm.faces].reshape(-1, 3), axis=0),
        atol=1e-3,
    )


def test_landmarks_round_trip_and_validation(tmp_path):
    lm = {n: i for i, n in enumerate(LANDMARK_NAMES)}
    p = tmp_path / "lm.json"
    save_landmarks(p, lm)
    assert load_landmarks(p, n_vertices=100) == lm
    data = json.loads(p.read_text())
    data["landmarks"]["chin"] = 500
    p.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match=r"landmarks\.chin.*out of range"):
        load_landmarks(p, n_vertices=100)
    data["landmarks"]["chin"] = "x"
    p.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match="landmarks.chin"):
        load_landmarks(p)
    data["version"] = 7
    p.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match="version"):
        load_landmarks(p)
    p.write_text("{not json")
    with pytest.raises(FileFormatError, match="not valid JSON"):
        load_landmarks(p)


def test_facemesh_normals_point_outward():
    trimesh = pytest.importorskip("trimesh")
    tm = trimesh.creation.icosphere(subdivisions=2)
    m = FaceMesh(tm.vertices, tm.faces)
    n = m.vertex_normals()
    assert np.all(np.einsum("ij,ij->i", n, m.vertices) > 0)
