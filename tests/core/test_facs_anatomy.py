"""Expressions move the landmarks the way faces move, on the built-in head and the MakeHuman head.

Displacements are measured in the face frame (x subject's left, y up, z out of the face) in units
of the face size S (eye line to mouth height, ~70 mm), so one threshold serves both heads.
"""

from __future__ import annotations

import numpy as np
import pytest

from nurbsface.core.facs import EXPRESSION_NAMES, load_facs
from nurbsface.core.mesh import load_mesh
from nurbsface.core.placement import default_muscle_set, place_muscles
from tests.conftest import TEST_DATA, shared_file

FACS = load_facs()


class Head:
    def __init__(self, mesh, ms):
        self.mesh, self.ms = mesh, ms
        self.fc = ms.face
        self.S = ms.face.scale
        self.q0 = self.fc.to_local(mesh.vertices) / self.S
        self.lm = mesh.landmarks
        self._cache = {}

    def pose(self, expr):
        if expr not in self._cache:
            v = self.ms.deform(FACS.expression(expr, self.ms.names))
            self._cache[expr] = self.fc.to_local(v) / self.S
        return self._cache[expr]

    def d(self, expr, name):
        """Displacement (3,) of a landmark, face frame, units of S."""
        i = self.lm[name]
        return self.pose(expr)[i] - self.q0[i]

    def gap(self, q, a="upper_lip_bottom", b="lower_lip_top"):
        return q[self.lm[a], 1] - q[self.lm[b], 1]

    def brow_distance(self, q):
        return q[self.lm["brow_inner_l"], 0] - q[self.lm["brow_inner_r"], 0]


@pytest.fixture(scope="module")
def builtin():
    from nurbsface.core.head import load_default_head

    m = load_default_head()
    return Head(m, default_muscle_set(m))


@pytest.fixture(scope="module")
def makehuman():
    m = load_mesh(
        shared_file("meshes/makehuman_head.obj"), TEST_DATA / "makehuman_head.landmarks.json"
    )
    return Head(m, place_muscles(m))


@pytest.fixture(params=["builtin", "makehuman"])
def head(request):
    return request.getfixturevalue(request.param)


def test_set_has_the_22_muscles_and_controls(builtin):
    ms = builtin.ms
    assert len(ms.muscles) == 22
    for n in (
        "zygomaticus_major_l",
        "zygomaticus_major_r",
        "depressor_anguli_oris_l",
        "mentalis",
        "orbicularis_oris",
        "frontalis_medial_r",
        "corrugator_supercilii_l",
        "levator_labii_superioris_l",
        "risorius_r",
        "jaw",
        "lip_seal",
    ):
        assert n in ms
    for au in (
        "1",
        "2",
        "4",
        "6",
        "7",
        "9",
        "10",
        "12",
        "15",
        "16",
        "17",
        "18",
        "20",
        "22",
        "23",
        "24",
        "25",
        "26",
        "27",
    ):
        acts = FACS.activations({au: 1.0}, known=ms.names)
        assert acts and max(acts.values()) > 0, au
        assert np.abs(ms.displacements(acts)).max() > 0.005 * builtin.S, au


def test_neutral_leaves_the_mesh_exactly_unchanged(head):
    v = head.ms.deform({})
    assert np.array_equal(v, head.mesh.vertices)
    assert np.array_equal(head.ms.deform({n: 0.0 for n in head.ms.names}), head.mesh.vertices)


def test_happiness_raises_corners_and_pulls_them_back_and_out(head):
    for side, sx in (("l", 1), ("r", -1)):
        d = head.d("happiness", f"mouth_corner_{side}")
        assert d[1] > 0.05, d  # up
        assert sx * d[0] > 0.04, d  # out
        assert d[2] < 0.0, d  # back


def test_sadness_lowers_corners_and_raises_inner_brows(head):
    for side in "lr":
        assert head.d("sadness", f"mouth_corner_{side}")[1] < -0.05
        assert head.d("sadness", f"brow_inner_{side}")[1] > 0.05


