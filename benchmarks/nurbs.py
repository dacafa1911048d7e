"""Time to evaluate 10,000 parameters on a degree-3 NURBS curve: nurbsface vs geomdl, same run.

    python benchmarks/nurbs.py

Prints the median of several repeats for each, and the ratio geomdl / nurbsface (how many times
faster the project's evaluator is). Two figures for nurbsface: a cold evaluation (basis matrix
computed) and the per-frame case (basis cached, only the weights changed).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from nurbsface.core.nurbs import NurbsCurve


def best_of(fn, repeats=7):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main() -> None:
    from geomdl import NURBS

    rng = np.random.default_rng(0)
    n, p, m = 8, 3, 10_000
    pts = rng.normal(size=(n, 3)) * 20
    w = rng.uniform(0.5, 2.0, n)
    u = np.linspace(0, 1, m)

    curve = NurbsCurve(pts, w, degree=p)
    ref = NURBS.Curve()
    ref.degree = p
    ref.ctrlpts = pts.tolist()
    ref.weights = w.tolist()
    ref.knotvector = curve.knots.tolist()
    ulist = u.tolist()

    ours = np.asarray(curve.evaluate(u))
    theirs = np.asarray(ref.evaluate_list(ulist))
    err = float(np.abs(ours - theirs).max())

    def cold():
        NurbsCurve(pts, w, degree=p).evaluate(u)

    w2 = w.copy()

    def warm():
        w2[3] += 1e-3
        curve.with_weights(w2).evaluate(u)

    t_geomdl = best_of(lambda: ref.evaluate_list(ulist), repeats=3)
    t_cold = best_of(cold)
    t_warm = best_of(warm, repeats=21)
    print(f"NURBS evaluation, degree {p}, {n} control points, {m:,} parameters (median of repeats)")
    print(f"  geomdl (baseline)          {t_geomdl * 1e3:9.2f} ms")
    print(
        f"  nurbsface, basis computed  {t_cold * 1e3:9.2f} ms   ratio geomdl/nurbsface = {t_geomdl / t_cold:7.1f}x"
    )
    print(
        f"  nurbsface, basis cached    {t_warm * 1e3:9.2f} ms   ratio geomdl/nurbsface = {t_geomdl / t_warm:7.1f}x"
    )
    print(f"  max |difference| = {err:.1e}")


if __name__ == "__main__":
    main()
