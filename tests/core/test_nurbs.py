"""NURBS engine against an independent oracle (geomdl) and the properties of method.md 1 and 11."""

import numpy as np
import pytest

from nurbsface.core.nurbs import NurbsCurve, basis_matrix, clamped_knots

geomdl = pytest.importorskip("geomdl")
from geomdl import NURBS  # noqa: E402


def random_knots(rng, n, p):
    """Clamped knot vector with random non-uniform interior knots (some repeated)."""
    n_int = n - p - 1
    interior = np.sort(rng.uniform(0.02, 0.98, n_int))
    if n_int >= 2 and rng.random() < 0.3:  # a double knot now and then
        interior[1] = interior[0]
    return np.concatenate([np.zeros(p + 1), interior, np.ones(p + 1)])


def geomdl_curve(pts, w, p, knots):
    c = NURBS.Curve()
    c.degree = p
    c.ctrlpts = pts.tolist()
    c.weights = w.tolist()
    c.knotvector = knots.tolist()
    return c


def test_against_geomdl_200_random_curves():
    rng = np.random.default_rng(1234)
    worst = 0.0
    worst_d = 0.0
    for _trial in range(240):
        p = int(rng.integers(1, 5))  # degree 1..4
        n = int(rng.integers(p + 1, p + 8))
        pts = rng.normal(size=(n, 3)) * 30
        w = rng.uniform(0.2, 4.0, n)
        knots = random_knots(rng, n, p)
        u = np.concatenate([[0.0, 1.0], rng.uniform(0, 1, 25)])
        ours = NurbsCurve(pts, w, degree=p, knots=knots)
        ref = geomdl_curve(pts, w, p, knots)
        got = ours.evaluate(u)
        exp = np.array(ref.evaluate_list(u.tolist()))
        worst = max(worst, float(np.abs(got - exp).max()))
        # first derivative (geomdl: derivatives(u, order)[1]); skip parameters on a knot,
        # where a double knot makes the derivative one-sided
        d = ours.derivative(u, 1)
        for j, uj in enumerate(u[2:], start=2):
            if np.min(np.abs(knots - uj)) < 1e-6:
                continue
            dref = np.array(ref.derivatives(float(uj), order=1)[1])
            worst_d = max(worst_d, float(np.abs(d[j] - dref).max() / (1 + np.abs(dref).max())))
    print(
        f"max |ours - geomdl| over 240 curves: {worst:.2e} (points), {worst_d:.2e} (rel. derivative)"
    )
    assert worst < 1e-9
    assert worst_d < 1e-9


@pytest.mark.parametrize("p", [1, 2, 3, 4, 5])
def test_partition_of_unity_and_nonnegativity(p):
    rng = np.random.default_rng(p)
    n = p + 4
    knots = random_knots(rng, n, p)
    u = np.linspace(0, 1, 501)
    b = basis_matrix(knots, p, u)
    assert b.shape == (501, n)
    np.testing.assert_allclose(b.sum(axis=1), 1.0, atol=1e-12)
    assert b.min() >= -1e-15


def test_endpoint_interpolation_open():
    rng = np.random.default_rng(5)
    for p in range(1, 6):
        pts = rng.normal(size=(p + 3, 3))
        c = NurbsCurve(pts, rng.uniform(0.5, 2, p + 3), degree=p)
        e = c.evaluate([0.0, 1.0])
        np.testing.assert_allclose(e[0], pts[0], atol=1e-12)
        np.testing.assert_allclose(e[1], pts[-1], atol=1e-12)


def test_unit_weights_equal_bspline():
    rng = np.random.default_rng(6)
    pts = rng.normal(size=(6, 3))
    u = np.linspace(0, 1, 50)
    c = NurbsCurve(pts, degree=3)
    b = basis_matrix(clamped_knots(6, 3), 3, u)
    np.testing.assert_allclose(c.evaluate(u), b @ pts, atol=1e-13)


def test_weight_change_moves_points_on_straight_lines_towards_control_point():
    rng = np.random.default_rng(7)
    pts = rng.normal(size=(5, 3)) * 10
    c0 = NurbsCurve(pts, degree=3)
    u = np.linspace(0, 1, 41)[1:-1]
    k = 2
    traj = []
    for wk in [0.2, 0.5, 1.0, 2.0, 5.0, 20.0]:
        w = np.ones(5)
        w[k] = wk
        traj.append(c0.with_weights(w).evaluate(u))
    traj = np.array(traj)  # (n_w, n_u, 3)
    for j in range(len(u)):
        d0 = pts[k] - traj[0, j]
        for t in traj[1:, j]:
            r = np.linalg.norm(np.cross(t - traj[0, j], d0)) / (np.linalg.norm(d0) ** 2)
            assert r < 1e-12
        # increasing weight moves towards P_k
        dist = np.linalg.norm(traj[:, j] - pts[k], axis=1)
        assert np.all(np.diff(dist) <= 1e-12)