def test_surprise_raises_brows_and_opens_the_mouth(head):
    for side in "lr":
        assert head.d("surprise", f"brow_inner_{side}")[1] > 0.08
        assert head.d("surprise", f"brow_outer_{side}")[1] > 0.08
    assert head.gap(head.pose("surprise")) - head.gap(head.q0) > 0.1  # about 7 mm or more


def test_anger_lowers_and_draws_together_the_inner_brows(head):
    for side in "lr":
        assert head.d("anger", f"brow_inner_{side}")[1] < -0.03
    assert head.brow_distance(head.pose("anger")) < head.brow_distance(head.q0) - 0.06


def test_disgust_raises_the_upper_lip(head):
    assert head.d("disgust", "upper_lip_top")[1] > 0.08
    assert head.d("disgust", "upper_lip_bottom")[1] > 0.0


def test_fear_raises_and_draws_together_brows_and_stretches_the_mouth(head):
    q = head.pose("fear")
    for side in "lr":
        assert head.d("fear", f"brow_inner_{side}")[1] > 0.05
        assert head.d("fear", f"brow_outer_{side}")[1] > 0.05
    assert head.brow_distance(q) < head.brow_distance(head.q0) - 0.04
    width = q[head.lm["mouth_corner_l"], 0] - q[head.lm["mouth_corner_r"], 0]
    width0 = head.q0[head.lm["mouth_corner_l"], 0] - head.q0[head.lm["mouth_corner_r"], 0]
    assert width > width0 + 0.04
    assert head.gap(q) > head.gap(head.q0) + 0.05


def test_close_mouth_shuts_the_lips_without_crossing(head):
    q = head.pose("close mouth")
    g0 = head.gap(head.q0)
    g = head.gap(q)
    assert g0 > 0
    assert -1e-4 <= g < 0.05 * g0 + 1e-4  # shut, and the upper lip edge is not below the lower
    # along the whole slit: upper-lip front vertices stay above lower-lip front vertices
    fc = head.fc
    lw = fc.lower_weight(head.mesh.vertices, fc.lip_gap, 0.3 * head.S)
    m = head.q0[head.lm["upper_lip_bottom"]]
    half = head.q0[head.lm["mouth_corner_l"], 0]
    near = (
        (np.abs(head.q0[:, 0]) < 0.7 * half)
        & (np.abs(head.q0[:, 1] - m[1]) < 0.1)
        & (head.q0[:, 2] > m[2] - 0.06)
    )
    up = near & (lw < 0.01)
    lo = near & (lw > 0.99)
    bins = np.linspace(-0.7 * half, 0.7 * half, 8)
    checked = 0
    for a, b in zip(bins[:-1], bins[1:]):
        iu = up & (head.q0[:, 0] >= a) & (head.q0[:, 0] < b)
        il = lo & (head.q0[:, 0] >= a) & (head.q0[:, 0] < b)
        if iu.any() and il.any():
            assert q[iu, 1].min() >= q[il, 1].max() - 0.004, (a, b)
            checked += 1
    assert checked >= 4


def test_left_and_right_are_mirror_images_on_the_builtin_head(builtin):
    from nurbsface.core.head import default_head_mirror

    mir = default_head_mirror()
    for e in EXPRESSION_NAMES:
        d = builtin.pose(e) - builtin.q0
        assert np.abs(d[mir] * [-1, 1, 1] - d).max() < 2e-3, e  # 0.15 mm on a 74 mm face


def test_no_vertex_outside_a_muscles_region_moves(head):
    n = head.mesh.n_vertices
    for name in head.ms.names:
        d = head.ms.displacements({name: 1.0})
        outside = np.setdiff1d(np.arange(n), head.ms.influenced(name))
        assert np.all(d[outside] == 0.0), name
        assert np.abs(d).max() > 0, name


def test_every_expression_moves_something_and_keeps_the_eyes_still(builtin):
    eyes = builtin.mesh.group_vertices("eye_l", "eye_r")
    for e in EXPRESSION_NAMES:
        d = builtin.pose(e) - builtin.q0
        assert np.abs(d).max() > 0.03, e
        assert np.all(d[eyes] == 0.0), e
