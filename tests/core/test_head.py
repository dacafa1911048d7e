"""The built-in default head: the checks of docs/HEAD.md, landmarks, and generator reproducibility."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from nurbsface.core.head import (
    HEAD_GROUPS,
    default_head_constants,
    default_head_mirror,
    load_default_head,
)
from nurbsface.core.mesh import LANDMARK_NAMES


@pytest.fixture(scope="module")
def head():
    return load_default_head()


@pytest.fixture(scope="module")
def skin(head):
    """(V, F) of the skin group with vertices renumbered (skin vertices come first in the file)."""
    F = head.faces[head.groups["skin"]]
    used = np.unique(F)
    assert used[0] == 0 and used[-1] == len(used) - 1, "skin vertices are not the first block"
    return head.vertices[: len(used)], F


@pytest.fixture(scope="module")
def consts():
    return default_head_constants()


def _edges(F):
    e = np.sort(np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return uniq, counts


def _ray_hits(V, F, origin, direction):
    """Distances along the ray to every triangle it crosses (Moller-Trumbore), sorted."""
    o, d = np.asarray(origin, float), np.asarray(direction, float)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - a
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ d) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.sort(t[hit])


# --------------------------------------------------------------------------- topology / geometry
def test_size_and_finite(head, skin):
    V, F = skin
    assert head.n_vertices >= 20000
    assert 20000 <= len(V) <= 80000
    assert np.all(np.isfinite(head.vertices))
    assert head.name == "default_head"
    assert set(head.groups) == set(HEAD_GROUPS)
    # the groups partition the faces
    allf = np.concatenate([head.groups[g] for g in HEAD_GROUPS])
    assert np.array_equal(np.sort(allf), np.arange(head.n_faces))


def test_skin_is_one_closed_manifold_genus_zero_surface(skin):
    V, F = skin
    edges, counts = _edges(F)
    assert np.all(counts == 2), (
        f"{np.sum(counts == 1)} open and {np.sum(counts > 2)} non-manifold edges"
    )
    # oriented consistently: every directed edge appears once
    directed = np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)
    n = len(V)
    g = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    ncomp, _ = connected_components(g, directed=False)
    assert ncomp == 1
    # Euler characteristic 2: a sphere, so no handle and no side-to-side tunnel anywhere
    assert n - len(edges) + len(F) == 2


def test_outward_normals_and_eyes(head, skin):
    V, F = skin
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    assert 2.5e6 < vol < 7e6  # a head with a neck stub, mm^3, outward normals
    for g in ("eye_l", "eye_r"):
        Fe = head.faces[head.groups[g]]
        a, b, c = (head.vertices[Fe[:, k]] for k in range(3))
        ve = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
        assert 6000 < ve < 8500  # ~ 4/3 pi 12^3 plus the corneal bulge


def test_no_degenerate_faces(head):
    V, F = head.vertices, head.faces
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    assert area2.min() > 1e-3
    lens = np.stack(
        [
            np.linalg.norm(b - a, axis=1),
            np.linalg.norm(c - b, axis=1),
            np.linalg.norm(a - c, axis=1),
        ],
        1,
    )
    # no needle: smallest altitude relative to the longest edge
    assert np.min(area2 / lens.max(1) ** 2) > 0.002
    assert len(np.unique(np.sort(F, axis=1), axis=0)) == len(F)


def test_triangles_are_even_sized_and_well_shaped(skin):
    """Muscle falloff and bending need vertices everywhere: no long edges, few slivers."""
    V, F = skin
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    E = np.stack(
        [
            np.linalg.norm(b - a, axis=1),
            np.linalg.norm(c - b, axis=1),
            np.linalg.norm(a - c, axis=1),
        ],
        1,
    )
    assert E.max() < 6.0
    assert 1.0 < np.median(E) < 2.5
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    # min angle ~ area2 / (longest * second longest) = sin(smallest angle)
    Es = np.sort(E, 1)
    sin_min = area2 / (Es[:, 2] * Es[:, 1])
    assert np.mean(sin_min < np.sin(np.radians(10))) < 0.01


def test_split_long_edges_and_flips_keep_a_closed_surface():
    from nurbsface.headgen import flip_to_delaunay, signed_volume, split_long_edges

    # an octahedron of radius 10 with edges of 14.1 mm
    V = np.array([[10, 0, 0], [-10, 0, 0], [0, 10, 0], [0, -10, 0], [0, 0, 10], [0, 0, -10]], float)
    F = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    )
    V2, F2 = split_long_edges(V, F, 4.0)
    F2 = flip_to_delaunay(V2, F2)
    edges, counts = _edges(F2)
    assert np.all(counts == 2)
    assert len(V2) - len(edges) + len(F2) == 2
    assert np.linalg.norm(V2[edges[:, 0]] - V2[edges[:, 1]], axis=1).max() <= 4.0
    assert signed_volume(V2, F2) == pytest.approx(signed_volume(V, F))  # planar splits


def test_smooth_shading_no_faceting(skin):
    """Neighbouring face normals differ little almost everywhere (no visible facets)."""
    V, F = skin
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    directed = np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    fid = np.tile(np.arange(len(F)), 3)
    key = np.sort(directed, 1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    f1, f2 = fid[order][0::2], fid[order][1::2]
    cosang = np.einsum("ij,ij->i", n[f1], n[f2])
    assert np.median(cosang) > 0.99
    assert np.mean(cosang < np.cos(np.radians(40))) < 0.01


def test_lips_are_separate(head, skin, consts):
    V, F = skin
    L = head.landmarks
    ub, lt = L["upper_lip_bottom"], L["lower_lip_top"]
    assert V[ub, 1] > consts["mouth_line_y"] > V[lt, 1]
    edges, _ = _edges(F)
    # no edge crosses the mouth line between the lips (in front of the mouth cavity)
    ym = consts["mouth_line_y"]
    y0, y1 = V[edges[:, 0], 1], V[edges[:, 1], 1]
    xm = 0.5 * (V[edges[:, 0], 0] + V[edges[:, 1], 0])
    zm = 0.5 * (V[edges[:, 0], 2] + V[edges[:, 1], 2])
    W = consts["mouth_half_width"]
    yl = ym + consts["mouth_corner_rise"] * (xm / W) ** 2  # the mouth line rises to the corners
    crossing = ((y0 - yl) * (y1 - yl) < 0) & (np.abs(xm) < 0.8 * W) & (zm > 12)
    assert not crossing.any()
    # going from one lip to the other along the surface means going round the mouth cavity
    w = np.linalg.norm(V[edges[:, 0]] - V[edges[:, 1]], axis=1)
    n = len(V)
    g = coo_matrix((w, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    dist = dijkstra(g, directed=False, indices=ub)[lt]
    assert dist > 15.0
    # a ray into the slit at the midline passes the lips and first meets the cavity's back wall
    hits = _ray_hits(V, F, (0.0, ym, 200.0), (0.0, 0.0, -1.0))
    assert len(hits) >= 2
    assert 200.0 - hits[0] < V[ub, 2] - 8.0
    # rest pose: the lips nearly touch
    assert V[ub, 1] - V[lt, 1] < 2.0


def test_no_tunnel_through_the_nose_bridge(skin):
    V, F = skin
    for y in (-25.0, -15.0, -5.0):
        for z in (20.0, 24.0):
            hits = _ray_hits(V, F, (-150.0, y, z), (1.0, 0.0, 0.0))
            assert len(hits) in (0, 2), (y, z, len(hits))


def test_upper_lid_covers_top_of_iris_but_not_pupil(head, consts):
    V, F = head.vertices, head.faces
    Fs = F[head.groups["skin"]]
    for side in ("l", "r"):
        ex, ey, ez = consts[f"eye_centre_{side}"]
        Fe = F[head.groups[f"eye_{side}"]]
        ri = consts["iris_radius"]
        # through the top of the iris the first surface met is the lid (skin)
        ts = _ray_hits(V, Fs, (ex, ey + ri - 0.7, 200.0), (0, 0, -1))
        te = _ray_hits(V, Fe, (ex, ey + ri - 0.7, 200.0), (0, 0, -1))
        assert len(ts) and len(te) and ts[0] < te[0]
        # through the pupil the eyeball is visible
        ts = _ray_hits(V, Fs, (ex, ey, 200.0), (0, 0, -1))
        te = _ray_hits(V, Fe, (ex, ey, 200.0), (0, 0, -1))
        assert len(te) and (len(ts) == 0 or te[0] < ts[0])


def test_eyeballs_do_not_touch_the_skin(head, skin, consts):
    V, _ = skin
    ev = head.group_vertices("eye_l")
    for side, grp in (("l", "eye_l"), ("r", "eye_r")):
        c = np.asarray(consts[f"eye_centre_{side}"])
        ev = head.group_vertices(grp)
        re = np.linalg.norm(head.vertices[ev] - c, axis=1)
        dirs = (head.vertices[ev] - c) / re[:, None]
        near = np.linalg.norm(V - c, axis=1) < re.max() + 2.0
        ps = V[near] - c
        rs = np.linalg.norm(ps, axis=1)
        # eyeball radius in the direction of each nearby skin vertex (nearest eyeball direction)
        j = np.argmax((ps / rs[:, None]) @ dirs.T, axis=1)
        assert np.all(rs > re[j] + 0.1)


def test_colours(head):
    C = head.vertex_colors.astype(int)
    assert C.shape == (head.n_vertices, 3)
    L = head.landmarks
    redness = C[:, 0] - C[:, 1]
    skin = redness[[L["forehead"], L["cheek_l"], L["chin"]]]
    lips = redness[[L["upper_lip_bottom"], L["lower_lip_top"]]]
    assert lips.min() > skin.max() + 20  # vermilion is redder
    ev = head.group_vertices("eye_l")
    ce = C[ev]
    assert (ce.min(1) > 200).mean() > 0.5  # mostly white sclera
    assert (ce.max(1) < 40).any()  # a pupil


# --------------------------------------------------------------------------- landmarks
def test_landmarks_by_rule(head, skin, consts):
    V, _ = skin
    L = head.landmarks
    assert set(LANDMARK_NAMES) <= set(L)
    extra = {
        "nose_bridge",
        "nostril_l",
        "nostril_r",
        "cheekbone_l",
        "cheekbone_r",
        "cheek_l",
        "cheek_r",
        "jaw_angle_l",
        "jaw_angle_r",
        "temple_l",
        "temple_r",
        "upper_eyelid_l",
        "upper_eyelid_r",
        "lower_eyelid_l",
        "lower_eyelid_r",
        "philtrum",
        "mentalis",
        "infraorbital_l",
        "zygomatic_l",
        "mandible_l",
        "modiolus_l",
        "tragus_l",
    }
    assert extra <= set(L)
    assert all(0 <= i < len(V) for i in L.values()), "landmarks must be skin vertices"
    P = {k: V[i] for k, i in L.items()}
    for k in L:
        if k.endswith("_l"):
            r = k[:-2] + "_r"
            assert P[k][0] > 3.0 and P[r][0] < -3.0, k
            mirrored = P[r] * np.array([-1.0, 1.0, 1.0])
            assert np.linalg.norm(P[k] - mirrored) < 1.0, k
        elif not k.endswith("_r"):
            assert abs(P[k][0]) < 1.5, k  # midline landmarks
    assert P["nose_tip"][2] > V[:, 2].max() - 0.5  # the most forward point (bilobed tip)
    brow = P["brow_inner_l"][1]
    eye = 0.5 * (P["eye_inner_l"][1] + P["eye_outer_l"][1])
    assert P["forehead"][1] > brow > eye > P["nose_tip"][1] > P["upper_lip_top"][1]
    assert (
        P["upper_lip_top"][1]
        > P["upper_lip_bottom"][1]
        > P["lower_lip_top"][1]
        > P["lower_lip_bottom"][1]
        > P["mentalis"][1]
        > P["chin"][1]
    )
    assert abs(eye - 0.0) < 3.0  # eye line at y = 0
    assert P["eye_outer_l"][0] > P["eye_inner_l"][0] > 0
    assert P["mouth_corner_l"][0] > 15 and abs(P["mouth_corner_l"][1] - consts["mouth_line_y"]) < 3
    assert P["jaw_angle_l"][2] < P["cheekbone_l"][2] < P["cheek_l"][2]


def test_mesh_is_mirror_symmetric(head):
    m = default_head_mirror()
    assert np.array_equal(m[m], np.arange(head.n_vertices))
    assert np.abs(head.vertices[m] - head.vertices * [-1, 1, 1]).max() < 1e-3
    for k, i in head.landmarks.items():
        if k.endswith("_l"):
            assert m[i] == head.landmarks[k[:-2] + "_r"], k


def test_constants(consts, head):
    L, V = head.landmarks, head.vertices
    for k in ("nose_tip", "chin", "menton"):
        assert np.allclose(consts[k], V[L[k]], atol=1e-3)
    assert 130 < consts["face_width"] < 150
    assert consts["eye_centre_l"][0] > 0 and consts["eye_centre_r"][0] == -consts["eye_centre_l"][0]
    jl, jr = np.asarray(consts["jaw_pivot_l"]), np.asarray(consts["jaw_pivot_r"])
    assert jl[0] > 0 and np.allclose(jl * [-1, 1, 1], jr)
    assert jl[1] > consts["mouth_line_y"] and jl[2] < -30


def test_load_default_head_returns_independent_copies():
    a = load_default_head()
    a.vertices[:] = 0.0
    a.landmarks["chin"] = -1
    a.groups["skin"][:] = 0
    b = load_default_head()
    assert np.abs(b.vertices).max() > 50
    assert b.landmarks["chin"] >= 0 and b.groups["skin"].max() > 0


# --------------------------------------------------------------------------- reproducibility
def test_generator_reproduces_the_shipped_head_coarsely(head):
    """A coarse (2 mm) build from the same table puts every landmark near the shipped one."""
    from nurbsface.headgen import generate

    g = generate(grid_mm=2.0)
    V = g["vertices"].astype(float)
    assert set(g["landmarks"]) == set(head.landmarks)
    off = {
        k: float(np.linalg.norm(V[g["landmarks"][k]] - head.vertices[i]))
        for k, i in head.landmarks.items()
    }
    bad = {k: round(v, 1) for k, v in off.items() if v > 5.0}
    assert not bad, bad
    # and the shipped head was built from the current table (same anatomical constants)
    shipped = default_head_constants()
    for k, v in g["constants"].items():
        if k in ("nose_tip", "chin", "menton", "face_width"):  # measured on the surface
            assert np.allclose(v, shipped[k], atol=5.0), k
        else:
            assert v == shipped[k], k


def test_cli_writes_the_three_files(tmp_path, capsys):
    from nurbsface.core.mesh import load_landmarks
    from nurbsface.headgen import main

    assert main(["--out", str(tmp_path), "--grid", "3"]) == 0
    with np.load(tmp_path / "default_head.npz", allow_pickle=False) as z:
        V, F, C = z["vertices"], z["faces"], z["colors"]
        assert V.dtype == np.float32 and F.dtype == np.int32 and C.dtype == np.uint8
        assert C.shape == V.shape and F.max() < len(V)
    lm = load_landmarks(tmp_path / "default_head.landmarks.json", n_vertices=len(V))
    assert set(LANDMARK_NAMES) <= set(lm)
    import json

    p = json.loads((tmp_path / "default_head.params.json").read_text())
    assert p["format"] == "nurbsface-head-params" and p["params"]["grid_mm"] == 3.0
    assert main(["--out", str(tmp_path), "--grid", "0.01"]) == 2  # refused, no traceback
    assert "--grid" in capsys.readouterr().err


def test_reassembling_the_shipped_skin_reproduces_the_shipped_head_bit_for_bit(head):
    """Everything after the skin mesh (colours, eyes, teeth, gums, tongue, landmarks, mirror) is
    rebuilt from the current table on the shipped skin and must equal the shipped file exactly;
    the skin itself is covered by the coarse build above and the full build (python -m
    nurbsface.headgen) writes the same skin."""
    from nurbsface.headgen import reassemble
    from nurbsface.resources import resource_path

    g = reassemble(resource_path("default_head.npz"))
    with np.load(resource_path("default_head.npz"), allow_pickle=False) as z:
        keys = [k for k in z.files if k != "format_version"]
        assert set(keys) == {k for k, v in g.items() if isinstance(v, np.ndarray)}
        for k in keys:
            assert g[k].dtype == z[k].dtype and np.array_equal(g[k], z[k]), k
    assert g["landmarks"] == head.landmarks


# --------------------------------------------------------------------------- mouth parts
def _z_parity(points, tri):
    """(k,) number of triangles a ray from each point toward +z crosses (xy point-in-triangle)."""
    out = np.zeros(len(points), np.int64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    lo = np.minimum(np.minimum(a, b), c)[:, :2]
    hi = np.maximum(np.maximum(a, b), c)[:, :2]
    for s in range(0, len(points), 256):
        p = points[s : s + 256]
        box = np.all((p[:, None, :2] >= lo[None]) & (p[:, None, :2] <= hi[None]), axis=2)
        pi, ti = np.nonzero(box)
        if not len(pi):
            continue
        A, B, C, P = a[ti], b[ti], c[ti], p[pi]
        d = (B[:, 0] - A[:, 0]) * (C[:, 1] - A[:, 1]) - (B[:, 1] - A[:, 1]) * (C[:, 0] - A[:, 0])
        ok = np.abs(d) > 1e-12
        d = np.where(ok, d, 1.0)
        u = (
            (P[:, 0] - A[:, 0]) * (C[:, 1] - A[:, 1]) - (P[:, 1] - A[:, 1]) * (C[:, 0] - A[:, 0])
        ) / d
        v = (
            (B[:, 0] - A[:, 0]) * (P[:, 1] - A[:, 1]) - (B[:, 1] - A[:, 1]) * (P[:, 0] - A[:, 0])
        ) / d
        inside = ok & (u >= 0) & (v >= 0) & (u + v <= 1)
        zt = A[:, 2] + u * (B[:, 2] - A[:, 2]) + v * (C[:, 2] - A[:, 2])
        hit = inside & (zt > P[:, 2])
        out[s:][: len(p)] += np.bincount(pi[hit], minlength=len(p))
    return out


MOUTH = ("teeth_upper", "gums_upper", "teeth_lower", "gums_lower", "tongue")


def test_mouth_parts_are_closed_and_inside_the_mouth_cavity(head, skin, consts):
    V, Fs = skin
    ym = consts["mouth_line_y"]
    for g in MOUTH:
        F = head.faces[head.groups[g]]
        edges, counts = _edges(F)
        assert len(F) > 200 and np.all(counts == 2), g  # closed pieces
        a, b, c = (head.vertices[F[:, k]] for k in range(3))
        assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0, g  # outward
    pv = head.group_vertices(*MOUTH)
    P = head.vertices[pv]
    # behind the lips, around the mouth line, within the mouth's width
    assert P[:, 2].max() < head.vertices[head.landmarks["upper_lip_bottom"], 2] - 8
    assert np.all(np.abs(P[:, 1] - ym) < 14) and np.abs(P[:, 0]).max() < consts["mouth_half_width"]
    # every part vertex is in the air of the mouth cavity, not in the flesh: a ray toward +z
    # crosses the closed skin an even number of times
    cz = V[Fs].mean(axis=1)
    near = (np.abs(cz[:, 0]) < 40) & (np.abs(cz[:, 1] - ym) < 30) & (cz[:, 2] > -40)
    par = _z_parity(P[::2], V[Fs[near]])
    assert np.all(par % 2 == 0), f"{np.sum(par % 2 == 1)} mouth-part vertices inside the skin"
    # the incisors' biting edges meet near the mouth line, upper in front of lower (overjet)
    up = head.vertices[head.group_vertices("teeth_upper")]
    lo = head.vertices[head.group_vertices("teeth_lower")]
    assert ym - 4 < up[:, 1].min() < ym and ym - 3 < lo[:, 1].max() < ym + 1
    assert up[:, 2].max() > lo[:, 2].max() + 2


@pytest.fixture(scope="module")
def posed(head):
    from nurbsface.core.facs import load_facs
    from nurbsface.core.placement import muscles_for

    ms = muscles_for(head)
    facs = load_facs()
    out = {"neutral": ms.deform({})}
    for e in ("close mouth", "bite lip", "surprise", "happiness", "disgust"):
        out[e] = ms.deform(facs.expression(e, ms.names))
    return out


def test_jaw_moves_lower_teeth_gums_tongue_rigidly_and_leaves_the_upper_teeth(head, posed):
    from nurbsface.core.muscles import rodrigues

    V0, V1 = head.vertices, posed["surprise"]
    for g in ("teeth_upper", "gums_upper"):
        vi = head.group_vertices(g)
        assert np.abs(V1[vi] - V0[vi]).max() < 1e-9, g
    vi = head.group_vertices("teeth_lower", "gums_lower", "tongue")
    d = V1[vi] - V0[vi]
    assert np.linalg.norm(d, axis=1).min() > 1.0  # the jaw opened
    # one rotation about the jaw axis maps all of them (rigid): fit it and check the residual
    piv = np.asarray(default_head_constants()["jaw_pivot_l"]) * [0, 1, 1]
    A, B = V0[vi] - piv, V1[vi] - piv
    cr = A[:, 1] * B[:, 2] - A[:, 2] * B[:, 1]
    ang = np.arctan2(cr, np.einsum("ij,ij->i", A[:, 1:], B[:, 1:]))
    R = rodrigues(np.array([1.0, 0.0, 0.0]), float(np.median(ang)))
    assert np.abs(A @ R.T - B).max() < 1e-6
    # the mouth's roof does not follow the jaw (no curtain of skin across the open mouth)
    ub = head.landmarks["upper_lip_bottom"]
    assert abs(V1[ub, 1] - V0[ub, 1]) < 1.5


@pytest.mark.parametrize(
    "pose", ["neutral", "close mouth", "bite lip", "surprise", "happiness", "disgust"]
)
def test_lips_do_not_cross_the_teeth(head, posed, consts, pose):
    """No lip vertex is inside a tooth or gum in the posed head (ray parity against the posed
    teeth and gums, which are closed)."""
    V = posed[pose]
    ym, W = consts["mouth_line_y"], consts["mouth_half_width"]
    n_skin = int(head.faces[head.groups["skin"]].max()) + 1
    S = head.vertices[:n_skin]
    # the lips: skin in front of the mouth cavity (its front is at the slit's back, z' = 4 mm)
    zb = S[:, 2] + S[:, 0] ** 2 / (2 * 42.0)
    lips = np.nonzero((np.abs(S[:, 0]) < W + 2) & (np.abs(S[:, 1] - ym) < 16) & (zb > 4.0))[0]
    assert len(lips) > 500
    F = head.faces[np.concatenate([head.groups[g] for g in MOUTH[:4]])]
    par = _z_parity(V[lips], V[F])
    bad = lips[par % 2 == 1]
    assert len(bad) == 0, f"{pose}: {len(bad)} lip vertices inside the teeth, e.g. {V[bad[:3]]}"


def test_unsplit_teeth_group_is_split_per_tooth_by_the_slit(head):
    """An imported head with one "teeth" group: pieces below the slit ride the jaw, the others
    stay; the material of every mouth group is chosen by name."""
    from nurbsface.core.mesh import FaceMesh
    from nurbsface.core.muscles import JawControl, split_teeth_groups
    from nurbsface.core.placement import muscles_for
    from nurbsface.core.render import group_material

    g = dict(head.groups)
    teeth = np.concatenate([g.pop("teeth_upper"), g.pop("teeth_lower")])
    g["teeth"] = teeth
    mesh = FaceMesh(
        head.vertices,
        head.faces,
        groups=g,
        vertex_colors=head.vertex_colors,
        landmarks=head.landmarks,
    )
    ms = muscles_for(mesh)
    parts = split_teeth_groups(mesh, ms.face)
    assert set(parts["teeth:upper"]) == set(head.group_vertices("teeth_upper"))
    assert set(parts["teeth:lower"]) == set(head.group_vertices("teeth_lower"))
    jaw = next(c for c in ms.controls.values() if isinstance(c, JawControl))
    assert "teeth:lower" in jaw.jaw_groups(parts) and "teeth:upper" not in jaw.jaw_groups(parts)
    assert {"helper-lower-teeth", "helper-tongue"} <= set(
        jaw.jaw_groups(
            {"helper-upper-teeth": 0, "helper-lower-teeth": 0, "helper-tongue": 0, "body": 0}
        )
    )
    assert "helper-upper-teeth" not in jaw.jaw_groups({"helper-upper-teeth": 0})
    assert [
        group_material(n)
        for n in (
            "teeth_upper",
            "helper-lower-teeth",
            "gums_lower",
            "tongue",
            "helper-l-eye",
            "eye_r",
            "skin",
            "eyebrows",
        )
    ] == ["teeth", "teeth", "gums", "tongue", "eyes", "eyes", "skin", "skin"]
    V = ms.deform({jaw.name: 1.0})
    up, lo = parts["teeth:upper"], parts["teeth:lower"]
    assert np.abs(V[up] - head.vertices[up]).max() < 1e-9
    assert np.linalg.norm(V[lo] - head.vertices[lo], axis=1).min() > 1.0


def test_shipped_params_file_holds_the_current_table():
    """default_head.params.json records the table the shipped head was built from: the
    generator's current table (rebuild with python -m nurbsface.headgen after changing it)."""
    import json

    from nurbsface.headgen import PARAMS
    from nurbsface.resources import resource_path

    shipped = json.loads(resource_path("default_head.params.json").read_text())
    assert shipped["generator"] == "nurbsface.headgen"
    assert shipped["params"] == json.loads(json.dumps(PARAMS))


