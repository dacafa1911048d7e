"""Exports that other tools read: glTF 2.0 (morph targets + weight animation), MP4, PNG and OBJ
sequences, per-frame CSV of AU intensities / muscle activations / lip parameters.

UI-free. Every export is atomic (a temp file or folder beside the target, renamed at the end:
a failure or a cancel leaves nothing behind and an existing target untouched) and refuses to
overwrite without ``force`` (:class:`~nurbsface.core.errors.OutputExistsError`). Long exports
take ``progress(done, total, label)`` (:mod:`nurbsface.core.progress`); it may raise
:class:`~nurbsface.core.errors.Cancelled`.

glTF layout (:func:`export_glb`)::

    scene -> node "nurbsface" (scale = unit_scale: model mm -> glTF metres)
               -> node "head": mesh "head" with one primitive per face group that some target
                  moves (skin), each on its own vertices, POSITION/NORMAL/COLOR_0/indices, the
                  morph targets (sparse POSITION + NORMAL displacements), names in
                  ``mesh.extras.targetNames`` (read by Blender and three.js)
               -> node per static group ("eye_l", "eye_r"): a mesh without targets
    animation "timeline": one "weights" channel on node "head", keyed at every frame, LINEAR

The per-AU rig (the default): target ``AU<n> <name>`` = ``deform(FACS activations of AU n at
intensity 1) - neutral`` and the weight of that target at time t is the AU's intensity. Muscle
activations that do not come from AUs (muscle tracks, the lip track) drive per-muscle targets
``deform({m: 1}) - neutral`` (added automatically for the muscles the timeline drives directly;
every muscle with ``per_muscle=True``) with weight ``activation(t) - activation_from_AUs(t)``.
Muscle deformation is not linear in activation (rational NURBS weights, the saturating FACS
combination, the lip-seal contact), so this rig is an approximation: :func:`rig_error` measures
it against the exact deformation at every frame.

``baked=True`` exports the exact result instead: the targets are sampled frames of the real
deformation (every distinct frame when there are at most ``max_targets``; otherwise the frames
chosen greedily where linear blending between consecutive samples errs most), and the weights
are one-hot at a sample and, between samples, the better (by largest vertex error) of the blend
of the two samples around the frame and a non-negative least-squares fit on all samples. Playback then reproduces the
deformation exactly at the sampled frames.
"""

from __future__ import annotations

import csv
import heapq
import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .atomic import atomic_folder, atomic_path, is_temp_path
from .errors import NurbsfaceError, OutputExistsError
from .mesh import FaceMesh
from .progress import ProgressFn, report

__all__ = [
    "Rig",
    "atomic_folder",
    "au_rig",
    "expression_rig",
    "export_csv",
    "export_glb",
    "export_mp4",
    "export_obj_sequence",
    "export_png_sequence",
    "rig_error",
    "timeline_is_empty",
    "EXPRESSION_PERIOD",
    "LIP_COLUMNS",
]

#: seconds per expression in the ``expressions`` cycle (ramp in, hold, ramp out)
EXPRESSION_PERIOD = 1.2
#: lip-track parameters written to the CSV (pixels of the video, y down)
LIP_COLUMNS = ("w", "h1", "h2", "x_off", "delta", "gap")
#: displacements below this (model units, per component) count as "not moving"
MOVE_EPS = 1e-5
_GENERATOR = "nurbsface export"


def _check_target(path, force: bool) -> Path:
    path = Path(path)
    if path.exists() and not force and not is_temp_path(path):
        raise OutputExistsError(path)
    return path


# --------------------------------------------------------------------------- scene helpers
def timeline_is_empty(scene) -> bool:
    """True when nothing animates: no keyed track, no AU event, no lip track with lips."""
    tl = scene.project.timeline
    return not any(len(tr) for tr in tl.tracks) and not tl.events and scene.lip_result is None


def _times(scene, fps) -> np.ndarray:
    return np.asarray(scene.frame_times(fps), dtype=float)


def _activation_matrix(scene, times) -> np.ndarray:
    """(T, M) muscle activations at ``times`` in the order of ``scene.muscles.names``."""
    names = list(scene.muscles.names)
    acts = scene.activations_many(times)
    out = np.zeros((len(acts), len(names)))
    col = {n: j for j, n in enumerate(names)}
    for i, a in enumerate(acts):
        for m, v in a.items():
            out[i, col[m]] = v
    return out


def _acts_dict(names, row) -> dict[str, float]:
    return {n: float(v) for n, v in zip(names, row) if v > 0.0}


def _au_sort(k: str):
    return (0, int(k)) if str(k).isdigit() else (1, str(k))


# --------------------------------------------------------------------------- rigs
@dataclass
class Rig:
    """Linear blend-shape rig: ``v(w) = neutral + sum_k w_k * disp[k]``.

    names : (K,) target names ; kinds : "au" | "muscle" | "expression" | "sample" per target
    keys : the AU number / muscle / expression / frame index of each target
    levels : the intensity each AU/muscle target was made at (1, or an in-between level)
    disp : (K, n, 3) float64 displacements, model units (mm)
    """

    names: list[str]
    kinds: list[str]
    keys: list
    disp: np.ndarray
    notes: list[str] = field(default_factory=list)
    levels: list[float] = field(default_factory=list)

    def __post_init__(self):
        if not self.levels:
            self.levels = [1.0] * len(self.names)

    @property
    def n_targets(self) -> int:
        return len(self.names)


def _muscle_target(scene, m: str) -> np.ndarray:
    return scene.muscles.deform({m: 1.0}) - scene.mesh.vertices