def test_weight_derivative_matches_finite_difference():
    rng = np.random.default_rng(8)
    pts = rng.normal(size=(5, 3))
    w = rng.uniform(0.5, 2.0, 5)
    c = NurbsCurve(pts, w, degree=3)
    u = np.linspace(0, 1, 17)
    for k in range(5):
        h = 1e-6
        wp, wm = w.copy(), w.copy()
        wp[k] += h
        wm[k] -= h
        fd = (c.with_weights(wp).evaluate(u) - c.with_weights(wm).evaluate(u)) / (2 * h)
        np.testing.assert_allclose(c.weight_derivative(u, k), fd, atol=1e-7)


def test_second_derivative_matches_finite_difference():
    rng = np.random.default_rng(9)
    pts = rng.normal(size=(6, 3))
    c = NurbsCurve(pts, rng.uniform(0.5, 2.0, 6), degree=4)
    u = np.linspace(0.05, 0.95, 11)
    h = 1e-4
    fd = (c.derivative(u + h, 1) - c.derivative(u - h, 1)) / (2 * h)
    np.testing.assert_allclose(c.derivative(u, 2), fd, rtol=1e-5, atol=1e-5)


def test_migfem_weight_example():
    """method.md 11: knots [0 0 0 1 1 1], weights (1, 1, 2) give W(u) = 1 + u^2."""
    c = NurbsCurve([[0, 0, 0], [1, 0, 0], [1, 1, 0]], [1, 1, 2], degree=2)
    u = np.linspace(0, 1, 9)
    b = c.basis(u)
    np.testing.assert_allclose(b @ c.weights, 1 + u**2, atol=1e-14)


def test_closed_curve_is_periodic_and_smooth():
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    pts = np.stack([np.cos(ang) * 20, np.sin(ang) * 10, np.zeros(8)], axis=1)
    c = NurbsCurve(pts, degree=3, closed=True)
    e = c.evaluate([0.0, 1.0])
    np.testing.assert_allclose(e[0], e[1], atol=1e-12)
    d = c.derivative([0.0, 1.0 - 1e-12], 1)
    np.testing.assert_allclose(d[0], d[1], atol=1e-6)
    np.testing.assert_allclose(c.basis(np.linspace(0, 1, 100)).sum(axis=1), 1.0, atol=1e-12)
    # symmetric polygon -> curve stays inside the polygon's bounding box
    s = c.sample(200)
    assert np.abs(s[:, 0]).max() <= 20 and np.abs(s[:, 1]).max() <= 10


def test_closed_curve_weight_pulls_towards_point():
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    pts = np.stack([np.cos(ang) * 20, np.sin(ang) * 10, np.zeros(8)], axis=1)
    c = NurbsCurve(pts, degree=3, closed=True)
    w = np.ones(8)
    w[0] = 4.0
    before, after = c.sample(64), c.with_weights(w).sample(64)
    # nearest sample to P_0 got closer
    j = np.argmin(np.linalg.norm(before - pts[0], axis=1))
    assert np.linalg.norm(after[j] - pts[0]) < np.linalg.norm(before[j] - pts[0])
    # and weight 0 affects the wrapped copies too (points near u=1 move)
    assert np.linalg.norm(after[-1] - before[-1]) > 1e-6


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        (dict(weights=[1, 0, 1, 1]), "weights"),
        (dict(weights=[1, -2, 1, 1]), "weights"),
        (dict(degree=0), "degree"),
        (dict(degree=6), "degree"),
        (dict(degree=4), "control points"),
        (dict(knots=[0, 0, 0, 0, 1, 1, 1]), "knot"),
        (dict(knots=[0, 0, 0, 0, 1, 0.5, 1, 1]), "non-decreasing"),
    ],
)
def test_bad_arguments_are_clear_value_errors(kwargs, msg):
    pts = np.zeros((4, 3)) + np.arange(4)[:, None]
    with pytest.raises(ValueError, match=msg):
        NurbsCurve(pts, **kwargs)


def test_parameters_outside_unit_interval_rejected():
    c = NurbsCurve(np.eye(3), degree=2)
    with pytest.raises(ValueError):
        c.evaluate([1.5])


def test_nonuniform_domain_is_normalised():
    """Knots on [2, 7] are accepted; u in [0, 1] maps onto that domain."""
    pts = np.random.default_rng(3).normal(size=(5, 3))
    k01 = np.array([0, 0, 0, 0, 0.4, 1, 1, 1, 1.0])
    c1 = NurbsCurve(pts, degree=3, knots=k01)
    c2 = NurbsCurve(pts, degree=3, knots=2 + 5 * k01)
    u = np.linspace(0, 1, 13)
    np.testing.assert_allclose(c1.evaluate(u), c2.evaluate(u), atol=1e-12)
    np.testing.assert_allclose(c1.derivative(u), c2.derivative(u), atol=1e-9)