def _first_hits(V, F, kind, xs, ys, z0=60.0):
    """For rays toward -z from (x, y, z0): the kind of the first triangle hit (-1: none) and its z."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    out_k = np.full((len(xs), len(ys)), -1)
    out_z = np.full((len(xs), len(ys)), -np.inf)
    d = np.array([0.0, 0.0, -1.0])
    e1, e2 = b - a, c - a
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            s = np.array([x, y, z0]) - a
            u = np.einsum("ij,ij->i", s, p) * inv
            q = np.cross(s, e1)
            v = (q @ d) * inv
            t = np.einsum("ij,ij->i", e2, q) * inv
            hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
            if hit.any():
                k = np.nonzero(hit)[0][np.argmin(t[hit])]
                out_k[i, j], out_z[i, j] = kind[k], z0 - t[k]
    return out_k, out_z


def test_bite_lip_shows_the_upper_teeth_resting_on_the_lower_lip(head, posed, consts):
    """Front view of the midline: in bite lip the upper incisors are seen between the lips (they
    are hidden in neutral but for the slit), and right below the lowest visible tooth point is the lower lip, not
    the dark mouth behind it (the teeth rest on it); the lip's lining rose with the lip, so no
    shelf of upper lip hides the teeth."""
    ym = consts["mouth_line_y"]
    groups = ("skin", "teeth_upper", "gums_upper", "teeth_lower")
    fid = [head.groups[g] for g in groups]
    F = head.faces[np.concatenate(fid)]
    kind = np.concatenate([np.full(len(f), i) for i, f in enumerate(fid)])
    cz = head.vertices[F].mean(axis=1)
    near = (np.abs(cz[:, 0]) < 12) & (np.abs(cz[:, 1] - ym) < 14)
    F, kind = F[near], kind[near]
    xs = np.array([-4.0, 0.0, 4.0])
    ys = np.arange(ym - 8, ym + 8, 0.25)[::-1]  # top to bottom
    edge = head.vertices[head.group_vertices("teeth_upper"), 1].min()
    seen = {}
    for pose in ("neutral", "bite lip"):
        k, z = _first_hits(posed[pose], F, kind, xs, ys)
        seen[pose] = (k, z)
    # neutral: at most a glimpse through the slit (the lips are about 1 mm apart)
    assert np.all((seen["neutral"][0] == 1).sum(axis=1) * 0.25 <= 1.5), (
        "upper teeth seen in neutral"
    )
    k, z = seen["bite lip"]
    lip_front = head.vertices[head.landmarks["lower_lip_top"], 2] - 8.0
    for i in range(len(xs)):
        rows = np.nonzero(k[i] == 1)[0]
        assert len(rows) * 0.25 >= 3.0, f"x={xs[i]}: only {len(rows) * 0.25} mm of upper teeth seen"
        low = rows.max()
        assert ys[low] >= edge - 0.25  # the lip covers the very edge
        below = low + 1
        assert k[i, below] == 0 and z[i, below] > lip_front, (
            f"x={xs[i]}: below the teeth is {k[i, below]} at z={z[i, below]:.1f}, not the lower lip"
        )