def _direct_muscles(scene, times) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """Split the activations at ``times`` into the AU part and the rest.

    Returns (total (T, M), AU values {au: (T,)}, direct (T, M) = total - from_AUs).
    """
    names = list(scene.muscles.names)
    total = _activation_matrix(scene, times)
    au_vals = scene.au_values_many(times)
    from_aus = np.zeros_like(total)
    if au_vals:
        m = scene.au_to_muscles({k: np.asarray(v, float) for k, v in au_vals.items()})
        col = {n: j for j, n in enumerate(names)}
        for k, v in m.items():
            if k in col:
                from_aus[:, col[k]] = np.clip(np.broadcast_to(v, (len(times),)), 0.0, 1.0)
    return total, au_vals, total - from_aus


def _check_levels(levels) -> tuple[float, ...]:
    lv = sorted({float(x) for x in levels} | {1.0})
    if lv[0] <= 0.0 or lv[-1] > 1.0:
        raise NurbsfaceError(
            f"in-between levels must be in (0, 1), got {', '.join(f'{x:g}' for x in levels)}"
        )
    return tuple(lv)


def _level_name(base: str, level: float) -> str:
    return base if level == 1.0 else f"{base} @{level:g}"


def au_rig(
    scene,
    times=None,
    *,
    per_muscle: bool = False,
    levels=(1.0,),
    progress: ProgressFn | None = None,
) -> Rig:
    """The per-AU rig of ``scene``: one target per AU of the FACS table that the muscle set can
    express, plus per-muscle targets (all with ``per_muscle``, else those that the timeline
    drives directly at ``times``).

    levels : intensities in (0, 1] with a target each ("in-between" shapes, named
    ``"AU12 Lip corner puller @0.25"``; 1 is always there and keeps the plain name). The weights
    of an AU's targets are the piecewise-linear hat functions of its intensity over
    ``[0, *levels]``, so the rig is exact at every level and interpolates between them (muscle
    displacement is concave in activation: AU 12 at 0.1 already moves 1/3 of its full travel).
    """
    facs, mesh = scene.facs, scene.mesh
    lv = _check_levels(levels)
    known = set(scene.muscles.names)
    names, kinds, keys, disp, notes, lvls = [], [], [], [], [], []
    muscles = list(scene.muscles.names) if per_muscle else []
    if not per_muscle and times is not None and len(times):
        _, _, direct = _direct_muscles(scene, times)
        muscles = [
            m for j, m in enumerate(scene.muscles.names) if np.abs(direct[:, j]).max() > 1e-9
        ]
    aus = sorted(facs.aus, key=_au_sort)
    total = (len(aus) + len(muscles)) * len(lv)
    done = 0
    for k in aus:
        try:
            facs.activations({k: 1.0}, known=known)
        except ValueError as exc:
            notes.append(f"AU{k} left out: {exc}")
            done += len(lv)
            continue
        for level in lv:
            names.append(_level_name(f"AU{k} {facs.aus[k].name}".strip(), level))
            kinds.append("au")
            keys.append(k)
            lvls.append(level)
            disp.append(
                scene.muscles.deform(facs.activations({k: level}, known=known)) - mesh.vertices
            )
            done += 1
            report(progress, done, total, "AU targets")
    for m in muscles:
        for level in lv:
            names.append(_level_name(m, level))
            kinds.append("muscle")
            keys.append(m)
            lvls.append(level)
            disp.append(scene.muscles.deform({m: level}) - mesh.vertices)
            done += 1
            report(progress, done, total, "muscle targets")
    d = np.stack(disp) if disp else np.zeros((0, mesh.n_vertices, 3))
    return Rig(names, kinds, keys, d, notes, lvls)


def _hat_weights(x: np.ndarray, levels: Sequence[float]) -> np.ndarray:
    """(T, L) weights of targets at ``levels`` (sorted, last 1) for intensities ``x`` (T,):
    piecewise-linear hats over [0, *levels] (they sum to x / l_1 below l_1, to 1 above);
    below 0 and above 1 the first/last segment is extended linearly."""
    x = np.asarray(x, float)
    grid = np.concatenate([[0.0], levels])
    eye = np.eye(len(levels))
    w = np.stack(
        [
            np.interp(np.clip(x, 0.0, 1.0), grid, np.concatenate([[0.0], eye[j]]))
            for j in range(len(levels))
        ],
        axis=1,
    )
    lo, hi = x < 0.0, x > 1.0
    if lo.any():
        w[lo, 0] = x[lo] / levels[0]
    if hi.any():
        if len(levels) == 1:
            w[hi, 0] = x[hi]
        else:  # extend the last segment [l_{n-1}, 1]
            a = levels[-2]
            s = (x[hi] - a) / (1.0 - a)
            w[hi, -1], w[hi, -2] = s, 1.0 - s
    return w


def _rig_weights(scene, rig: Rig, times) -> np.ndarray:
    """(T, K) weights of the per-AU rig that follow the timeline at ``times``."""
    total, au_vals, direct = _direct_muscles(scene, times)
    col = {n: j for j, n in enumerate(scene.muscles.names)}
    w = np.zeros((len(times), rig.n_targets))
    groups: dict[tuple, list[int]] = {}
    for k, (kind, key) in enumerate(zip(rig.kinds, rig.keys)):
        if kind in ("au", "muscle"):
            groups.setdefault((kind, key), []).append(k)
    for (kind, key), idx in groups.items():
        if kind == "au":
            if key not in au_vals:
                continue
            x = np.asarray(au_vals[key], float)
        else:
            x = direct[:, col[key]]
        idx = sorted(idx, key=lambda k: rig.levels[k])
        w[:, idx] = _hat_weights(x, [rig.levels[k] for k in idx])
    return w


