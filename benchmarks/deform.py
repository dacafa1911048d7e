"""Per-frame deformation cost: NURBS muscle set vs a dense linear blendshape rig (issue 3).

Run: OMP_NUM_THREADS=1 python benchmarks/deform.py [--repeat N]

On the built-in head and on the same head subdivided (midpoint, 1 -> 4 triangles, twice) to more
than 300,000 vertices, it times

* ``MuscleSet.deform(activations, out=buf)`` with all 22 muscles active (and again with the jaw
  and lip-seal controls also active), and
* the industry baseline for the same job, a dense linear blendshape rig with 22 targets:
  ``neutral + weights @ deltas`` (numpy, deltas ``(22, 3n)`` float64, the 22 single-muscle
  displacements as targets, output into a preallocated buffer),

in the same run, and prints the median times and the ratio muscles / blendshapes (goal <= 1).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def subdivide(vertices: np.ndarray, faces: np.ndarray, groups: dict) -> tuple:
    """Midpoint subdivision (each triangle -> 4). Returns (vertices, faces, groups) with the
    face groups carried to the child faces."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e.sort(axis=1)
    uniq, inv = np.unique(e, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    n = len(vertices)
    mid = n + inv.reshape(3, -1).T  # (m, 3): midpoints of edges 01, 12, 20
    v2 = np.concatenate([vertices, (vertices[uniq[:, 0]] + vertices[uniq[:, 1]]) / 2])
    a, b, c = faces.T
    ab, bc, ca = mid.T
    f2 = np.concatenate(
        [
            np.stack([a, ab, ca], 1),
            np.stack([ab, b, bc], 1),
            np.stack([ca, bc, c], 1),
            np.stack([ab, bc, ca], 1),
        ]
    )
    m = len(faces)
    g2 = {k: np.concatenate([g + i * m for i in range(4)]) for k, g in groups.items()}
    return v2, f2, g2


def median_time(fn, repeat: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def bench(label: str, vertices, skin, ms, repeat: int) -> None:
    ms.bind(vertices=vertices, skin=skin)
    n = len(vertices)
    muscles = [m.name for m in ms.muscles]
    acts22 = {k: 0.5 for k in muscles}
    acts_all = {k: 0.5 for k in ms.names}
    buf = np.empty((n, 3))
    ms.deform(acts_all, out=buf)  # precompute
    deltas = np.stack([ms.displacements({k: 1.0}).reshape(-1) for k in muscles])  # (22, 3n)
    neutral = vertices.reshape(-1).copy()
    w = np.full(len(muscles), 0.5)
    res = np.empty(3 * n)

    def blend():
        np.matmul(w, deltas, out=res)
        np.add(res, neutral, out=res)

    t_bs = median_time(blend, repeat)
    t_m22 = median_time(lambda: ms.deform(acts22, out=buf), repeat)
    t_all = median_time(lambda: ms.deform(acts_all, out=buf), repeat)
    touched = sum(len(ms._bound[k].idx) for k in ms.names)
    print(f"{label}: {n:,} vertices, {touched:,} influenced vertex entries over {len(ms)} controls")
    print(f"  blendshapes (22 dense targets)        {t_bs * 1e3:8.2f} ms")
    print(
        f"  muscles (22 muscles)                  {t_m22 * 1e3:8.2f} ms   ratio {t_m22 / t_bs:5.2f}"
    )
    print(
        f"  muscles (22 + jaw + lip seal)         {t_all * 1e3:8.2f} ms   ratio {t_all / t_bs:5.2f}"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=30)
    args = ap.parse_args(argv)
    from nurbsface.core.head import load_default_head
    from nurbsface.core.placement import default_muscle_set

    print(f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}")
    mesh = load_default_head()
    ms = default_muscle_set(mesh)
    skin = mesh.group_vertices("skin")
    bench("built-in head", mesh.vertices, skin, ms, args.repeat)
    v, f, g = mesh.vertices, mesh.faces, mesh.groups
    while len(v) < 300_000:
        v, f, g = subdivide(v, f, g)
    skin2 = np.unique(f[g["skin"]].reshape(-1))
    bench("built-in head subdivided", v, skin2, ms, max(5, args.repeat // 3))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
