"""Muscle math (method.md 2, 4, 5, 6, 11), the MuscleSet model, its JSON format and events."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from nurbsface.core.errors import FileFormatError
from nurbsface.core.muscles import (
    FaceInfo,
    JawControl,
    LinearMuscle,
    LipSeal,
    MuscleSet,
    SphincterMuscle,
    angular_factor,
    radial_factor,
    rodrigues,
    sphincter_factor,
    spiral_similarity,
    waters_code_displacement,
)


# ------------------------------------------------------------------ factors
def test_radial_factor_landmarks():
    rs, rf = 2.0, 5.0
    d = radial_factor([0.0, rs, rf, rf + 1e-9, 7.0], rs, rf)
    assert d[0] == pytest.approx(0.0, abs=1e-12)
    assert d[1] == pytest.approx(1.0)
    assert d[2] == pytest.approx(0.0, abs=1e-12)
    assert d[3] == 0.0 and d[4] == 0.0
    mid = radial_factor([1.0, 3.5], rs, rf)
    assert mid[0] == pytest.approx(math.cos(0.5 * math.pi / 2))
    assert mid[1] == pytest.approx(math.cos(0.5 * math.pi / 2))


def test_angular_factor_landmarks():
    om = math.radians(40)
    r = angular_factor([0.0, om / 2, om, om + 1e-6], om)
    assert r[0] == pytest.approx(1.0)
    assert r[1] == pytest.approx(math.cos(math.pi / 4))
    assert r[2] == pytest.approx(0.0, abs=1e-12)
    assert r[3] == 0.0


def test_sphincter_factor():
    assert sphincter_factor(0.0, 1.0, 0.0, 2.0) == pytest.approx(1.0)
    assert sphincter_factor(1.0, 1.0, 0.0, 2.0) == pytest.approx(0.0, abs=1e-12)
    assert sphincter_factor(0.5, 1.0, 1.0, 2.0) == pytest.approx(math.cos(math.pi / 4) ** 2)


# ------------------------------------------------------------------ spiral similarity (eqs 7-8)
def _angle(u, v):
    return math.acos(np.clip(u @ v / np.linalg.norm(u) / np.linalg.norm(v), -1, 1))


@pytest.mark.parametrize("seed", range(5))
def test_spiral_similarity_angle_rules(seed):
    rng = np.random.default_rng(seed)
    A, B, B2 = rng.normal(size=(3, 3))
    s, n, th = spiral_similarity(A, B, B2)
    # C in the plane of A, B, B'
    a, b = rng.normal(size=2)
    C = A + a * (B - A) + b * (B2 - A)
    C2 = A + s * rodrigues(n, th) @ (C - A)
    assert _angle(C - A, C2 - A) == pytest.approx(_angle(B - A, B2 - A), abs=1e-9)  # eq 7
    assert _angle(A - C, C2 - C) == pytest.approx(_angle(A - B, B2 - B), abs=1e-9)  # eq 8
    assert np.linalg.norm(C2 - A) / np.linalg.norm(C - A) == pytest.approx(s)
    # B itself maps onto B'
    assert np.allclose(A + s * rodrigues(n, th) @ (B - A), B2)


def test_collinear_contraction_is_scaling_towards_A():
    A = np.array([1.0, 2.0, 3.0])
    B = A + np.array([2.0, 0.5, -1.0])
    B2 = A + 0.6 * (B - A)
    s, n, th = spiral_similarity(A, B, B2)
    assert s == pytest.approx(0.6) and th == pytest.approx(0.0, abs=1e-9)
    C = np.array([4.0, -1.0, 0.5])
    cc = s * rodrigues(n, th) @ (C - A) + A - C
    assert np.allclose(cc, (s - 1) * (C - A))


def test_waters_code_test_vector():
    # method.md 2.2: zone 45 deg, fs 0.1, fe 4.8, val 1, P on the axis at |vb| = 2 -> dP = -0.33349 vb
    tail = np.zeros(3)
    head = np.array([4.0, 0.0, 0.0])
    p = np.array([[2.0, 0.0, 0.0]])
    dp = waters_code_displacement(p, head, tail, 0.1, 4.8, 45.0, 1.0)
    assert dp[0, 0] / p[0, 0] == pytest.approx(-0.33349, abs=2e-5)
    assert np.all(dp[0, 1:] == 0)


# ------------------------------------------------------------------ a flat synthetic "face"
def _grid(n=41, size=100.0):
    xs = np.linspace(-size / 2, size / 2, n)
    X, Y = np.meshgrid(xs, xs)
    v = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    return v


def _face():
    return FaceInfo(
        [0, 40, 0],
        np.eye(3),
        40.0,
        [0, 0.5, 0],
        [0, -0.5, 0],
        [15, 0, 0],
        [-15, 0, 0],
        [0, 15, -45],
    )


def _linear(**kw):
    args = dict(
        control_points=[[0, 40, 0], [0, 25, 0], [0, 10, 0]],
        degree=2,
        zone_angle=30,
        rs=20.0,
        rf=40.0,
        gain=3.0,
    )
    args.update(kw)
    return LinearMuscle("m", **args)


def test_linear_muscle_pulls_towards_attachment_within_its_zone():
    v = _grid()
    ms = MuscleSet([_linear()], _face()).bind(vertices=v)
    d = ms.displacements({"m": 1.0})
    idx = ms.influenced("m")
    outside = np.setdiff1d(np.arange(len(v)), idx)
    assert np.all(d[outside] == 0.0)
    A = np.array([0, 40, 0.0])
    moved = idx[np.linalg.norm(d[idx], axis=1) > 1e-9]
    # towards A (curve is straight: pure contraction) and no further than A
    cosang = np.einsum("ij,ij->i", d[moved], A - v[moved]) / (
        np.linalg.norm(d[moved], axis=1) * np.linalg.norm(A - v[moved], axis=1)
    )
    assert np.all(cosang > 0.999)
    assert np.all(np.linalg.norm(d[moved], axis=1) < np.linalg.norm(A - v[moved], axis=1))
    # region: within Rf of A and within the zone angle of the axis (pointing -y)
    ca = v[idx] - A
    assert np.all(np.linalg.norm(ca, axis=1) <= 40.0 + 1e-9)
    ang = np.degrees(np.arccos(-ca[:, 1] / np.linalg.norm(ca, axis=1)))
    assert np.all(ang <= 30.0 + 1e-9)
    # the displacement follows K R D (C - A) (s - 1) with one s for the whole muscle
    m = ms["m"]
    A_, B, B2 = m.motion(1.0)
    s = np.linalg.norm(B2 - A_) / np.linalg.norm(B - A_)
    ratio = np.linalg.norm(d[moved], axis=1) / np.linalg.norm(ca[np.isin(idx, moved)], axis=1)
    b = ms._bound["m"]
    f = b.data["f"][np.isin(b.idx, moved)]
    assert np.allclose(ratio, f * (1 - s), rtol=1e-6)


def test_neutral_is_exactly_unchanged_and_activation_is_monotone():
    v = _grid()
    ms = MuscleSet([_linear()], _face()).bind(vertices=v)
    assert np.array_equal(ms.deform({}), v)
    assert np.array_equal(ms.deform({"m": 0.0}), v)
    mags = [np.abs(ms.displacements({"m": a})).max() for a in (0.25, 0.5, 1.0)]
    assert mags[0] < mags[1] < mags[2]


def test_bad_activations_are_clear_errors():
    ms = MuscleSet([_linear()], _face()).bind(vertices=_grid())
    with pytest.raises(ValueError, match="unknown muscle 'nope'"):
        ms.deform({"nope": 0.5})
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"in \[0, 1\]"):
            ms.deform({"m": bad})


def test_fatty_tissue_bulges_out_of_the_skin():
    v = _grid()
    # middle control point lifted 8 units out of the skin (+z), its weight follows the muscle
    fat = _linear(
        control_points=[[0, 40, 0], [0, 25, 8], [0, 10, 0]], fat=[{"index": 1, "coupling": 1.0}]
    )
    lean = _linear(control_points=[[0, 40, 0], [0, 25, 8], [0, 10, 0]])
    d_fat = MuscleSet([fat], _face()).bind(vertices=v).displacements({"m": 1.0})
    d_lean = MuscleSet([lean], _face()).bind(vertices=v).displacements({"m": 1.0})
    assert d_fat[:, 2].max() > 1.0  # visible bulge
    assert d_fat[:, 2].max() > 3 * max(d_lean[:, 2].max(), 1e-3)


def test_sphincter_moves_vertices_with_their_curve_point():
    v = _grid(61, 60.0)
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    P = np.stack([15 * np.cos(ang), 8 * np.sin(ang), np.zeros(8)], axis=1)
    P[[1, 3, 5, 7], 2] = 6.0  # the four diagonal points in front of the lips are driven
    sph = SphincterMuscle("oo", P, current=[1, 3, 5, 7], gains=[3.0] * 4, ra=6.0, rb=20.0)
    ms = MuscleSet([sph], _face()).bind(vertices=v)
    d = ms.displacements({"oo": 1.0})
    idx = ms.influenced("oo")
    assert np.all(d[np.setdiff1d(np.arange(len(v)), idx)] == 0)
    corner = np.argmin(np.linalg.norm(v - [14, 0, 0], axis=1))
    top = np.argmin(np.linalg.norm(v - [0, 7, 0], axis=1))
    assert d[corner, 0] < -0.3  # corner pulled towards the middle (mouth narrows)
    assert d[top, 2] > 0.5  # lip pushed forward (pucker)
    # left/right symmetric
    mirror = np.argmin(np.linalg.norm(v - v[corner] * [-1, 1, 1], axis=1))
    assert d[mirror, 0] == pytest.approx(-d[corner, 0], abs=1e-9)


def test_jaw_rotates_lower_face_only():
    v = _grid()
    v[:, 2] = 0.0
    jaw = JawControl(max_angle=20.0)
    ms = MuscleSet([jaw], _face()).bind(vertices=v)
    d = ms.displacements({"jaw": 1.0})
    chin = np.argmin(np.linalg.norm(v - [0, -30, 0], axis=1))
    lip_top = np.argmin(np.linalg.norm(v - [0, 2.5, 0], axis=1))
    assert d[chin, 1] < -5.0  # chin down
    assert np.linalg.norm(d[lip_top]) < 1e-9  # upper lip stays
    # the lower lip rotates rigidly about the pivot: distance to the pivot is kept
    piv = np.array([0, 15, -45.0])
    assert np.linalg.norm(v[chin] + d[chin] - piv) == pytest.approx(np.linalg.norm(v[chin] - piv))


def test_lip_seal_closes_without_crossing():
    # two lips: rows just above and below y = 0, gap 1
    xs = np.linspace(-10, 10, 21)
    ys = np.concatenate([np.linspace(0.5, 8, 16), -np.linspace(0.5, 8, 16)])
    X, Y = np.meshgrid(xs, ys)
    v = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    ms = MuscleSet([LipSeal(band=0.2)], _face()).bind(vertices=v)
    for a in (0.3, 0.7, 1.0):
        y = ms.deform({"lip_seal": a})[:, 1].reshape(len(ys), len(xs))
        up, lo = y[:16], y[16:]
        assert np.all(np.diff(up, axis=0) > 0) and np.all(np.diff(lo, axis=0) < 0)  # order kept
        assert np.all(up[0] >= lo[0] - 1e-12)  # no crossing
    mid = len(xs) // 2
    assert y[0, mid] - y[16, mid] < 0.02  # closed at a = 1


# ------------------------------------------------------------------ data and events
def _set():
    P = np.array(
        [
            [15, 0, 0],
            [10, 6, 0],
            [0, 8, 3],
            [-10, 6, 0],
            [-15, 0, 0],
            [-10, -6, 0],
            [0, -8, 3],
            [10, -6, 0],
        ],
        float,
    )
    return MuscleSet(
        [
            _linear(fat=[{"index": 1, "coupling": 0.5}]),
            SphincterMuscle("oo", P, [2, 6], [2.0, 2.0], ra=5.0, rb=12.0),
            JawControl(rigid_groups=["teeth"]),
            LipSeal(),
        ],
        _face(),
    )


def test_json_round_trip(tmp_path):
    ms = _set()
    p = ms.save(tmp_path / "m.json")
    back = MuscleSet.load(p)
    assert back.to_dict() == ms.to_dict()
    v = _grid()
    acts = {"m": 0.7, "oo": 0.4, "jaw": 0.3, "lip_seal": 0.5}
    assert np.array_equal(back.bind(vertices=v).deform(acts), ms.bind(vertices=v).deform(acts))


@pytest.mark.parametrize(
    "path,value,field",
    [
        (("format",), "other", "format"),
        (("version",), 2, "version"),
        (("muscles", 0, "rf"), "far", "muscles.m.rf"),
        (("muscles", 0, "degree"), 7, "muscles.m.degree"),
        (("muscles", 0, "control_points"), [[0, 0, 0]], "muscles.m.control_points"),
        (("muscles", 0, "current"), 9, "muscles.m.current"),
        (("muscles", 1, "gains"), [1.0], "muscles.oo.gains"),
        (("muscles", 1, "type"), "spring", "muscles[1].type"),
        (("face", "scale"), -1, "face.scale"),
        (("muscles", 0, "rs"), 80.0, "muscles.m.rf"),
    ],
)
def test_bad_fields_give_file_format_error(tmp_path, path, value, field):
    d = _set().to_dict()
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(FileFormatError) as ei:
        MuscleSet.load(p)
    assert ei.value.field == field
    assert str(p) in str(ei.value)


def test_not_json_and_missing_file(tmp_path):
    p = tmp_path / "x.json"
    p.write_text("{nope")
    with pytest.raises(FileFormatError, match="not valid JSON"):
        MuscleSet.load(p)
    with pytest.raises(FileFormatError, match="no such file"):
        MuscleSet.load(tmp_path / "missing.json")


def test_edits_emit_events_and_refresh_lazily():
    v = _grid()
    ms = _set().bind(vertices=v)
    before = ms.displacements({"m": 1.0}).copy()
    seen = []
    ms.changed.connect(lambda name, fld: seen.append((name, fld)))
    old = ms.set_control_point("m", 0, [0, 45, 0])
    assert np.allclose(old, [0, 40, 0])
    assert seen == [("m", "control_points")]
    after = ms.displacements({"m": 1.0})
    assert not np.allclose(before, after)
    assert ms.set_param("m", "K", 0.5) == 1.0
    assert ms.get_param("m", "K") == 0.5
    assert seen[-1] == ("m", "K")
    half = ms.displacements({"m": 1.0})
    assert np.allclose(half, 0.5 * after)
    with pytest.raises(ValueError):
        ms.set_param("m", "rs", 1e6)  # rs must stay < rf: rejected, old value kept
    assert ms.get_param("m", "rs") == 20.0
    # undo-style restore gives the original result back exactly
    ms.set_control_point("m", 0, old)
    ms.set_param("m", "K", 1.0)
    assert np.array_equal(ms.displacements({"m": 1.0}), before)


def test_batched_frame_equals_muscle_by_muscle_sum():
    v = _grid()
    ms = MuscleSet(
        [
            _linear(),
            LinearMuscle(
                "m2",
                [[10, 40, 0], [12, 20, 4], [15, 5, 0], [16, 0, 0]],
                degree=3,
                zone_angle=40,
                rs=15.0,
                rf=45.0,
                gain=2.0,
                fat=[{"index": 1, "coupling": 0.7}],
            ),
            JawControl(),
            LipSeal(),
        ],
        _face(),
    ).bind(vertices=v)
    acts = {"m": 0.6, "m2": 0.9, "jaw": 0.4, "lip_seal": 0.5}
    total = ms.displacements(acts)
    ref = np.zeros_like(v)
    for name in ("m", "m2", "jaw"):
        ms[name]._apply(ms._bound[name], acts[name], ref)
    seal = ms["lip_seal"]
    seal._face, seal._base = ms.face, None
    seal._apply(ms._bound["lip_seal"], acts["lip_seal"], ref)
    assert np.allclose(total, ref, atol=1e-12)
    assert np.allclose(ms.deform(acts), v + total, atol=1e-12)