def expression_rig(scene) -> Rig:
    """The eight (or however many the FACS table has) expressions as exact targets."""
    known = set(scene.muscles.names)
    names, disp, notes = [], [], []
    for e in scene.facs.expressions:
        try:
            acts = scene.facs.expression(e, known)
        except ValueError as exc:
            notes.append(f"expression {e!r} left out: {exc}")
            continue
        names.append(e)
        disp.append(scene.muscles.deform(acts) - scene.mesh.vertices)
    d = np.stack(disp) if disp else np.zeros((0, scene.mesh.n_vertices, 3))
    return Rig(names, ["expression"] * len(names), list(names), d, notes)


def _expression_animation(
    k: int, period: float = EXPRESSION_PERIOD
) -> tuple[np.ndarray, np.ndarray]:
    """Key times (s) and (n_keys, k) weights cycling through k targets: each ramps 0 -> 1 in
    period/3, holds for period/3, ramps back to 0 in period/3 (LINEAR keys)."""
    third = period / 3.0
    times, rows = [0.0], [np.zeros(k)]
    for i in range(k):
        t0 = i * period
        for dt, on in ((third, 1.0), (2 * third, 1.0), (period, 0.0)):
            row = np.zeros(k)
            row[i] = on
            times.append(t0 + dt)
            rows.append(row)
    return np.asarray(times), np.asarray(rows)


# --------------------------------------------------------------------------- rig error
def _moving_vertices(disp: np.ndarray) -> np.ndarray:
    if disp.size == 0:
        return np.zeros(0, np.int64)
    return np.nonzero((np.abs(disp) > MOVE_EPS).any(axis=(0, 2)))[0]


def rig_error(
    scene,
    times=None,
    *,
    per_muscle: bool = False,
    levels=(1.0,),
    rig: Rig | None = None,
    progress: ProgressFn | None = None,
    chunk: int = 32,
) -> dict:
    """Error of the per-AU rig against the exact muscle deformation at ``times``.

    times : (T,) seconds (default: every frame of the timeline at its fps).
    Returns ``{"frames": T, "targets": K, "max_mm", "rms_mm", "rms_moving_mm", "worst_frame",
    "worst_time", "per_frame": [{"frame", "time", "max_mm", "rms_mm"}]}``: vertex distances
    |rig - exact| in model units (mm for the built-in head). ``rms_mm`` is over all vertices and
    frames, ``rms_moving_mm`` over the vertices that move in some frame or target.
    """
    times = _times(scene, None) if times is None else np.atleast_1d(np.asarray(times, float))
    rig = rig or au_rig(scene, times, per_muscle=per_muscle, levels=levels)
    w = _rig_weights(scene, rig, times)
    acts = _activation_matrix(scene, times)
    names = list(scene.muscles.names)
    base = scene.mesh.vertices
    exact = np.empty((len(times), base.shape[0], 3))
    for i in range(len(times)):
        exact[i] = scene.muscles.deform(_acts_dict(names, acts[i]))
        report(progress, i + 1, len(times), "exact frames")
    moving = np.union1d(_moving_vertices(rig.disp), _moving_vertices(exact - base[None]))
    n_all = base.shape[0]
    per_max = np.zeros(len(times))
    per_sq = np.zeros(len(times))
    D = rig.disp[:, moving].reshape(rig.n_targets, -1)
    for s in range(0, len(times), chunk):
        sl = slice(s, s + chunk)
        approx = (w[sl] @ D).reshape(-1, len(moving), 3) + base[moving][None]
        d = np.linalg.norm(approx - exact[sl][:, moving], axis=2)
        per_max[sl] = d.max(axis=1) if len(moving) else 0.0
        per_sq[sl] = (d**2).sum(axis=1)
    worst = int(np.argmax(per_max)) if len(times) else 0
    return {
        "frames": int(len(times)),
        "targets": rig.n_targets,
        "units": "mm (model units)",
        "max_mm": float(per_max.max()) if len(times) else 0.0,
        "rms_mm": float(np.sqrt(per_sq.sum() / (n_all * max(len(times), 1)))),
        "rms_moving_mm": float(np.sqrt(per_sq.sum() / (max(len(moving), 1) * max(len(times), 1)))),
        "moving_vertices": int(len(moving)),
        "worst_frame": worst,
        "worst_time": float(times[worst]) if len(times) else 0.0,
        "per_frame": [
            {
                "frame": i,
                "time": float(times[i]),
                "max_mm": float(per_max[i]),
                "rms_mm": float(np.sqrt(per_sq[i] / n_all)),
            }
            for i in range(len(times))
        ],
    }


