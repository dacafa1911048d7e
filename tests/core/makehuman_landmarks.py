"""Landmarks of the MakeHuman head (shared/data/meshes/makehuman_head.obj) picked by rule.

Run ``python -m tests.core.makehuman_landmarks`` to rewrite tests/data/makehuman_head.landmarks.json;
tests/core/test_placement.py checks that the file still equals what these rules pick.

Rules (units of the mesh: decimetres; y up, face toward +z, subject's left = +x); only ``body``
vertices are candidates, using the mesh's quads (the OBJ is all quads):
* midline profile = body vertices with x == 0; nose_tip = the midline vertex of greatest z;
* upper_lip_bottom = end of the walk down the midline quad edges from the nose tip (always to the
  lowest neighbour below); lower_lip_top = the midline vertex nearest to it that is not on that walk
  and lies below it;
* mouth corners = the +-x extremes of the quad edge loop through upper_lip_bottom (the lip line);
* upper_lip_top / lower_lip_bottom = the sharpest turn (vermilion border) of the midline profile
  between subnasale (least z between nose tip and lips) and the lip, resp. between the lower lip
  and the labiomental fold (least z below the lower lip); chin = greatest z below the fold;
* eye corners = the body vertices within 1.1 eyeball radii of the eyeball centre in its front half
  with the least / greatest |x|;
* brows: the front-most body vertex near the vertical line at x of the eye corner, at
  y = eye centre + 0.55 (inner) / 0.45 (outer) eye widths; forehead: midline at y = eye centre +
  1.3 eye widths.
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "tests" / "data" / "makehuman_head.landmarks.json"


def _read(path):
    verts, grp = [], None
    groups = collections.defaultdict(list)
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith(("g ", "o ")):
            grp = line.split(None, 1)[1].strip()
        elif line.startswith("f "):
            q = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
            groups[grp].append(q)
    return np.array(verts), groups


def _edge_loop(quads, a, b, maxn=400):
    nb = collections.defaultdict(set)
    faces_of = collections.defaultdict(list)
    for qi, q in enumerate(quads):
        for i in range(len(q)):
            nb[q[i]].add(q[(i + 1) % len(q)])
            nb[q[(i + 1) % len(q)]].add(q[i])
            faces_of[q[i]].append(qi)
    loop = [a, b]
    while len(loop) < maxn:
        prev, cur = loop[-2], loop[-1]
        if len(nb[cur]) != 4:
            break
        adj = {x for qi in faces_of[cur] if prev in quads[qi] for x in quads[qi]}
        cand = [x for x in nb[cur] if x not in adj]
        if len(cand) != 1 or cand[0] == loop[0]:
            break
        loop.append(cand[0])
    return loop, nb


def _sharpest_turn(v, chain):
    """Index in chain (excluding ends) where the (y, z) polyline turns most."""
    p = v[chain][:, 1:]
    d = np.diff(p, axis=0)
    d /= np.linalg.norm(d, axis=1)[:, None]
    turn = np.arccos(np.clip((d[:-1] * d[1:]).sum(1), -1, 1))
    return chain[1 + int(np.argmax(turn))]


def pick(path) -> dict[str, int]:
    v, groups = _read(path)
    body = groups["body"]
    bv = np.unique(np.array(body).ravel())
    _, nb = _edge_loop(body, body[0][0], body[0][1], 2)
    mid = bv[np.abs(v[bv, 0]) < 1e-6]
    is_mid = np.zeros(len(v), bool)
    is_mid[mid] = True
    lm: dict[str, int] = {}
    nose = int(mid[np.argmax(v[mid, 2])])
    lm["nose_tip"] = nose
    # walk down the midline from the nose tip
    walk = [nose]
    while True:
        below = [x for x in nb[walk[-1]] if is_mid[x] and v[x, 1] < v[walk[-1], 1]]
        if not below:
            break
        walk.append(min(below, key=lambda x: v[x, 1]))
    ulb = walk[-1]
    lm["upper_lip_bottom"] = ulb
    cand = [x for x in mid if x not in walk and v[x, 1] < v[ulb, 1]]
    llt = int(min(cand, key=lambda x: np.linalg.norm(v[x] - v[ulb])))
    lm["lower_lip_top"] = llt
    # lip line loop through ulb
    side = [x for x in nb[ulb] if not is_mid[x]][0]
    loop, _ = _edge_loop(body, ulb, side)
    loop = np.array(loop)
    lm["mouth_corner_l"] = int(loop[np.argmax(v[loop, 0])])
    lm["mouth_corner_r"] = int(loop[np.argmin(v[loop, 0])])
    # upper lip profile: subnasale .. ulb
    zw = v[walk, 2]
    sub_i = next(i for i in range(1, len(walk) - 1) if zw[i] <= zw[i - 1] and zw[i] < zw[i + 1])
    top = sub_i + int(np.argmax(zw[sub_i:]))
    lm["upper_lip_top"] = int(_sharpest_turn(v, walk[sub_i : top + 1]))
    # walk down from the lower lip top along the outer profile
    low = [llt]
    while True:
        below = [x for x in nb[low[-1]] if is_mid[x] and v[x, 1] < v[low[-1], 1]]
        if not below:
            break
        low.append(max(below, key=lambda x: v[x, 2]))  # stay on the outer surface
    z = v[low, 2]
    front = int(np.argmax(z[: len(z) // 2 + 1]))
    fold = next(i for i in range(front + 1, len(z) - 1) if z[i] <= z[i - 1] and z[i] < z[i + 1])
    lm["lower_lip_bottom"] = int(_sharpest_turn(v, low[front : fold + 1]))
    chin_i = next(i for i in range(fold + 1, len(z) - 1) if z[i] >= z[i - 1] and z[i] > z[i + 1])
    lm["chin"] = int(low[chin_i])
    # eyes
    for s, gname in (("l", "helper-l-eye"), ("r", "helper-r-eye")):
        ev = np.unique(np.array(groups[gname]).ravel())
        c = v[ev].mean(0)
        r = np.linalg.norm(v[ev] - c, axis=1).max()
        near = bv[(np.linalg.norm(v[bv] - c, axis=1) < 1.1 * r) & (v[bv, 2] > c[2])]
        lm[f"eye_inner_{s}"] = int(near[np.argmin(np.abs(v[near, 0]))])
        lm[f"eye_outer_{s}"] = int(near[np.argmax(np.abs(v[near, 0]))])
    for s in ("l", "r"):
        ei, eo = v[lm[f"eye_inner_{s}"]], v[lm[f"eye_outer_{s}"]]
        cy = 0.5 * (ei[1] + eo[1])
        width = np.linalg.norm(ei - eo)
        for name, x, k in (("inner", ei[0], 0.55), ("outer", eo[0], 0.45)):
            y = cy + k * width
            d = np.hypot(v[bv, 0] - x, v[bv, 1] - y)
            near = bv[d < 0.12 * width]
            lm[f"brow_{name}_{s}"] = int(near[np.argmax(v[near, 2])])
    ei = v[lm["eye_inner_l"]]
    eo = v[lm["eye_outer_l"]]
    y = 0.5 * (ei[1] + eo[1]) + 1.3 * np.linalg.norm(ei - eo)
    lm["forehead"] = int(mid[np.argmin(np.abs(v[mid, 1] - y) - 1e-3 * v[mid, 2])])
    return dict(sorted(lm.items()))


if __name__ == "__main__":  # pragma: no cover
    from nurbsface.core.mesh import save_landmarks

    src = (ROOT / ".." / "shared" / "data" / "meshes" / "makehuman_head.obj").resolve()
    lm = pick(src)
    save_landmarks(OUT, lm)
    print(lm)