# --------------------------------------------------------------------------- baking
def _bake(
    scene, times, max_targets: int, tolerance: float, progress=None
) -> tuple[Rig, np.ndarray, dict]:
    """Sample frames of the exact deformation as targets; weights (T, K) blending the samples.

    Greedy selection (like Ramer-Douglas-Peucker on the vertex trajectory): start from the first
    and last frame, repeatedly add the frame whose linear blend between its neighbouring samples
    errs most, until the error is below ``tolerance`` (model units) or ``max_targets`` samples
    (neutral samples cost no target). Returns (rig, weights, {"max_mm", "rms_mm", "samples"}).
    """
    names = list(scene.muscles.names)
    acts = _activation_matrix(scene, times)
    base = scene.mesh.vertices
    T = len(times)
    # distinct activation rows: identical frames share one target
    rounded = np.round(acts, 12)
    uniq, inverse = np.unique(rounded, axis=0, return_inverse=True)
    inverse = np.asarray(inverse).reshape(-1)
    neutral_u = np.nonzero(~(uniq > 0).any(axis=1))[0]
    disp_u = np.zeros((len(uniq), base.shape[0], 3))
    for u in range(len(uniq)):
        if u not in neutral_u:
            disp_u[u] = scene.muscles.deform(_acts_dict(names, uniq[u])) - base
        report(progress, u + 1, len(uniq), "exact frames")
    moving = _moving_vertices(disp_u)
    traj = disp_u[inverse][:, moving]  # (T, m, 3)
    is_neutral = np.isin(inverse, neutral_u)

    def seg_err(a: int, b: int):
        if b - a < 2:
            return 0.0, -1
        k = np.arange(a + 1, b)
        s = ((times[k] - times[a]) / (times[b] - times[a]))[:, None, None]
        d = np.linalg.norm(traj[k] - ((1 - s) * traj[a] + s * traj[b]), axis=2).max(axis=1)
        j = int(np.argmax(d))
        return float(d[j]), int(k[j])

    n_distinct = len(uniq) - len(neutral_u)
    if n_distinct <= max_targets:
        # every distinct frame is a sample: exact at every frame
        samples = list(range(T))
    else:
        chosen = {0, T - 1}
        heap: list[tuple[float, int, int, int]] = []
        e, j = seg_err(0, T - 1)
        heapq.heappush(heap, (-e, 0, T - 1, j))

        def n_targets():
            return len({int(inverse[c]) for c in chosen if not is_neutral[c]})

        while heap and n_targets() < max_targets:
            e, a, b, j = heapq.heappop(heap)
            if -e <= tolerance or j < 0:
                heapq.heappush(heap, (e, a, b, j))
                break
            chosen.add(j)
            for lo, hi in ((a, j), (j, b)):
                e2, j2 = seg_err(lo, hi)
                heapq.heappush(heap, (-e2, lo, hi, j2))
        samples = sorted(chosen)
        if n_targets() > max_targets:  # the two end frames alone can exceed a cap of 1
            samples = samples[: max(2, max_targets)]
    # targets: distinct non-neutral activation rows among the samples, in time order
    target_of_u: dict[int, int] = {}
    t_names: list[str] = []
    t_keys: list = []
    t_disp: list = []
    for s_ in samples:
        u = int(inverse[s_])
        if u in target_of_u or is_neutral[s_]:
            continue
        target_of_u[u] = len(t_names)
        t_names.append(f"frame_{s_:05d}")
        t_keys.append(int(s_))
        t_disp.append(disp_u[u])
    K = len(t_names)
    w = np.zeros((T, K))
    err = np.zeros(T)
    sq = np.zeros(T)
    for a, b in zip(samples[:-1], samples[1:]):
        for k in range(a, b + 1):
            s = 0.0 if b == a else (times[k] - times[a]) / (times[b] - times[a])
            row = np.zeros(K)
            for idx, f in ((a, 1 - s), (b, s)):
                u = int(inverse[idx])
                if u in target_of_u:
                    row[target_of_u[u]] += f
            w[k] = row
    if len(samples) == 1:
        u = int(inverse[samples[0]])
        if u in target_of_u:
            w[:, target_of_u[u]] = 1.0
    disp = np.stack(t_disp) if t_disp else np.zeros((0, base.shape[0], 3))
    D = disp[:, moving].reshape(K, len(moving) * 3)
    exact_frames = np.array([is_neutral[k] or int(inverse[k]) in target_of_u for k in range(T)])
    if K and not exact_frames.all():
        _refit_weights(w, D, traj.reshape(T, -1), ~exact_frames)
    for k in range(T):
        approx = (w[k] @ D).reshape(-1, 3) if K else np.zeros((len(moving), 3))
        d = np.linalg.norm(approx - traj[k], axis=1)
        err[k] = d.max() if len(moving) else 0.0
        sq[k] = (d**2).sum()
    stats = {
        "max_mm": float(err.max()) if T else 0.0,
        "rms_mm": float(np.sqrt(sq.sum() / (base.shape[0] * max(T, 1)))),
        "samples": [int(s) for s in samples],
        "distinct_frames": int(n_distinct),
        "per_frame_max_mm": [float(x) for x in err],
    }
    rig = Rig(t_names, ["sample"] * K, t_keys, disp)
    return rig, w, stats


def _refit_weights(w: np.ndarray, D: np.ndarray, X: np.ndarray, rows: np.ndarray) -> None:
    """Improve the blend weights ``w`` (T, K) of the frames ``rows`` in place: non-negative least
    squares ``min |w @ D - x|`` over all K sampled targets (D (K, p), X (T, p)), kept when its
    largest vertex error is below that of the two-sample blend. Solved on the K x K normal
    equations (G = D D^T = L L^T, then NNLS on L^T), so the cost does not grow with the mesh."""
    from scipy.optimize import nnls

    K = D.shape[0]
    G = D @ D.T
    G[np.diag_indices(K)] += 1e-9 * max(float(np.trace(G)) / K, 1e-30)
    L = np.linalg.cholesky(G)
    for k in np.nonzero(rows)[0]:
        y = np.linalg.solve(L, D @ X[k])
        wk, _ = nnls(L.T, y)
        old = np.linalg.norm((w[k] @ D - X[k]).reshape(-1, 3), axis=1).max()
        new = np.linalg.norm((wk @ D - X[k]).reshape(-1, 3), axis=1).max()
        if new < old:
            w[k] = wk


# --------------------------------------------------------------------------- glTF writing
_FLOAT, _UINT, _USHORT = 5126, 5125, 5123
_ARRAY, _ELEMENT = 34962, 34963


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, float) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@dataclass
class _Part:
    """One face group on its own vertices: ``vid`` (k,) global vertex indices, ``faces`` local."""

    name: str
    vid: np.ndarray
    faces: np.ndarray


def _parts(mesh: FaceMesh) -> list[_Part]:
    groups = [(k, np.asarray(v, np.int64)) for k, v in mesh.groups.items() if len(v)]
    covered = np.zeros(mesh.n_faces, bool)
    for _, f in groups:
        covered[f] = True
    if not groups:
        groups = [("head", np.arange(mesh.n_faces))]
    elif not covered.all():
        groups.append(("other", np.nonzero(~covered)[0]))
    out = []
    for name, fidx in groups:
        tri = mesh.faces[fidx]
        vid, local = np.unique(tri.reshape(-1), return_inverse=True)
        out.append(_Part(str(name), vid, local.reshape(-1, 3)))
    return out


class _Glb:
    """Accumulates a binary buffer, buffer views and accessors for pygltflib."""

    def __init__(self, name: str):
        import pygltflib as g

        self.g = g
        self.blob = bytearray()
        self.gltf = g.GLTF2(
            asset=g.Asset(version="2.0", generator=_GENERATOR),
            scene=0,
            scenes=[g.Scene(name=name, nodes=[])],
        )

    def view(self, data: bytes, target: int | None = None) -> int:
        pad = (-len(self.blob)) % 4
        self.blob.extend(b"\0" * pad)
        off = len(self.blob)
        self.blob.extend(data)
        self.gltf.bufferViews.append(
            self.g.BufferView(buffer=0, byteOffset=off, byteLength=len(data), target=target)
        )
        return len(self.gltf.bufferViews) - 1

    def accessor(
        self, arr: np.ndarray, kind: str, ctype: int, *, target=None, minmax=False, normalized=False
    ) -> int:
        arr = np.ascontiguousarray(arr)
        acc = self.g.Accessor(
            bufferView=self.view(arr.tobytes(), target),
            componentType=ctype,
            count=int(arr.shape[0]),
            type=kind,
            normalized=normalized or None,
        )
        if minmax:
            a2 = arr.reshape(arr.shape[0], -1)
            acc.min = [float(x) for x in a2.min(axis=0)]
            acc.max = [float(x) for x in a2.max(axis=0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def sparse_vec3(self, count: int, idx: np.ndarray, values: np.ndarray, *, minmax: bool) -> int:
        """A VEC3 float accessor of ``count`` zeros except ``values`` (k, 3) at ``idx`` (k,)."""
        g = self.g
        if len(idx) == 0:  # a sparse accessor needs at least one entry: store one zero
            idx = np.zeros(1, np.uint32)
            values = np.zeros((1, 3), np.float32)
        idx = np.ascontiguousarray(idx, np.uint32)
        values = np.ascontiguousarray(values, np.float32)
        sp = g.Sparse(
            count=int(len(idx)),
            indices=g.AccessorSparseIndices(
                bufferView=self.view(idx.tobytes()), componentType=_UINT
            ),
            values=g.AccessorSparseValues(bufferView=self.view(values.tobytes())),
        )
        acc = g.Accessor(
            componentType=_FLOAT, count=int(count), type="VEC3", sparse=sp, byteOffset=None
        )
        if minmax:
            lo = values.min(axis=0)
            hi = values.max(axis=0)
            if len(idx) < count:  # the implicit zeros count too
                lo, hi = np.minimum(lo, 0.0), np.maximum(hi, 0.0)
            acc.min = [float(x) for x in lo]
            acc.max = [float(x) for x in hi]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def node(self, **kw) -> int:
        self.gltf.nodes.append(self.g.Node(**kw))
        return len(self.gltf.nodes) - 1

    def to_bytes(self) -> bytes:
        self.gltf.buffers = [self.g.Buffer(byteLength=len(self.blob))]
        self.gltf.set_binary_blob(bytes(self.blob))
        data = self.gltf.save_to_bytes()
        return b"".join(data) if isinstance(data, (list, tuple)) else bytes(data)


class _NormalDeltas:
    """Vertex-normal changes of displaced meshes, recomputing only the faces that move.

    Same area-weighted normals as :func:`nurbsface.core.mesh.vertex_normals`."""

    def __init__(self, mesh: FaceMesh):
        v, f = mesh.vertices, mesh.faces
        self.v, self.f = v, f
        self.fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        acc = np.zeros_like(v)
        for k in range(3):
            np.add.at(acc, f[:, k], self.fn)
        self.acc = acc
        self.n0 = self._unit(acc)

    @staticmethod
    def _unit(a):
        ln = np.linalg.norm(a, axis=1)
        bad = ln < 1e-20
        out = a / np.where(bad, 1.0, ln)[:, None]
        out[bad] = (0.0, 0.0, 1.0)
        return out

    def delta(self, disp: np.ndarray) -> np.ndarray:
        moved = (np.abs(disp) > MOVE_EPS).any(axis=1)
        out = np.zeros_like(disp)
        if not moved.any():
            return out
        fsel = np.nonzero(moved[self.f].any(axis=1))[0]
        f = self.f[fsel]
        v = self.v + disp
        fn_new = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        dfn = fn_new - self.fn[fsel]
        verts = np.unique(f.reshape(-1))
        acc = np.zeros_like(self.v)
        for k in range(3):
            np.add.at(acc, f[:, k], dfn)
        new = self._unit(self.acc[verts] + acc[verts])
        out[verts] = new - self.n0[verts]
        return out


def _write_glb(
    scene,
    rig: Rig,
    anim: tuple[np.ndarray, np.ndarray] | None,
    *,
    unit_scale: float,
    interpolation: str = "LINEAR",
    extras: dict | None = None,
    progress: ProgressFn | None = None,
    normals: bool = True,
) -> tuple[bytes, dict]:
    mesh = scene.mesh
    b = _Glb(mesh.name or "head")
    g = b.g
    parts = _parts(mesh)
    neutral_normals = mesh.vertex_normals()
    colors = None
    if mesh.vertex_colors is not None and len(mesh.vertex_colors) == mesh.n_vertices:
        colors = _srgb_to_linear(mesh.vertex_colors).astype(np.float32)
    nd = _NormalDeltas(mesh) if normals and rig.n_targets else None
    moving = (
        (np.abs(rig.disp) > MOVE_EPS).any(axis=2)
        if rig.n_targets
        else np.zeros((0, mesh.n_vertices), bool)
    )
    ndeltas = []
    if nd is not None:
        for k in range(rig.n_targets):
            ndeltas.append(nd.delta(rig.disp[k]))
            report(progress, k + 1, rig.n_targets, "target normals")
    morphed = [p for p in parts if rig.n_targets and moving[:, p.vid].any()]
    static = [p for p in parts if p not in morphed]

    b.gltf.materials = [
        g.Material(
            name="skin",
            doubleSided=False,
            pbrMetallicRoughness=g.PbrMetallicRoughness(
                baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=0.0, roughnessFactor=0.6
            ),
        )
    ]

    def primitive(p: _Part, with_targets: bool):
        pos = mesh.vertices[p.vid].astype(np.float32)
        attrs = g.Attributes(
            POSITION=b.accessor(pos, "VEC3", _FLOAT, target=_ARRAY, minmax=True),
            NORMAL=b.accessor(
                neutral_normals[p.vid].astype(np.float32), "VEC3", _FLOAT, target=_ARRAY
            ),
        )
        if colors is not None:
            attrs.COLOR_0 = b.accessor(colors[p.vid], "VEC3", _FLOAT, target=_ARRAY)
        big = len(p.vid) > 65535
        ind = p.faces.reshape(-1).astype(np.uint32 if big else np.uint16)
        prim = g.Primitive(
            attributes=attrs,
            material=0,
            mode=4,
            indices=b.accessor(ind, "SCALAR", _UINT if big else _USHORT, target=_ELEMENT),
        )
        if with_targets:
            prim.targets = []
            for k in range(rig.n_targets):
                d = rig.disp[k][p.vid]
                dn = ndeltas[k][p.vid] if nd is not None else None
                sel = (np.abs(d) > MOVE_EPS).any(axis=1)
                if dn is not None:
                    sel |= (np.abs(dn) > 1e-6).any(axis=1)
                idx = np.nonzero(sel)[0]
                t = g.Attributes(
                    POSITION=b.sparse_vec3(len(p.vid), idx, d[idx].astype(np.float32), minmax=True)
                )
                if dn is not None:
                    t.NORMAL = b.sparse_vec3(
                        len(p.vid), idx, dn[idx].astype(np.float32), minmax=False
                    )
                prim.targets.append(t)
        return prim

    root = b.node(
        name="nurbsface", scale=[unit_scale] * 3 if unit_scale != 1.0 else None, children=[]
    )
    b.gltf.scenes[0].nodes = [root]
    head_node = None
    if morphed or not static:
        prims = [primitive(p, True) for p in morphed]
        gm = g.Mesh(
            name="head",
            primitives=prims,
            weights=[0.0] * rig.n_targets,
            extras={"targetNames": list(rig.names)},
        )
        b.gltf.meshes.append(gm)
        head_node = b.node(name="head", mesh=len(b.gltf.meshes) - 1)
        b.gltf.nodes[root].children.append(head_node)
    for p in static:
        b.gltf.meshes.append(g.Mesh(name=p.name, primitives=[primitive(p, False)]))
        n = b.node(name=p.name, mesh=len(b.gltf.meshes) - 1)
        b.gltf.nodes[root].children.append(n)
    n_keys = 0
    duration = 0.0
    if anim is not None and head_node is not None and rig.n_targets and len(anim[0]) >= 2:
        t, w = anim
        t = np.asarray(t, np.float32)
        if np.any(np.diff(t) <= 0):
            raise NurbsfaceError("animation key times must increase")
        inp = b.accessor(t, "SCALAR", _FLOAT, minmax=True)
        out = b.accessor(np.asarray(w, np.float32).reshape(-1), "SCALAR", _FLOAT)
        b.gltf.animations.append(
            g.Animation(
                name="timeline",
                samplers=[g.AnimationSampler(input=inp, output=out, interpolation=interpolation)],
                channels=[
                    g.AnimationChannel(
                        sampler=0, target=g.AnimationChannelTarget(node=head_node, path="weights")
                    )
                ],
            )
        )
        n_keys = len(t)
        duration = float(t[-1])
    b.gltf.extras = dict(extras or {})
    info = {
        "vertices": int(sum(len(p.vid) for p in parts)),
        "morphed_primitives": [p.name for p in morphed],
        "static_meshes": [p.name for p in static],
        "targets": list(rig.names),
        "keys": n_keys,
        "duration": duration,
    }
    return b.to_bytes(), info


def export_glb(
    scene,
    path,
    *,
    per_muscle: bool = False,
    baked: bool = False,
    expressions: bool = False,
    fps: float | None = None,
    progress: ProgressFn | None = None,
    force: bool = False,
    max_targets: int = 64,
    tolerance: float = 0.01,
    unit_scale: float = 0.001,
    levels=(1.0,),
    measure_error: bool = True,
) -> dict:
    """Write ``scene`` as a binary glTF 2.0 file (layout in the module docstring).

    per_muscle : add one target per muscle (``deform({m: 1}) - neutral``)
    levels : in-between intensities of the AU/muscle targets (:func:`au_rig`), e.g. (0.25, 0.5)
    baked : targets are sampled frames of the exact deformation (``max_targets`` at most; the
        greedy sampling stops once blending errs less than ``tolerance`` model units)
    expressions : the FACS table's expressions as targets and a short animation cycling
        through them (:data:`EXPRESSION_PERIOD` s each), instead of the AU rig and the timeline
    fps : animation key rate (default: the timeline's fps, as :meth:`Scene.frame_times`); keys at
        every frame, LINEAR
    unit_scale : scale of the root node (model mm -> glTF metres)

    A timeline with nothing on it gives targets and no animation. Returns a summary dict:
    ``path, bytes, vertices, targets, keys, duration, mode`` and ``rig_error`` (per-AU rig vs
    exact, :func:`rig_error`) or ``baked_error`` (the baked rig vs exact at the frames).
    """
    path = _check_target(path, force)
    if expressions and baked:
        raise NurbsfaceError(
            "--expressions and --baked do not combine (expression targets are exact)"
        )
    if max_targets < 1:
        raise NurbsfaceError(f"max_targets must be >= 1, got {max_targets}")
    fps = float(fps or scene.project.timeline.fps)
    empty = timeline_is_empty(scene)
    times = _times(scene, fps)
    summary: dict = {"path": str(path)}
    extras = {
        "generator": _GENERATOR,
        "units": "model units (mm) scaled by the root node",
        "fps": fps,
    }
    anim: tuple[np.ndarray, np.ndarray] | None
    if expressions:
        rig = expression_rig(scene)
        anim = _expression_animation(rig.n_targets)
        summary["mode"] = "expressions"
    elif baked:
        if empty:
            raise NurbsfaceError(
                "nothing to bake: the project's timeline is empty "
                "(export the AU rig or --expressions instead)"
            )
        rig, w, stats = _bake(scene, times, max_targets, tolerance, progress)
        if rig.n_targets == 0:
            raise NurbsfaceError(
                "nothing to bake: no frame of the timeline moves the face "
                "(are the project's lip-sync gains empty?)"
            )
        anim = (times, w)
        summary["mode"] = "baked"
        summary["baked_error"] = {k: v for k, v in stats.items() if k != "per_frame_max_mm"}
        summary["baked_error"]["per_frame_max_mm"] = stats["per_frame_max_mm"]
    else:
        rig = au_rig(
            scene, None if empty else times, per_muscle=per_muscle, levels=levels, progress=progress
        )
        anim = None if empty else (times, _rig_weights(scene, rig, times))
        summary["mode"] = "au-rig"
        if measure_error and not empty:
            summary["rig_error"] = rig_error(scene, times, rig=rig, progress=progress)
    extras["mode"] = summary["mode"]
    data, info = _write_glb(
        scene, rig, anim, unit_scale=unit_scale, extras=extras, progress=progress
    )
    with atomic_path(path, force=force) as tmp:
        tmp.write_bytes(data)
    summary.update(info)
    summary["bytes"] = len(data)
    summary["notes"] = list(rig.notes)
    return summary


# --------------------------------------------------------------------------- CSV
def _csv_lip_track(scene):
    """The project's lip track for the CSV: the scene's, or the lip source's own when it is
    switched off (after a bake the keys drive the head, but the video's parameters are still
    the project's); None without a lip source."""
    if scene.lip_track is not None:
        return scene.lip_track
    lip = scene.project.timeline.lip_source
    if lip is None:
        return None
    try:
        return lip.track
    except (NurbsfaceError, OSError):
        return None


def lip_csv_columns(track) -> tuple[str, ...]:
    """The lip parameters the CSV writes for ``track``: :data:`LIP_COLUMNS` and the shape
    measures (``lift``, ``thickness``: :data:`nurbsface.core.lipsync.SHAPE_PARAMS`) when the
    track has them."""
    from .lipsync import SHAPE_PARAMS, track_arrays

    arrays, _ = track_arrays(track)
    extra = tuple(
        k
        for k in SHAPE_PARAMS
        if k not in LIP_COLUMNS and k in arrays and np.isfinite(arrays[k]).any()
    )
    return LIP_COLUMNS + extra


def _lip_columns(scene, times) -> dict[str, np.ndarray] | None:
    """Lip-track parameters at the project's frame ``times`` (NaN where no lips / no frame)."""
    track = _csv_lip_track(scene)
    if track is None:
        return None
    from .lipsync import track_arrays

    arrays, found = track_arrays(track)
    lip = scene.project.timeline.lip_source
    off = float(getattr(lip, "offset", 0.0) or 0.0)
    idx = np.round((np.asarray(times) + off) * float(track.fps)).astype(int)
    ok = (idx >= 0) & (idx < len(found))
    out = {}
    for k in lip_csv_columns(track):
        col = np.full(len(times), np.nan)
        a = arrays.get(k)
        if a is not None:
            sel = ok.copy()
            sel[ok] &= found[idx[ok]]
            col[sel] = a[idx[sel]]
        out[k] = col
    return out


def export_csv(
    scene,
    path,
    *,
    fps: float | None = None,
    progress: ProgressFn | None = None,
    force: bool = False,
) -> dict:
    """One row per frame: ``frame, time`` (s), ``AU<n>`` intensity per AU of the FACS table,
    one column per muscle activation, and ``lip_w, lip_h1, lip_h2, lip_x_off, lip_delta,
    lip_gap`` (video pixels; empty where the track has no lips), plus ``lip_lift`` (mouth widths)
    and ``lip_thickness`` (pixels) when the track has them, whenever the project has a lip track
    (also one switched off by a bake: :func:`lip_csv_columns`).
    Returns ``{"path", "rows", "columns"}``."""
    path = _check_target(path, force)
    times = _times(scene, fps)
    au_vals = scene.au_values_many(times)
    aus = sorted(set(scene.facs.aus) | set(au_vals), key=_au_sort)
    names = list(scene.muscles.names)
    acts = _activation_matrix(scene, times)
    lips = _lip_columns(scene, times)
    header = ["frame", "time"] + [f"AU{a}" for a in aus] + names
    lip_keys = tuple(lips) if lips is not None else ()
    header += [f"lip_{k}" for k in lip_keys]
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(header)

    def num(x: float) -> str:
        return "" if not np.isfinite(x) else f"{x:.6g}"

    zeros = np.zeros(len(times))
    for i, t in enumerate(times):
        row = [str(i), f"{t:.6f}"]
        row += [num(float(np.asarray(au_vals.get(a, zeros))[i])) for a in aus]
        row += [num(float(v)) for v in acts[i]]
        row += [num(float(lips[k][i])) for k in lip_keys] if lips is not None else []
        wr.writerow(row)
        report(progress, i + 1, len(times), "csv rows")
    with atomic_path(path, force=force) as tmp:
        tmp.write_text(buf.getvalue(), encoding="utf-8")
    return {"path": str(path), "rows": len(times), "columns": header}


# --------------------------------------------------------------------------- sequences
def _obj_faces_text(mesh: FaceMesh, parts: Sequence[tuple[str, np.ndarray]]) -> str:
    """The ``g``/``f`` part of a frame's OBJ (the same for every frame)."""
    chunks = []
    for name, fidx in parts:
        chunks.append(f"g {name}")
        chunks.append(_fmt_rows("f", mesh.faces[fidx] + 1, "%d %d %d"))
    return "\n".join(chunks) + "\n"


def _obj_vertices_text(vertices: np.ndarray, colors: np.ndarray | None) -> str:
    if colors is not None:
        return _fmt_rows("v", np.hstack([vertices, colors]), "%.5f %.5f %.5f %.4f %.4f %.4f")
    return _fmt_rows("v", vertices, "%.5f %.5f %.5f")


def _fmt_rows(tag: str, arr: np.ndarray, fmt: str) -> str:
    buf = io.StringIO()
    np.savetxt(buf, arr, fmt=f"{tag} {fmt}")
    return buf.getvalue().rstrip("\n")


def _obj_parts(mesh: FaceMesh) -> list[tuple[str, np.ndarray]]:
    groups = [(k, np.asarray(v, np.int64)) for k, v in mesh.groups.items() if len(v)]
    covered = np.zeros(mesh.n_faces, bool)
    for _, f in groups:
        covered[f] = True
    if not groups:
        return [("head", np.arange(mesh.n_faces))]
    if not covered.all():
        groups.append(("other", np.nonzero(~covered)[0]))
    return groups


def export_obj_sequence(
    scene,
    folder,
    *,
    fps: float | None = None,
    colors: bool = True,
    progress: ProgressFn | None = None,
    force: bool = False,
) -> dict:
    """One OBJ per frame, ``frame_00000.obj`` ..., model units, the mesh's face groups as ``g``
    groups (faces listed group by group; vertex order = the mesh's), vertex colours as
    ``v x y z r g b`` (0-1, the convention Blender/MeshLab read) when the mesh has them."""
    folder = _check_target(folder, force)
    times = _times(scene, fps)
    names = list(scene.muscles.names)
    acts = _activation_matrix(scene, times)
    mesh = scene.mesh
    parts = _obj_parts(mesh)
    col = None
    if colors and mesh.vertex_colors is not None and len(mesh.vertex_colors) == mesh.n_vertices:
        col = np.asarray(mesh.vertex_colors, float) / 255.0
    files = []
    faces_text = _obj_faces_text(mesh, parts)
    with atomic_folder(folder, force=force, pattern="frame_*.obj") as tmp:
        for i, t in enumerate(times):
            v = scene.muscles.deform(_acts_dict(names, acts[i]))
            name = f"frame_{i:05d}.obj"
            with open(tmp / name, "w", encoding="utf-8") as fh:
                fh.write(f"# nurbsface frame {i} time {t:.6f} s (model units, mm)\n")
                fh.write(_obj_vertices_text(v, col) + "\n")
                fh.write(faces_text)
            files.append(name)
            report(progress, i + 1, len(times), "obj frames")
    return {"path": str(folder), "frames": len(files), "files": files}


def export_png_sequence(
    scene,
    folder,
    *,
    fps: float | None = None,
    size=None,
    view=None,
    antialias: bool = True,
    progress: ProgressFn | None = None,
    force: bool = False,
) -> dict:
    """One PNG per frame, ``frame_00000.png`` ..., rendered with the project's render settings
    (``size``/``view`` override them)."""
    import cv2

    from .render import OffscreenRenderer

    folder = _check_target(folder, force)
    rs = scene.project.render
    size = tuple(size or rs.size)
    view = view or rs.view
    times = _times(scene, fps)
    names = list(scene.muscles.names)
    acts = _activation_matrix(scene, times)
    files = []
    with (
        atomic_folder(folder, force=force, pattern="frame_*.png") as tmp,
        OffscreenRenderer(
            scene.mesh, size, view, background=rs.background, antialias=antialias
        ) as r,
    ):
        for i in range(len(times)):
            img = r.render(scene.muscles.deform(_acts_dict(names, acts[i])))
            name = f"frame_{i:05d}.png"
            if not cv2.imwrite(str(tmp / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                raise NurbsfaceError(f"{folder / name}: could not encode the image")
            files.append(name)
            report(progress, i + 1, len(times), "png frames")
    return {"path": str(folder), "frames": len(files), "files": files, "size": list(size)}


def export_mp4(
    scene,
    path,
    *,
    fps: float | None = None,
    size=None,
    view=None,
    progress: ProgressFn | None = None,
    force: bool = False,
) -> dict:
    """The render of the timeline (:func:`nurbsface.core.scene.render_animation`), atomic, with
    the video's audio when the timeline is the video's (``"audio"``: its file, or None)."""
    from .scene import animation_audio, render_animation

    path = _check_target(path, force)
    audio = animation_audio(scene.project)
    n = render_animation(
        scene, path, fps=fps, size=size, view=view, progress=progress, force=force, audio_from=audio
    )
    return {"path": str(path), "frames": int(n), "audio": None if audio is None else str(audio)}
