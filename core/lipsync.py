"""Lip parameters drive the mouth muscles (Tang et al. eq. 13, ``weight = S * p``), and the
fidelity of the 3D result measured against the video.

Method: docs/method.md section 7, decided here as follows.

**Normalisation by a neutral reference.** Per frame the video gives ``p = (w, h1, h2, x_off,
delta, gap)`` in pixels. A neutral reference ``p0`` (a chosen frame, or the median of the most
relaxed frames: the ones with the smallest mouth opening and lip heights, see
:func:`neutral_reference`) turns them into dimensionless changes that do not depend on face size or
camera distance::

    q_w     = w / w0 - 1                                  (relative widening)
    q_h1    = (h1 - h1_0) / (2 w0)                        (in mouth widths)
    q_h2    = (h2 - h2_0) / (2 w0)
    q_gap   = (gap - gap0) / (2 w0)
    q_x_off = (x_off - x_off0) / (2 w0)
    q_delta = delta - delta0

method.md's eq. (13) divides each parameter by its own neutral value; that is unstable for the gap
(zero at rest) and for thin lips, so heights are measured in units of the neutral mouth width
instead (the same unit the accuracy targets use).

**The gain matrix S** is sparse and data (:class:`Gains`, stored in the project). Each row maps
signed parts of the normalised parameters (``"w+"`` is ``max(q_w, 0)``, ``"w-"`` is
``max(-q_w, 0)``, ...) to a muscle activation, clipped to [0, 1]. The pattern follows the paper's
table with the anatomy deciding where the extracted text is doubtful:

- width up (w+) -> zygomaticus major and risorius, both sides (their lateral pulls add); the
  paper's "ZM + DAO" for the width is not taken: the depressor anguli oris on the width pulled a
  broad smile's corners down on the head (an open smile read as dismay), so it answers to the
  corner lift only (lift-, below); width down (w-) -> orbicularis oris (pucker);
- upper-lip height up (h1+) -> levator labii superioris (it lifts the upper lip; the paper's
  "h1 -> mentalis" is the swap method.md suspects: mentalis has no insertion in the upper lip);
- lower-lip height up (h2+) -> depressor labii inferioris (draws the lower lip down), lower-lip
  height down (h2-) -> mentalis (raises and protrudes the lower lip);
- x_off (Cupid's-bow offset) down -> orbicularis oris (rounding);
- delta (lower-lip shape) -> mentalis, small;
- the inner mouth opening (gap+) -> the jaw (AU 26/27), which the outer contour alone cannot give;
- corner lift (issue 11; :mod:`nurbsface.core.lips.shape`: the corners' height above the upper
  lip's inner midline, in mouth widths) up (lift+) -> zygomaticus major (a smile), down (lift-)
  -> depressor anguli oris (a frown); the lip-height features are taken net of it (``h1 +
  lift``, ``h2 - lift``: the heights are measured from the corner line, so moved corners alone
  change them), so corners and lips answer to their own muscles (:func:`features`); a fall
  of the corners counts only beyond what the opening does by itself on this head (the jaw row
  already drags the head's corners down, :attr:`Gains.lift_per_gap`); rounding (round+: the lips' thickness per mouth width
  rising, the width falling while the lips stay thick) -> orbicularis oris (a pucker).

**The joint solve** (issue 11; the default gains carry the head's response table,
:class:`LipTable`): ``S f`` is the expression the gains read into a frame, but a linear map
cannot follow the head's non-linear, coupled lips (the zygomaticus lifts the corners 0.92
mouth widths per unit activation at 0.01 and 0.23 at 0.5, the jaw drags them down, every
corner muscle widens the mouth). So per frame the activations of all the mapped groups, the
jaw included, are solved together (:func:`solve_joint`): the head's picture-space width, lip
heights, opening and corner lift (the table's per-group displacements summed, measured as
the video is) matched to the track's, each residual counted in the tolerance the project
holds that measure to (:data:`JOINT_TOLERANCE`), with a small pull toward ``S f``
(:data:`JOINT_REG`) for what the five features do not decide. Bounded Levenberg-Marquardt,
vectorised over frames; a few ms for one live frame.

**Fidelity.** The same parameters are measured on the 3D result (:func:`measure_3d`): the lip
landmarks of the deformed head are projected through the render camera
(:mod:`nurbsface.core.camera`) into pixels, normalised by the neutral head's own measurement the
same way, and compared frame by frame with the video's normalised parameters. Errors: ``w`` as a
difference of relative widths (a relative error), heights and the gap in mouth widths.

**Calibration** (:func:`calibrate`), beyond the paper: the 3D response of each mapped muscle is
measured (finite differences around rest and a secant to full activation), per frame the
activations that best reproduce the video are solved by bounded least squares, and the rows of S
are fitted to those activations by non-negative least squares on the sparse pattern.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from .camera import Camera, project, view_camera
from .jsonio import Reader, check_header, read_json
from .mesh import FaceMesh

PARAMS = ("w", "h1", "h2", "x_off", "delta", "gap")
#: mouth-shape measures of :mod:`nurbsface.core.lips.shape` (optional: old tracks and callers
#: without them get zero features): corner lift (mouth widths), lip thickness (pixels)
SHAPE_PARAMS = ("lift", "thickness")
FEATURES = (
    "w+",
    "w-",
    "h1+",
    "h1-",
    "h2+",
    "h2-",
    "x_off+",
    "x_off-",
    "delta+",
    "delta-",
    "gap+",
    "lift+",
    "lift-",
    "round+",
)
#: the features of the shape measures (fitted after the others, :func:`derive_default_gains`)
SHAPE_FEATURES = ("lift+", "lift-", "round+")
#: the muscles of the mouth corners (issue 11): refitted with the corner features
CORNER_GROUPS = ("zygomaticus_major", "risorius", "depressor_anguli_oris", "orbicularis_oris")
#: what the fidelity measurement compares
FIDELITY_PARAMS = ("w", "h1", "h2", "gap")
#: what calibration and the default gains fit: the fidelity parameters, the corner lift and the
#: rounding (normalised, :func:`normalise`)
FIT_PARAMS = FIDELITY_PARAMS + ("lift", "round")
LIP_LANDMARKS = (
    "mouth_corner_l",
    "mouth_corner_r",
    "upper_lip_top",
    "upper_lip_bottom",
    "lower_lip_top",
    "lower_lip_bottom",
)


# --------------------------------------------------------------------------- track access
def track_arrays(track) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per-frame arrays of a lip track (a LipTrack, its dict, or a list of frames / frame dicts).

    Returns ``({param: (T,) float64}, found: (T,) bool)`` over :data:`PARAMS` and
    :data:`SHAPE_PARAMS`; frames not found hold NaN. Tracks written before the shape measures
    existed get ``lift``/``thickness`` computed from their stored fit (``gap_center``, ``h1_mid``;
    NaN when those are missing too).
    """
    from .lips.shape import corner_lift, lip_thickness

    frames = getattr(track, "frames", None)
    if frames is None:
        frames = track["frames"] if isinstance(track, Mapping) else list(track)
    t = len(frames)
    extra = ("gap_center", "h1_mid")
    out = {k: np.full(t, np.nan) for k in PARAMS + SHAPE_PARAMS + extra}
    found = np.zeros(t, bool)
    for i, fr in enumerate(frames):
        get = fr.get if isinstance(fr, Mapping) else lambda k, fr=fr: getattr(fr, k, None)
        if not get("found"):
            continue
        found[i] = True
        for k in PARAMS + SHAPE_PARAMS + extra:
            v = get(k)
            out[k][i] = np.nan if v is None else float(v)
    found &= np.isfinite(out["w"]) & (np.nan_to_num(out["w"]) > 0)
    gc, h1m = out.pop("gap_center"), out.pop("h1_mid")
    miss = found & ~np.isfinite(out["lift"])
    if miss.any():
        out["lift"][miss] = corner_lift(out["w"][miss], out["gap"][miss], gc[miss])
    miss = found & ~np.isfinite(out["thickness"])
    if miss.any():
        h1 = np.where(np.isfinite(h1m), h1m, out["h1"])
        out["thickness"][miss] = lip_thickness(h1[miss], out["h2"][miss], out["gap"][miss])
    return out, found


def neutral_reference(
    arrays: dict[str, np.ndarray],
    found: np.ndarray,
    frame: int | None = None,
    fraction: float = 0.2,
) -> dict[str, float]:
    """The neutral lip parameters ``p0``.

    ``frame`` given: that frame's values (it must be a found frame). Otherwise the median over
    the most relaxed ``fraction`` of the found frames, ranked by ``(h1 + h2 + 2 gap) / w`` (the
    mouth closed and the lips least stretched vertically). Raises ValueError when no frame has
    lips.
    """
    idx = np.nonzero(found)[0]
    if len(idx) == 0:
        raise ValueError("the lip track has no frame with lips: no neutral reference")
    if frame is not None:
        if not (0 <= frame < len(found)) or not found[frame]:
            raise ValueError(f"neutral frame {frame} has no lips")
        sel = np.array([frame])
    else:
        a = arrays
        score = (
            np.nan_to_num(a["h1"][idx])
            + np.nan_to_num(a["h2"][idx])
            + 2 * np.nan_to_num(a["gap"][idx])
        ) / a["w"][idx]
        k = max(1, int(round(fraction * len(idx))))
        sel = idx[np.argsort(score, kind="stable")[:k]]
    return {
        p: float(np.nanmedian(arrays[p][sel])) if np.any(np.isfinite(arrays[p][sel])) else 0.0
        for p in PARAMS + SHAPE_PARAMS
        if p in arrays
    }


def normalise(arrays: Mapping[str, np.ndarray], p0: Mapping[str, float]) -> dict[str, np.ndarray]:
    """Dimensionless changes from neutral (module docstring). Arrays in, arrays out.

    The shape measures, when both ``arrays`` and ``p0`` have them (else NaN, i.e. zero
    features): ``q_lift = lift - lift0`` (corner lift, already in mouth widths) and the rounding
    ``q_round = thickness / (2 w) - thickness0 / (2 w0)``: the lips' thickness per mouth width
    rising means the width falls while the lips stay thick (a pucker, an "oo"); a smile thins
    and widens the lips (negative), a jaw opening leaves it about unchanged.
    """
    w0 = float(p0["w"])
    if not w0 > 0:
        raise ValueError("neutral half-width must be > 0")
    w = np.asarray(arrays["w"], float)
    q = {"w": w / w0 - 1.0}
    for k in ("h1", "h2", "gap", "x_off"):
        q[k] = (np.asarray(arrays[k], float) - float(p0[k])) / (2 * w0)
    q["delta"] = np.asarray(arrays["delta"], float) - float(p0["delta"])
    nan = np.full(np.shape(w), np.nan)
    q["lift"] = (
        np.asarray(arrays["lift"], float) - float(p0["lift"])
        if "lift" in arrays and "lift" in p0
        else nan
    )
    if "thickness" in arrays and "thickness" in p0:
        with np.errstate(invalid="ignore", divide="ignore"):
            q["round"] = np.asarray(arrays["thickness"], float) / (2 * w) - float(
                p0["thickness"]
            ) / (2 * w0)
    else:
        q["round"] = nan.copy()
    return q


def features(q: Mapping[str, np.ndarray], lift_per_gap: float = 0.0) -> dict[str, np.ndarray]:
    """Signed parts of the normalised parameters (the columns of S); NaN or absent -> 0.

    ``lift_per_gap`` (:attr:`Gains.lift_per_gap`, <= 0: the head's own corner lift per unit
    of opening when its jaw drops): a jaw that opens drags the corners down relative to the
    upper lip's inner midline, on a face and on the head alike, and the head's jaw row does
    that by itself. So the frown feature is the fall *beyond* the opening's own drag,
    ``lift- = max(lift_per_gap * gap+ - lift, 0)``: counting the drag again would pull the
    corners down twice on every open vowel. The rise stays counted from the corner line as
    measured (``lift+ = max(lift, 0)``): corners that fall less than the head's jaw would make
    them are not taken for a smile (holding them up would widen the mouth on every vowel).
    0 (the default): the lift as measured on both sides.

    The lip heights are measured from the corner line, so corners that rise by ``lift`` lower
    ``h1`` and deepen ``h2`` by as much with the lips themselves unmoved (geometry). The
    lip-height features are the heights of the lips themselves: ``h1 + lift`` and
    ``h2 - lift`` (``lift`` NaN or absent: 0, the heights as measured), so a frown's or a
    smile's corner motion drives the corner muscles (lift-/lift+) and not, a second time, the
    lip muscles (levator, mentalis, depressor labii), whose rows would otherwise fight the
    corner rows (an ill-posed fit: :func:`derive_default_gains`).
    """
    f = {}
    lift = np.nan_to_num(np.asarray(q["lift"], float)) if "lift" in q else 0.0
    for k in ("w", "h1", "h2", "x_off", "delta", "lift"):
        if k not in q:
            f[k + "+"] = f[k + "-"] = np.zeros_like(np.asarray(q["w"], float))
            continue
        v = np.nan_to_num(np.asarray(q[k], float))
        if k == "h1":
            v = v + lift
        elif k == "h2":
            v = v - lift
        f[k + "+"] = np.maximum(v, 0.0)
        f[k + "-"] = np.maximum(-v, 0.0)
    f["gap+"] = np.maximum(np.nan_to_num(np.asarray(q["gap"], float)), 0.0)
    drag = min(float(lift_per_gap), 0.0)
    if drag and "lift" in q:
        f["lift-"] = np.maximum(drag * f["gap+"] - lift, 0.0)
    r = q.get("round")
    f["round+"] = (
        np.maximum(np.nan_to_num(np.asarray(r, float)), 0.0)
        if r is not None
        else np.zeros_like(f["gap+"])
    )
    return f


# --------------------------------------------------------------------------- gains
@dataclass
class Gains:
    """The sparse gain matrix S: ``rows[muscle][feature] = gain`` (activation per unit feature).

    ``neutral_frame``: the frame used as the neutral reference (``None``: the most relaxed frames,
    ``relaxed_fraction`` of them). ``lift_per_gap``: the head's own corner-lift change per unit
    of opening through its jaw (<= 0, measured on the head by :func:`derive_default_gains`);
    the frown feature counts the corners' fall beyond it (:func:`features`). Optional in files
    (0: the lift as measured, the behaviour of records written before it existed).
    ``response``: the head's tabulated lip response (:class:`LipTable`); with it (the default
    gains) the activations are the joint solve (:func:`joint_activations`: the head's lip
    features matched to the track's, regularised toward ``S f``); without it (records written
    before it, a caller's hand-made matrix) they are ``clip(S f, 0, 1)``.
    """

    rows: dict[str, dict[str, float]] = field(default_factory=dict)
    neutral_frame: int | None = None
    relaxed_fraction: float = 0.2
    lift_per_gap: float = 0.0
    response: LipTable | None = None

    def features(self, q: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """:func:`features` with this matrix's :attr:`lift_per_gap`."""
        return features(q, self.lift_per_gap)

    def activations(self, q: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The muscle activations of normalised lip parameters ``q`` (:func:`activations`)."""
        return activations(self, q)

    def to_dict(self) -> dict:
        d = {
            "rows": {
                m: {f: float(g) for f, g in sorted(r.items())} for m, r in sorted(self.rows.items())
            },
            "neutral_frame": self.neutral_frame,
            "relaxed_fraction": float(self.relaxed_fraction),
            "lift_per_gap": float(self.lift_per_gap),
        }
        if self.response is not None:
            d["response"] = self.response.to_dict()
        return d

    #: the fields of a stored gains record (``project["gains"]``, the default-gains file's "gains")
    FIELDS = ("rows", "neutral_frame", "relaxed_fraction")
    #: fields a record may also have (records written before them lack them)
    OPTIONAL = ("lift_per_gap", "response")

    @classmethod
    def from_dict(
        cls, d: object, source="gains", field: str = "gains", complete: bool = False
    ) -> Gains:
        """Validate and build (FileFormatError naming ``source`` and ``field.rows.<muscle>``).
        ``complete``: every field of :attr:`FIELDS` must be there (a saved project's record);
        else only ``rows`` (the others default)."""
        r = Reader(source)
        obj = r.obj(
            d,
            field,
            required=cls.FIELDS if complete else ("rows",),
            optional=cls.FIELDS + cls.OPTIONAL,
        )
        out: dict[str, dict[str, float]] = {}
        for m, row in r.obj(obj["rows"], f"{field}.rows", opaque=True).items():
            r.obj(row, f"{field}.rows.{m}", opaque=True)
            out[m] = {}
            for f, g in row.items():
                if f not in FEATURES:
                    r.fail(
                        f"{field}.rows.{m}",
                        f"unknown lip feature {f!r} (one of {', '.join(FEATURES)})",
                    )
                out[m][f] = r.number(g, f"{field}.rows.{m}.{f}")
        nf = r.optional(obj.get("neutral_frame"), f"{field}.neutral_frame", r.integer, lo=0)
        rf = r.number(
            obj.get("relaxed_fraction", 0.2),
            f"{field}.relaxed_fraction",
            lo=0.0,
            lo_open=True,
            hi=1.0,
        )
        lpg = r.number(obj.get("lift_per_gap", 0.0), f"{field}.lift_per_gap", lo=-1.0, hi=0.0)
        resp = r.optional(obj.get("response"), f"{field}.response", LipTable.read, r)
        return cls(out, nf, rf, lpg, resp)

    def matrix(self, muscles: list[str]) -> np.ndarray:
        """Dense S of shape (len(muscles), len(FEATURES))."""
        s = np.zeros((len(muscles), len(FEATURES)))
        for i, m in enumerate(muscles):
            for f, g in self.rows.get(m, {}).items():
                s[i, FEATURES.index(f)] = g
        return s


def activations_from_features(
    gains: Gains, feats: Mapping[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """``a_m(t) = clip(sum_f S_mf feat_f(t), 0, 1)`` for every muscle row of S: (T,) arrays."""
    out = {}
    for m, row in gains.rows.items():
        a = np.zeros_like(next(iter(feats.values())), dtype=float)
        for f, g in row.items():
            a = a + g * feats[f]
        out[m] = np.clip(a, 0.0, 1.0)
    return out


def activations(gains: Gains, q: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The muscle activations (T,) per muscle of normalised lip parameters ``q`` (T,).

    Without :attr:`Gains.response`: ``a = clip(S f, 0, 1)`` (:func:`activations_from_features`).
    With it (the default gains): the joint solve (:func:`joint_activations`): per frame the
    activations whose head, through its tabulated response, matches the track's width, lip
    heights, opening and corner lift together, regularised toward ``S f``."""
    if gains.response is None:
        return activations_from_features(gains, gains.features(q))
    return joint_activations(gains, q)


# --------------------------------------------------------------------------- the joint solve
#: the head's picture-space lip features the joint solve (:func:`solve_joint`) matches to the
#: track's, all in mouth widths (the neutral corner-to-corner distance): ``w`` (``q_w``, the
#: change of the corner-to-corner distance), ``h1``/``h2`` (the lip heights above / below the
#: corner line), ``gap`` (the opening) and ``lift`` (the corners above the upper lip's inner
#: midline). They fix the six lip landmarks up to the mouth's position and roll (the rounding
#: is ``h1 + h2 - gap`` at the midline per width: not a feature of its own)
JOINT_PARAMS = ("w", "h1", "h2", "gap", "lift")
#: the accuracy the project holds each of them to (mouth widths): the lip tracker's bars
#: against the reference (issue 10: w 6 % relative, i.e. 0.06 in ``q_w``; h1 6 %, h2 8 %, gap 8 %
#: of the mouth width) and issue 11's corner-lift error (0.015 mouth widths). Each residual is
#: counted in its own tolerance (weight ``1 / tol^2``): the head is asked to be equally
#: within tolerance on every feature. Where it cannot match them all (the built-in head's
#: upper lip stays thicker than a speaker's in an open smile, so its corner lift above the
#: inner midline and its upper lip's outer height cannot both be the speaker's), the error
#: goes where the tolerance is widest, not onto the corner lift that reads as the expression
JOINT_TOLERANCE = (0.06, 0.06, 0.08, 0.08, 0.015)
#: the regularisation toward the linear mapping's activations (``S f``, the expression the
#: gains read into the frame), in tolerances of feature error per unit of activation: moving
#: a group over its whole range away from ``S f`` costs as much as missing one feature by half
#: its tolerance. A tie-breaker for what the five features do not decide (six solved groups),
#: not a brake on what they do: the head-vs-reference correlations are flat from 0.2 to 1
#: (benchmarks/lipsync_fidelity.py); the own-track errors grow with it (single_face gap
#: 0.17 / 0.38 / 0.59 % at 0.2 / 0.5 / 1), and at 0.5 they stay below the linear mapping's
JOINT_REG = 0.5
#: the groups the solve leaves at the linear mapping's activations: the orbicularis oris (a
#: pucker) and the mentalis (the chin raising and protruding the lower lip) act mostly in
#: depth and on the lips' shape between the six landmarks, which the front view's features
#: do not see; free, the fit used their small in-plane side effects as knobs (a pucker with a
#: raised chin lowers the upper lip's inner midline, a fake corner lift: closed smiles became
#: pouts). They answer to their own features (``w-``, ``round+``, ``x_off-``, ``h2-``,
#: ``delta+``) through S
JOINT_HELD = ("orbicularis_oris", "mentalis")
#: at most this many outer Gauss-Newton (Levenberg-Marquardt damped) iterations: each
#: evaluates the table at the frames' activations and at one step per group (the Jacobian by
#: forward differences); on the shared clips every frame is within 1e-3 of its 60-iteration
#: solution after 15-20 and most stop after 5-8 (JOINT_TOL)
JOINT_ITERS = 20
#: a frame has converged when an accepted step moves no group by JOINT_TOL (activation), or
#: its damping passed JOINT_DAMP_MAX (no step lowers its cost)
JOINT_TOL = 1e-4
JOINT_DAMP_MAX = 1e6
#: the forward-difference step of the Jacobian (activation); the table is piecewise linear
#: between levels 0.0025 apart near 0, so the step sees the slope of the segment it starts in
JOINT_STEP = 1e-3
#: the initial Levenberg-Marquardt damping (tolerances^2 per activation^2, added to the
#: regularisation): a rejected step multiplies it by 10, an accepted one divides it by 3
JOINT_DAMP = 0.03
#: frames per block of the solve (memory: a block's table call gathers JOINT_CHUNK x (G + 1)
#: x G x 6 x 2 displacements, 7 MB of float64 for eight groups)
JOINT_CHUNK = 1024


def joint_targets(q: Mapping[str, np.ndarray], n: int) -> np.ndarray:
    """(n, len(JOINT_PARAMS)) targets of the joint solve from normalised lip parameters ``q``
    (a parameter absent or NaN on a frame: that residual is not used)."""
    cols = []
    for k in JOINT_PARAMS:
        v = q.get(k)
        cols.append(np.full(n, np.nan) if v is None else np.broadcast_to(np.asarray(v, float), n))
    return np.stack(cols, axis=1)


def solve_joint(
    table: LipTable,
    target: np.ndarray,
    A_ref: np.ndarray,
    reg: float | None = None,
    iters: int | None = None,
) -> np.ndarray:
    """Group activations (T, G) in [0, 1] whose head matches the track's lip features.

    Per frame ``t`` minimises, over the activations ``a`` of the groups not in
    :data:`JOINT_HELD` in the box [0, 1] (the held ones stay at ``A_ref``),

        sum_k ((q_k(a) - target[t, k]) / tol_k)^2  +  reg^2 |a - A_ref[t]|^2

    with ``q(a)`` the head's normalised picture-space lip parameters (:meth:`LipTable.q`: the
    groups' tabulated displacements summed, measured as the video is), ``k`` over
    :data:`JOINT_PARAMS` (``target`` (T, K) in that order, mouth widths; NaN: not used),
    ``tol`` :data:`JOINT_TOLERANCE`, ``A_ref`` (T, G, ``table.groups`` order) the linear
    mapping's activations (the regularisation and the start) and ``reg`` default
    :data:`JOINT_REG`. Levenberg-Marquardt: each iteration linearises ``q`` (forward
    differences, :data:`JOINT_STEP`, all groups in one table call) and solves the damped,
    box-bounded quadratic exactly (:func:`_box_qp`); a step that does not lower a frame's cost
    is refused and that frame's damping raised; a frame stops when it has converged
    (:data:`JOINT_TOL`), all after at most ``iters`` (:data:`JOINT_ITERS`). Vectorised over
    frames (blocks of :data:`JOINT_CHUNK`); deterministic. Frames with no target keep ``A_ref``.
    """
    reg = JOINT_REG if reg is None else float(reg)
    iters = JOINT_ITERS if iters is None else int(iters)
    target = np.asarray(target, float)
    A_ref = np.clip(np.asarray(A_ref, float), 0.0, 1.0)
    out = A_ref.copy()
    for b0 in range(0, len(target), JOINT_CHUNK):
        sl = slice(b0, min(b0 + JOINT_CHUNK, len(target)))
        out[sl] = _solve_block(table, target[sl], A_ref[sl], float(reg), int(iters))
    return out


def _solve_block(table, target, A_ref, reg, iters):
    T, G = A_ref.shape
    free = np.array([g not in JOINT_HELD for g in table.groups], bool)
    sw = 1.0 / np.asarray(JOINT_TOLERANCE, float)
    use = np.isfinite(target)
    live = use.any(axis=1)
    if not live.any() or not free.any():
        return A_ref.copy()
    tgt = np.nan_to_num(target[live])
    use = use[live]
    full = A_ref[live]  # the held groups stay here
    ref = full[:, free]  # the solved groups' linear-mapping activations (n, F)
    n, F = ref.shape
    eye = np.eye(F)

    def feats(X, s):  # solved groups X (m, F) or (m, P, F) of frames s -> features (..., K)
        A = full[s] if X.ndim == 2 else np.repeat(full[s][:, None, :], X.shape[1], axis=1)
        A[..., free] = X
        q = table.q(A)
        return np.stack([q[k] for k in JOINT_PARAMS], axis=-1)

    def resid(Fq, s):  # (m, K) of frames s -> residual in tolerances (m, K), unused targets 0
        return np.where(use[s], (Fq - tgt[s]) * sw, 0.0)

    def cost(X, r, s):
        return (r**2).sum(axis=1) + reg**2 * ((X - ref[s]) ** 2).sum(axis=1)

    def probe(X, s):  # the features at X (m, F) and one forward step per group, one table call
        h = np.where(X + JOINT_STEP <= 1.0, JOINT_STEP, -JOINT_STEP)  # backward at the bound
        P = np.concatenate([X[:, None, :], X[:, None, :] + eye[None] * h[:, None, :]], axis=1)
        Fq = feats(P, s)  # (m, F + 1, K)
        J = np.where(use[s, None, :], (Fq[:, 1:] - Fq[:, :1]) * sw, 0.0) / h[..., None]
        return resid(Fq[:, 0], s), np.swapaxes(J, 1, 2)  # (m, K), (m, K, F)

    every = np.arange(n)
    a = ref.copy()
    r, J = probe(a, every)
    c = cost(a, r, every)
    mu = np.full(n, JOINT_DAMP)
    todo = every  # the frames not converged yet
    for _ in range(iters):
        if not len(todo):
            break
        s = todo
        H = np.einsum("nkg,nkh->ngh", J[s], J[s]) + (reg**2 + mu[s])[:, None, None] * eye
        grad = np.einsum("nkg,nk->ng", J[s], r[s]) + reg**2 * (a[s] - ref[s])
        a_new = np.clip(a[s] + _box_qp(H, grad, -a[s], 1.0 - a[s]), 0.0, 1.0)
        r_new, J_new = probe(a_new, s)
        c_new = cost(a_new, r_new, s)
        ok = c_new < c[s]  # a step that does not lower the cost is refused, the damping raised
        moved = np.abs(a_new - a[s]).max(axis=1)
        a[s[ok]], r[s[ok]], J[s[ok]], c[s[ok]] = a_new[ok], r_new[ok], J_new[ok], c_new[ok]
        mu[s] = np.where(ok, mu[s] / 3.0, mu[s] * 10.0)
        # converged: an accepted step below JOINT_TOL, or no step lowers the cost any more
        todo = s[~((ok & (moved < JOINT_TOL)) | (mu[s] > JOINT_DAMP_MAX))]
    out = A_ref.copy()
    sol = full.copy()
    sol[:, free] = a
    out[live] = sol
    return out


def _box_qp(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Per row, ``argmin_d 0.5 d^T H d + g^T d`` subject to ``lo <= d <= hi`` for positive
    definite ``H`` (n, G, G), ``g``, ``lo <= 0 <= hi`` (n, G): a primal active-set method
    (Nocedal & Wright, algorithm 16.3) vectorised over rows, from ``d = 0`` (feasible) with the
    variables on a bound that the gradient pushes outward held there (a muscle at rest that
    the cost would push below rest: most of them on most frames): solve on the free
    variables; if the step leaves the box, go as far as it allows and hold the blocking
    variable at its bound; else free the held variable whose multiplier has the wrong sign,
    until none has (exact; at most 3 G rounds are allowed, G = 8 groups here)."""
    n, G = g.shape
    d = np.zeros((n, G))
    fixed = ((lo >= 0) & (g > 0)) | ((hi <= 0) & (g < 0))
    done = np.zeros(n, bool)
    eye = np.eye(G)
    rows = np.arange(n)
    for _ in range(3 * G + 1):
        act = ~done
        if not act.any():
            break
        # the free variables' Newton step with the held ones where they are
        Hm = np.where(fixed[:, :, None] | fixed[:, None, :], eye, H)
        dx = np.where(fixed, d, 0.0)
        rhs = np.where(fixed, d, -(g + np.einsum("ngh,nh->ng", H, dx)))
        step = np.linalg.solve(Hm, rhs[..., None])[..., 0] - d
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(step < 0, (lo - d) / step, (hi - d) / step)
        room = np.where(fixed | (step == 0), np.inf, room)
        j = np.argmin(room, axis=1)
        alpha = np.minimum(room[rows, j], 1.0)
        blocked = act & (alpha < 1.0)
        d = np.where(act[:, None], d + alpha[:, None] * step, d)
        b = np.nonzero(blocked)[0]
        if len(b):  # the blocking variable onto its bound, held there
            jb = j[b]
            d[b, jb] = np.where(step[b, jb] < 0, lo[b, jb], hi[b, jb])
            fixed[b, jb] = True
        # unblocked: optimal on this working set; free a held variable the cost pulls inward
        st = act & ~blocked
        grad = np.einsum("ngh,nh->ng", H, d) + g
        wrong = np.where(fixed, np.where(d == lo, -grad, grad), -np.inf)
        k = np.argmax(wrong, axis=1)
        release = st & (wrong[rows, k] > 1e-12)
        fixed[rows[release], k[release]] = False
        done |= st & ~release
    return np.clip(d, lo, hi)


def joint_activations(gains: Gains, q: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The muscle activations of the joint solve (:func:`solve_joint`) with ``gains``'s
    response table: the linear mapping's (``S f``, every row) regularise and start it; every
    muscle of a table group gets its group's solved activation, the others keep ``S f``."""
    table = gains.response
    assert table is not None
    acts = activations_from_features(gains, gains.features(q))
    n = len(np.atleast_1d(np.asarray(q["w"], float)))
    A_ref = table.group_matrix(acts, n)
    A = solve_joint(table, joint_targets(q, n), A_ref)
    names = list(acts)
    out = dict(acts)
    for gi, g in enumerate(table.groups):
        for m in group_members(g, names):
            out[m] = A[:, gi].copy()
    return out


class LipTable:
    """A head's lip response in the picture, tabulated once per head (a few hundred deforms).

    For each mapped muscle group ``g`` (:data:`PATTERN`, all its muscles together) and activation
    ``levels[k]`` (denser near 0, where the response bends most): the displacement of the six
    lip landmarks (:data:`LIP_LANDMARKS`) as the lip-sync camera sees them, ``disp[g, k]``
    (6, 2), in units of the neutral half-width (so the table is scale-free and travels with the
    gains). Muscle displacements add up in 3D (:class:`LipResponse`), and for lip-sized moves
    the projection is linear enough that they add in the picture too (on the built-in head the
    corner lift of random activations up to 0.6 of all groups at once is within 0.003 mouth
    widths of the exact 3D sum's), so any combination of activations gives the landmarks as the
    neutral ones plus a sum of interpolated displacements, and :func:`measure_2d` then gives
    every lip parameter, the interactions of the measure (the corner line moving, the width
    dividing the heights) included. Stored in :attr:`Gains.response`.

    ``groups``: the group names; ``levels`` (K,) from 0 to 1; ``neutral`` (6, 2); ``disp``
    (G, K, 6, 2).
    """

    #: activation levels of a built table: quadratic spacing, 0.0025 apart near 0, 0.1 near 1
    LEVELS = np.linspace(0.0, 1.0, 21) ** 2

    def __init__(self, groups, levels, neutral, disp):
        self.groups = list(groups)
        self.levels = np.asarray(levels, float)
        self.neutral = np.asarray(neutral, float)
        self.disp = np.asarray(disp, float)
        # per level segment, the displacement per unit activation (G, K - 1, 6, 2)
        self._slope = np.diff(self.disp, axis=1) / np.diff(self.levels)[None, :, None, None]
        m = measure_2d(*(self.neutral[i] for i in range(6)))
        self.p0 = neutral_3d(m)

    @classmethod
    def from_head(
        cls, mesh: FaceMesh, deform: DeformFn, names, camera: Camera, size=(640, 640)
    ) -> LipTable:
        """Tabulate ``mesh``'s lip response through ``camera`` (the lip-sync panel's)."""
        idx = lip_landmarks(mesh)
        base = np.asarray(mesh.vertices, float)[idx]
        p_base = project(base, camera, size)
        m = measure_2d(*(p_base[i] for i in range(6)))
        w0, c0 = float(m["w"]), np.asarray(m["center"], float)
        if not w0 > 0:
            raise ValueError(f"{mesh.name}: the mouth corners coincide in the lip-sync view")
        groups = [g for g in PATTERN if group_members(g, names)]
        levels = cls.LEVELS
        disp = np.zeros((len(groups), len(levels), len(idx), 2))
        for gi, g in enumerate(groups):
            mem = group_members(g, names)
            for k, a in enumerate(levels[1:], start=1):
                v = np.asarray(deform({m_: float(a) for m_ in mem}), float)[idx]
                disp[gi, k] = (project(v, camera, size) - p_base) / w0
        return cls(groups, levels, (p_base - c0) / w0, disp)

    def group_matrix(self, acts: Mapping[str, np.ndarray], n: int) -> np.ndarray:
        """(n, G) group activations: the mean of each group's muscles in ``acts`` (0 if none)."""
        A = np.zeros((n, len(self.groups)))
        names = list(acts)
        for gi, g in enumerate(self.groups):
            mem = group_members(g, names)
            if mem:
                A[:, gi] = np.clip(np.mean([np.asarray(acts[m], float) for m in mem], axis=0), 0, 1)
        return A

    def points(self, A: np.ndarray) -> np.ndarray:
        """Group activations (..., G) -> landmarks (..., 6, 2) in neutral half-widths (every
        group's displacement linear between the levels, all groups in one gather)."""
        A = np.clip(np.asarray(A, float), 0.0, 1.0)
        lv = self.levels
        k = np.clip(np.searchsorted(lv, A, side="right") - 1, 0, len(lv) - 2)  # (..., G)
        g = np.arange(len(self.groups))
        d = self.disp[g, k] + (A - lv[k])[..., None, None] * self._slope[g, k]  # (..., G, 6, 2)
        return self.neutral + d.sum(axis=-3)

    def q_points(self, pts: np.ndarray) -> dict[str, np.ndarray]:
        """Normalised lip parameters (:func:`normalise`) of landmarks from :meth:`points`."""
        m = measure_2d(*(pts[..., i, :] for i in range(6)))
        zero = np.zeros(np.shape(m["w"]))
        m.update(x_off=zero, delta=zero)
        return normalise(m, self.p0)

    def q(self, A: np.ndarray) -> dict[str, np.ndarray]:
        """Normalised lip parameters of group activations (..., G)."""
        return self.q_points(self.points(A))

    def to_dict(self) -> dict:
        return {
            "groups": list(self.groups),
            "levels": [round(float(x), 6) for x in self.levels],
            "neutral": np.round(self.neutral, 6).tolist(),
            "disp": {g: np.round(self.disp[gi], 6).tolist() for gi, g in enumerate(self.groups)},
        }

    @classmethod
    def read(cls, d, field: str, r: Reader) -> LipTable:
        """Validate a stored table (FileFormatError naming ``field``)."""
        obj = r.obj(d, field, required=("groups", "levels", "neutral", "disp"))
        groups = [
            r.choice(g, f"{field}.groups", tuple(PATTERN))
            for g in r.array(obj["groups"], f"{field}.groups")
        ]
        levels = r.numbers(obj["levels"], f"{field}.levels", (None,))
        if len(levels) < 2 or levels[0] != 0.0 or levels[-1] != 1.0 or np.any(np.diff(levels) <= 0):
            r.fail(f"{field}.levels", "must rise strictly from 0 to 1")
        neutral = r.numbers(obj["neutral"], f"{field}.neutral", (len(LIP_LANDMARKS), 2))
        dd = r.obj(obj["disp"], f"{field}.disp", required=groups)
        disp = (
            np.stack(
                [
                    r.numbers(dd[g], f"{field}.disp.{g}", (len(levels), len(LIP_LANDMARKS), 2))
                    for g in groups
                ]
            )
            if groups
            else np.zeros((0, len(levels), len(LIP_LANDMARKS), 2))
        )
        if measure_2d(*(neutral[i] for i in range(6)))["w"] <= 0:
            r.fail(f"{field}.neutral", "the mouth corners coincide")
        return cls(groups, levels, neutral, disp)


# --------------------------------------------------------------------------- 3D measurement
def lip_landmarks(mesh: FaceMesh) -> np.ndarray:
    """Vertex indices of :data:`LIP_LANDMARKS` (ValueError naming the missing ones)."""
    missing = [k for k in LIP_LANDMARKS if k not in mesh.landmarks]
    if missing:
        raise ValueError(f"{mesh.name}: lip landmarks missing: {', '.join(missing)}")
    return np.array([mesh.landmarks[k] for k in LIP_LANDMARKS])


def measure_2d(corner_l, corner_r, upper_top, upper_bottom, lower_top, lower_bottom) -> dict:
    """Lip parameters from six image points (pixels, y down), the reference files' conventions.

    (..., 2) arrays in, arrays out: ``w`` half the corner distance; ``h1`` the height of the top of
    the upper lip above the corner line; ``h2`` the depth of the bottom of the lower lip below it;
    ``gap`` the opening between the inner lip edges along the corner-line normal (>= 0);
    ``lift`` the corner lift (:mod:`nurbsface.core.lips.shape`: the corners' height above the
    upper lip's inner midline point ``upper_bottom``, in mouth widths); ``thickness`` the upper
    plus lower lip heights at the midline (pixels); ``center`` and ``angle_deg``.
    """
    cl, cr = np.asarray(corner_l, float), np.asarray(corner_r, float)
    centre = (cl + cr) / 2
    axis = cl - cr  # from the image's left corner (subject's right) to the right one
    half = np.linalg.norm(axis, axis=-1) / 2
    ax = axis / (2 * half)[..., None]
    up = np.stack([ax[..., 1], -ax[..., 0]], axis=-1)  # normal pointing up in the image (y down)

    def height(p):
        return np.einsum("...i,...i->...", np.asarray(p, float) - centre, up)

    gap = height(upper_bottom) - height(lower_top)
    h_ub = height(upper_bottom)
    thick = (height(upper_top) - h_ub) + (height(lower_top) - height(lower_bottom))
    return {
        "w": half,
        "h1": height(upper_top),
        "h2": -height(lower_bottom),
        "gap": np.maximum(gap, 0.0),
        "lift": -h_ub / (2 * half),
        "thickness": np.maximum(thick, 0.0),
        "center": centre,
        "angle_deg": np.degrees(np.arctan2(ax[..., 1], ax[..., 0])),
    }


def measure_points(pts: np.ndarray, camera: Camera, size: tuple[int, int]) -> dict:
    """The lip parameters, in pixels, of the six lip landmark positions ``(..., 6, 3)`` as the
    render camera sees them (:func:`camera.project`, then :func:`measure_2d`)."""
    pts = np.asarray(pts, float)
    flat = project(pts.reshape(-1, 3), camera, size).reshape(pts.shape[:-1] + (2,))
    return measure_2d(*(flat[..., i, :] for i in range(6)))


def measure_3d(mesh: FaceMesh, vertices: np.ndarray, camera: Camera, size: tuple[int, int]) -> dict:
    """The lip parameters of a (deformed) head ``(n, 3)`` or ``(T, n, 3)`` in pixels
    (:func:`measure_points` of its lip landmarks); :class:`LipMeasurer` normalises them."""
    return measure_points(np.asarray(vertices, float)[..., lip_landmarks(mesh), :], camera, size)


class LipMeasurer:
    """The one measurer of the 3D lips: the six lip landmarks of a head as the render camera
    sees them -> the normalised lip parameters (the same ``q`` as the video's, :func:`normalise`,
    against the neutral head's own measurement).

    ``q_points(pts)``: lip landmark positions ``(6, 3)`` or ``(T, 6, 3)``; ``q(vertices)``: whole
    meshes ``(n, 3)`` or ``(T, n, 3)``; ``errors(q_video, q_3d, found)``: the per-frame fidelity.
    Used by the lip-sync render, the editor's fidelity read-out, the gain fit and
    :func:`measure_result`.
    """

    def __init__(self, mesh: FaceMesh, camera: Camera, size: tuple[int, int]):
        self.idx = lip_landmarks(mesh)
        self.camera = camera
        self.size: tuple[int, int] = (size[0], size[1])
        self.neutral_points = np.asarray(mesh.vertices, float)[self.idx]
        neutral = self._measure(self.neutral_points)
        self.p0 = neutral_3d(neutral)

    def _measure(self, pts: np.ndarray) -> dict:
        return measure_points(pts, self.camera, self.size)

    def q_points(self, pts: np.ndarray) -> dict[str, np.ndarray]:
        """Normalised lip parameters of lip landmark positions (6, 3) or (T, 6, 3)."""
        m = self._measure(pts)
        zero = np.zeros(np.shape(m["w"]))
        m.update(x_off=zero, delta=zero)
        return normalise(m, self.p0)

    def q(self, vertices: np.ndarray) -> dict[str, np.ndarray]:
        """Normalised lip parameters of a head ``(n, 3)`` or heads ``(T, n, 3)``."""
        return self.q_points(np.asarray(vertices, float)[..., self.idx, :])

    @staticmethod
    def errors(
        q_video: Mapping[str, np.ndarray], q_3d: Mapping[str, np.ndarray], found: np.ndarray
    ) -> dict[str, np.ndarray]:
        return fidelity_errors(q_video, q_3d, found)


def fidelity_errors(
    q_video: Mapping[str, np.ndarray], q_3d: Mapping[str, np.ndarray], found: np.ndarray
) -> dict[str, np.ndarray]:
    """Per-frame absolute differences of the normalised parameters (NaN where no lips)."""
    out = {}
    for k in FIDELITY_PARAMS:
        e = np.abs(np.asarray(q_3d[k], float) - np.asarray(q_video[k], float))
        out[k] = np.where(found, e, np.nan)
    return out


def summarise(errors: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Median of each per-frame error over the frames with lips."""
    return {
        k: float(np.nanmedian(v)) if np.any(np.isfinite(v)) else float("nan")
        for k, v in errors.items()
    }


# --------------------------------------------------------------------------- the driver
DeformFn = Callable[[dict[str, float]], np.ndarray]


@dataclass
class LipSyncResult:
    """Everything one lip-sync run computed, per frame (T frames)."""

    found: np.ndarray  # (T,) bool
    p0: dict[str, float]  # neutral video parameters (pixels)
    q_video: dict[str, np.ndarray]  # normalised video parameters
    activations: dict[str, np.ndarray]  # muscle -> (T,) activation in [0, 1]
    q_3d: dict[str, np.ndarray] | None = None
    errors: dict[str, np.ndarray] | None = None

    def activation_at(self, t: int) -> dict[str, float]:
        return {m: float(a[t]) for m, a in self.activations.items()}

    def report(self) -> dict:
        """JSON-ready fidelity report: medians and per-frame errors."""
        rep = {
            "format": "nurbsface-lipsync-report",
            "version": 1,
            "frames": int(len(self.found)),
            "frames_with_lips": int(self.found.sum()),
            "neutral_video": self.p0,
            "units": {
                "w": "relative to the neutral half-width",
                "h1": "mouth widths",
                "h2": "mouth widths",
                "gap": "mouth widths",
            },
        }
        errors, q_3d = self.errors, self.q_3d
        if errors is not None:
            assert q_3d is not None  # filled together with errors (measure_result)
            rep["median_error"] = summarise(errors)
            rep["per_frame"] = [
                {
                    "frame": i,
                    "found": bool(self.found[i]),
                    **(
                        {k: round(float(errors[k][i]), 6) for k in FIDELITY_PARAMS}
                        if self.found[i]
                        else {}
                    ),
                    **(
                        {
                            "video": {
                                k: round(float(self.q_video[k][i]), 6) for k in FIDELITY_PARAMS
                            },
                            "head": {k: round(float(q_3d[k][i]), 6) for k in FIDELITY_PARAMS},
                        }
                        if self.found[i]
                        else {}
                    ),
                }
                for i in range(len(self.found))
            ]
        return rep


#: Frames without lips (no face, a covered mouth): the last activations are held for
#: EASE_HOLD_S seconds, then eased to neutral over EASE_OUT_S seconds; when the lips come back the
#: head eases from where it was to the measured mouth over EASE_IN_S seconds. Eases are
#: smoothstep (3 s^2 - 2 s^3) blends, so neither the activations nor their rate jump (no snap in
#: the side-by-side video, in baked keys or in the timeline). Seconds, not frames: the same
#: motion at any frame rate.
EASE_HOLD_S = 0.1
EASE_OUT_S = 0.2
EASE_IN_S = 0.1


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def frame_times(track, n: int) -> np.ndarray:
    """Times (seconds) of the ``n`` frames of a track: the frames' own ``time`` fields, else
    ``index / fps`` (a LipTrack's or its dict's ``fps``; 25 when there is none)."""
    fps = getattr(track, "fps", None)
    if fps is None and isinstance(track, Mapping):
        fps = track.get("fps")
    frames = getattr(track, "frames", None)
    if frames is None:
        frames = track["frames"] if isinstance(track, Mapping) else list(track)
    try:
        t = np.array([float(f["time"] if isinstance(f, Mapping) else f.time) for f in frames[:n]])
        if len(t) == n and np.all(np.isfinite(t)) and np.all(np.diff(t) > 0):
            return t
    except (KeyError, TypeError, ValueError, AttributeError):
        pass
    return np.arange(n) / float(fps or 25.0)


def ease_missing(
    acts: Mapping[str, np.ndarray],
    found: np.ndarray,
    times: np.ndarray,
    hold: float = EASE_HOLD_S,
    ease_out: float = EASE_OUT_S,
    ease_in: float = EASE_IN_S,
) -> dict[str, np.ndarray]:
    """Activations (T,) per muscle with the frames without lips filled (module constants
    EASE_*): held, then eased to zero; the first frames with lips after a gap (or after the
    clip's start without lips) ease in from the filled value. Vectorised over frames."""
    found = np.asarray(found, bool)
    t = np.asarray(times, float)
    n = len(found)
    idx = np.arange(n)
    last_found = np.maximum.accumulate(np.where(found, idx, -1))
    last_missing = np.maximum.accumulate(np.where(~found, idx, -1))
    has = last_found >= 0
    lf = np.maximum(last_found, 0)
    e_out = t - t[lf]
    k_out = np.where(has, 1.0 - _smoothstep((e_out - hold) / max(ease_out, 1e-9)), 0.0)
    lm = np.maximum(last_missing, 0)
    w_in = np.where(last_missing >= 0, _smoothstep((t - t[lm]) / max(ease_in, 1e-9)), 1.0)
    out = {}
    for m, a in acts.items():
        a = np.where(found, np.asarray(a, float), 0.0)
        filled = np.where(found, a, k_out * a[lf])  # missing frames: hold, ease out
        out[m] = np.where(found, w_in * a + (1.0 - w_in) * filled[lm], filled)
    return out


def drive(
    track,
    gains: Gains,
    *,
    hold: float = EASE_HOLD_S,
    ease_out: float = EASE_OUT_S,
    ease_in: float = EASE_IN_S,
) -> LipSyncResult:
    """Muscle activations for every frame of a lip track. The corner lift is first taken
    through a centred running median (:func:`~nurbsface.core.lips.shape.smooth_lift`, method.md
    §7.6). Frames without lips hold the last activations and ease to neutral
    (:func:`ease_missing`; ``ease_out=0`` and ``hold=0`` snap to neutral as before)."""
    from .lips.shape import smooth_lift

    arrays, found = track_arrays(track)
    times = frame_times(track, len(found))
    # the corner lift, the noisiest measure, gets a centred running median (spikes out,
    # onsets kept: lips/shape.py) before anything is derived from it
    arrays["lift"] = smooth_lift(arrays["lift"], found, times)
    p0 = neutral_reference(arrays, found, gains.neutral_frame, gains.relaxed_fraction)
    q = normalise(arrays, p0)
    acts = activations(gains, q)
    acts = ease_missing(acts, found, times, hold, ease_out, ease_in)
    return LipSyncResult(found, p0, q, acts)


def measure_result(
    result: LipSyncResult,
    mesh: FaceMesh,
    deform: DeformFn,
    camera: Camera,
    size: tuple[int, int],
    progress=None,
) -> LipSyncResult:
    """Deform the head at every frame, measure its lips, fill ``q_3d`` and ``errors``."""
    from .progress import report

    meas = LipMeasurer(mesh, camera, size)
    t = len(result.found)
    pts = np.repeat(meas.neutral_points[None], t, axis=0)
    for i in range(t):
        if result.found[i]:
            pts[i] = deform(result.activation_at(i))[meas.idx]
        report(progress, i + 1, t, "measuring the 3D lips")
    result.q_3d = meas.q_points(pts)
    result.errors = meas.errors(result.q_video, result.q_3d, result.found)
    return result


def neutral_3d(measured: Mapping) -> dict[str, float]:
    """The neutral reference of a head's own lip measurement (:func:`measure_3d` of the rest
    mesh): its pixels for :func:`normalise`, no Cupid's-bow offset or shape exponent."""
    return {k: float(measured[k]) for k in ("w", "h1", "h2", "gap") + SHAPE_PARAMS} | {
        "x_off": 0.0,
        "delta": 0.0,
    }


def lip_timeline_fn(track, result: LipSyncResult):
    """The per-frame activations of a lip-sync result as a timeline source (``lip_fn`` of
    :meth:`Timeline.evaluate_many`): frame k at k / fps, linear between frames."""
    from .timeline import sampled_fn

    times = np.arange(len(result.found)) / float(track.fps)
    return sampled_fn(times, result.activations)


def bake_lip_tracks(
    track,
    result: LipSyncResult,
    offset: float = 0.0,
    tolerance: float = 0.01,
    interp: str = "linear",
):
    """The lip-driven activations as editable muscle keyframe tracks (for
    ``commands.BakeLipTrack``): one track per driven muscle, within ``tolerance`` of every frame,
    on timeline time (track time minus the lip source's ``offset``)."""
    from .timeline import bake_tracks

    times = np.arange(len(result.found)) / float(track.fps) - float(offset)
    keep = times >= 0
    acts = {m: np.asarray(a)[keep] for m, a in result.activations.items() if np.any(a > 1e-4)}
    return bake_tracks(times[keep], acts, "muscle", tolerance, interp)


def drive_for(project, track, known=None, gains: Gains | None = None) -> LipSyncResult | None:
    """The lip-sync result of ``track`` with the project's gains (:func:`gains_for`), restricted
    to the muscle names ``known``; None when the track has no frame with lips."""
    if track is None or not any(f.found for f in track.frames):
        return None
    result = drive(track, gains if gains is not None else gains_for(project))
    if known is not None:
        known = set(known)
        result.activations = {m: a for m, a in result.activations.items() if m in known}
    return result


class LipStream:
    """The streaming driver (live mode): one lip frame at a time -> muscle activations, with
    the same normalisation and gains as :func:`drive`.

    The neutral reference is the median of the most relaxed ``gains.relaxed_fraction`` of the
    frames seen so far (:func:`neutral_reference`), frozen once ``warmup`` frames with lips were
    seen (a live source has no "whole track" to rank). Frames without lips hold and then ease
    to neutral, and the lips coming back ease in, exactly as :func:`ease_missing` does offline
    (the same EASE_* seconds, from each frame's ``time``).
    """

    WARMUP = 12  # found frames before the running neutral reference is frozen

    def __init__(
        self, gains: Gains, known=None, warmup: int = WARMUP, fraction: float | None = None
    ):
        self.gains = gains
        self.known = None if known is None else set(known)
        self.warmup = int(warmup)
        self.fraction = float(gains.relaxed_fraction if fraction is None else fraction)
        self.rows: list[dict[str, float]] = []
        self.p0: dict[str, float] | None = None
        self._ease = StreamEase()

    def push(self, frame) -> dict[str, float]:
        """Activations for one LipFrame (or frame dict)."""
        arrays, found = track_arrays([frame])
        t = float(frame["time"] if isinstance(frame, Mapping) else frame.time)
        if not found[0] or any(not np.isfinite(arrays[k][0]) for k in PARAMS):
            return self._ease(None, t)
        p0 = self.p0
        if p0 is None:
            self.rows.append({k: float(arrays[k][0]) for k in PARAMS + SHAPE_PARAMS})
            seen = {k: np.array([r[k] for r in self.rows]) for k in PARAMS + SHAPE_PARAMS}
            p0 = neutral_reference(seen, np.ones(len(self.rows), bool), None, self.fraction)
            if len(self.rows) >= self.warmup:
                self.p0 = p0
        acts = activations(self.gains, normalise(arrays, p0))
        return self._ease(
            {m: float(a[0]) for m, a in acts.items() if self.known is None or m in self.known}, t
        )


class StreamEase:
    """:func:`ease_missing` one frame at a time: ``ease(acts, t)`` with ``acts`` the measured
    activations of a frame with lips, or None for a frame without; returns the activations to
    show. Same constants and formulas, so a stream and a whole track ease identically."""

    def __init__(
        self, hold: float = EASE_HOLD_S, ease_out: float = EASE_OUT_S, ease_in: float = EASE_IN_S
    ):
        self.hold, self.ease_out, self.ease_in = hold, ease_out, ease_in
        self.last: dict[str, float] | None = None  # measured activations of the last lips
        self.t_found = 0.0
        self.t_missing: float | None = None
        self.filled: dict[str, float] = {}  # what the last frame without lips showed

    def __call__(self, acts: dict[str, float] | None, t: float) -> dict[str, float]:
        if acts is None:
            if self.last is None:
                self.filled = {}
            else:
                k = 1.0 - float(
                    _smoothstep(np.array((t - self.t_found - self.hold) / max(self.ease_out, 1e-9)))
                )
                self.filled = {m: k * v for m, v in self.last.items()}
            self.t_missing = t
            return dict(self.filled)
        w = (
            1.0
            if self.t_missing is None
            else float(_smoothstep(np.array((t - self.t_missing) / max(self.ease_in, 1e-9))))
        )
        out = {
            m: w * acts.get(m, 0.0) + (1.0 - w) * self.filled.get(m, 0.0)
            for m in set(acts) | set(self.filled)
        }
        self.last, self.t_found = dict(acts), t
        return out


def default_camera(mesh: FaceMesh) -> Camera:
    """The camera of the lip-sync panel (the mouth well visible)."""
    return view_camera(mesh, "lower-face")


# --------------------------------------------------------------------------- gains: defaults and calibration
#: the sparse pattern of S: muscle group -> the lip features it may respond to. A group is one
#: unknown for both sides (the video's lip parameters are symmetric measures).
PATTERN: dict[str, tuple[str, ...]] = {
    "zygomaticus_major": ("w+", "lift+"),
    "risorius": ("w+",),
    "depressor_anguli_oris": ("lift-",),
    "orbicularis_oris": ("w-", "x_off-", "round+"),
    "levator_labii_superioris": ("h1+",),
    "depressor_labii_inferioris": ("h2+", "gap+"),
    "mentalis": ("h2-", "delta+"),
    "jaw": ("gap+",),
}
#: each group's primary feature and its share of it (the default gains)
PRIMARY: dict[str, tuple[str, float]] = {
    "zygomaticus_major": ("w+", 0.6),
    "risorius": ("w+", 0.4),
    "depressor_anguli_oris": ("lift-", 1.0),
    "orbicularis_oris": ("w-", 1.0),
    "levator_labii_superioris": ("h1+", 1.0),
    "depressor_labii_inferioris": ("h2+", 1.0),
    "mentalis": ("h2-", 1.0),
    "jaw": ("gap+", 1.0),
}
_FEATURE_PARAM = {"w": "w", "h1": "h1", "h2": "h2", "gap": "gap"}


def group_members(group: str, names) -> list[str]:
    """The muscles of a group present in a muscle set: ``name``, or ``name_l`` and ``name_r``."""
    names = list(names)
    if group in names:
        return [group]
    return [n for n in (f"{group}_l", f"{group}_r") if n in names]


def response_matrix(
    mesh: FaceMesh, deform: DeformFn, names, camera: Camera, size, level: float = 0.5
) -> tuple[list[str], np.ndarray]:
    """How each muscle group moves the 3D lips: ``J[k, g] = d q_k / d a_g`` (secant from rest to
    ``level``), k over :data:`FIT_PARAMS`. Returns (groups present, J (6, G))."""
    meas = LipMeasurer(mesh, camera, size)
    groups, cols = [], []
    for g in PATTERN:
        mem = group_members(g, names)
        if not mem:
            continue
        q = meas.q(deform({m: level for m in mem}))
        groups.append(g)
        cols.append([float(q[k]) / level for k in FIT_PARAMS])
    return groups, np.array(cols).T


def default_gains() -> Gains:
    """The shipped default gains for the built-in head (resources/lipsync_gains.json, made by
    :func:`derive_default_gains`; ``python -m nurbsface.core.lipsync`` regenerates it)."""
    from ..resources import resource_path

    p = resource_path(DEFAULT_GAINS_FILE)
    data = check_header(read_json(p, "gains file"), p, GAINS_FORMAT, GAINS_VERSION, "gains file")
    return Gains.from_dict(data.get("gains"), p)


def gains_for(project, mesh: FaceMesh | None = None, muscles=None) -> Gains:
    """The gains S a project drives its head with: the project's own, or (when it has no rows)
    the default gains: measured on ``mesh`` with ``muscles`` (:func:`derive_default_gains`) when a
    head other than the built-in one is given, else the shipped defaults."""
    if project is not None and project.gains.rows:
        return project.gains
    if mesh is not None and muscles is not None and not _is_builtin(mesh):
        return derive_default_gains(mesh, muscles.deform, muscles.names)
    return default_gains()


def _is_builtin(mesh: FaceMesh) -> bool:
    from .head import DEFAULT_HEAD_NAME

    return mesh.source is None and mesh.name == DEFAULT_HEAD_NAME


GAINS_FORMAT = "nurbsface-lipsync-gains"
GAINS_VERSION = 1
DEFAULT_GAINS_FILE = "lipsync_gains.json"


def derive_default_gains(
    mesh: FaceMesh,
    deform: DeformFn,
    names,
    camera: Camera | None = None,
    size=(640, 640),
    samples: int = 4000,
    seed: int = 0,
    refine: bool = True,
    table: bool = True,
) -> Gains:
    """Default gains for a head, from the head alone (no video).

    The calibration of :func:`calibrate` run on synthetic lip changes drawn independently and
    uniformly from the range speech and smiles cover (width -20 %..+45 %: a broad smile widens
    the mouth by some 40 %; upper lip -5..+15 %, lower lip -5..+30 %, opening 0..40 % of the
    mouth width; corner lift -0.08..+0.10 mouth widths: a frown to a broad smile; rounding
    -0.12..+0.10: a broad smile's thinned lips to a pucker; the lip heights, measured from the
    corner line, move with the corners): S is then the best sparse linear inverse of
    this head's lip response, coupling included (a smile's corners rising also lowers h1), with no
    clip's statistics in it: first linearised (bounded least squares per sample, then NNLS), then
    refined through the true non-linear response (:class:`LipResponse`). Deterministic.

    Well posed because the features separate the causes (:func:`features`): the lip-height
    features are net of the corner lift, so a frown's corners answer to the depressor anguli
    oris alone and a smile's to the zygomaticus, not also to levator / mentalis rows that
    would compete with them (with the raw heights a small change of the head moved the frown
    gain by a factor 6). 4000 samples keep the sampling spread of the entries to a few percent
    (tests/core/test_lipsync_shape.py checks another seed and perturbed heads).

    ``table`` (default): also tabulate the head's response (:class:`LipTable`,
    :attr:`Gains.response`), so that :func:`activations` drives by the joint solve
    (:func:`solve_joint`: the head's width, lip heights, opening and corner lift matched to the
    track's together, regularised toward these rows); the rows alone (``table=False``, or a
    reader of a record without it) are the linear mapping. benchmarks/lipsync_fidelity.py
    ``--linear`` compares the two.
    """
    camera = camera or default_camera(mesh)
    groups, J = response_matrix(mesh, deform, names, camera, size)
    lpg = lift_per_gap(groups, J)
    rng = np.random.default_rng(seed)
    lo = np.array([-0.20, -0.05, -0.05, 0.0, -0.08, -0.12])
    hi = np.array([0.45, 0.15, 0.30, 0.40, 0.10, 0.10])
    q = rng.uniform(lo, hi, size=(samples, len(FIT_PARAMS)))
    # h1 and h2 are heights above / below the corner line: corners rising by ``lift`` lower the
    # upper lip's height above them and deepen the lower lip's by as much (geometry, not a
    # statistic), so the drawn lip heights are taken relative to lips that stay put. The drawn
    # lift is the corners' own motion (no opening's drag in it), so the features of these
    # samples are taken without ``lift_per_gap``: on a video, features() removes the drag from
    # a measured fall and recovers that same own motion
    q[:, 1] -= q[:, 4]
    q[:, 2] += q[:, 4]
    qd = {k: q[:, i] for i, k in enumerate(FIT_PARAMS)}
    qd.update(x_off=np.zeros(samples), delta=np.zeros(samples))
    feats = features(qd)
    # stage 1: the lip-parameter rows alone, on their own targets (the shape features at zero)
    k = len(FIDELITY_PARAMS)
    lin = _fit_gains(q[:, :k], feats, J[:k], groups, names, skip=SHAPE_FEATURES)
    if not refine:
        # stage 2 (linear): the shape rows on what stage 1 leaves of all the targets
        acts1 = activations_from_features(Gains(lin), feats)
        res = q.copy()
        for gi, g in enumerate(groups):
            a = acts1.get(group_members(g, names)[0], np.zeros(samples))
            res -= np.outer(a, J[:, gi])
        shape_rows = _fit_gains(
            res, feats, J, groups, names, skip=tuple(f for f in FEATURES if f not in SHAPE_FEATURES)
        )
        for m, r in shape_rows.items():
            lin.setdefault(m, {}).update(r)
        return Gains(lin, lift_per_gap=lpg)
    resp = LipResponse(mesh, deform, names, camera, size)
    q1 = q.copy()
    q1[:, k:] = np.nan

    def late(slot):
        return slot[1] in SHAPE_FEATURES

    x = _fit_nonlinear(
        resp,
        q1,
        feats,
        _slots_from_gains(Gains(lin), resp.groups, names),
        loss="linear",
        free=lambda s: not late(s),
    )
    # stage 2: the corner-lift and rounding entries on all the targets, stage 1's fixed;
    # stage 3: the corner muscles' rows (CORNER_GROUPS) together with them, from there; the
    # lip-height and jaw rows keep their stage-1 fit (the figures they serve stay as they were)
    x = _fit_nonlinear(resp, q, feats, x, loss="linear", free=late)
    x = _fit_nonlinear(
        resp, q, feats, x, loss="linear", free=lambda s: late(s) or s[0] in CORNER_GROUPS
    )
    if not table:
        return Gains(_rows_from_slots(x, names), lift_per_gap=lpg)
    response = LipTable.from_head(mesh, deform, names, camera, size)
    return Gains(_rows_from_slots(x, names), lift_per_gap=lpg, response=response)


def lift_per_gap(groups: list[str], J: np.ndarray) -> float:
    """The head's own corner-lift change per unit of opening when its jaw drops:
    ``J[lift, jaw] / J[gap, jaw]`` of :func:`response_matrix` (a secant to activation 0.5; the
    built-in head's is about -0.44 and within 4 % of that from activation 0.1 to 1), rounded to
    4 places and at most 0; 0 without a jaw group or when it does not open the mouth."""
    if "jaw" not in groups:
        return 0.0
    j = groups.index("jaw")
    gap, lift = J[FIT_PARAMS.index("gap"), j], J[FIT_PARAMS.index("lift"), j]
    return round(min(float(lift / gap), 0.0), 4) if gap > 1e-6 else 0.0


def _fit_gains(
    q: np.ndarray,
    feats: Mapping[str, np.ndarray],
    J: np.ndarray,
    groups: list[str],
    names,
    ridge: float = 1e-3,
    skip=(),
) -> dict[str, dict[str, float]]:
    """Steps 2 and 3 of :func:`calibrate`: per-sample bounded least squares for the activations,
    then non-negative least squares of each group's activations on its pattern features
    (features in ``skip`` left out)."""
    from scipy.optimize import lsq_linear, nnls

    A = np.vstack([J, np.sqrt(ridge) * np.eye(len(groups))])
    acts = np.zeros((len(q), len(groups)))
    pad = np.zeros(len(groups))
    for t in range(len(q)):
        acts[t] = lsq_linear(A, np.concatenate([q[t], pad]), bounds=(0.0, 1.0), method="bvls").x
    rows: dict[str, dict[str, float]] = {}
    for gi, g in enumerate(groups):
        cols = [f for f in PATTERN[g] if f not in skip]
        if not cols:
            continue
        F = np.stack([feats[f] for f in cols], axis=1)
        coef, _ = nnls(F, acts[:, gi])
        row = {f: round(float(c), 4) for f, c in zip(cols, coef) if c > 1e-4}
        if row:
            for m in group_members(g, names):
                rows[m] = dict(row)
    return rows


class LipResponse:
    """The 3D lip landmarks as a function of the mapped muscle groups' activations.

    Muscle displacements add up (MuscleSet.deform sums each muscle's displacement from the
    neutral mesh), so the six lip landmarks of any combination are the neutral ones plus the sum
    of each group's own displacement, tabulated at ``levels`` activations and interpolated
    linearly: exact up to the interpolation, and thousands of frames cost a few array operations.
    Used to fit the gains against the true (non-linear) response.
    """

    def __init__(
        self, mesh: FaceMesh, deform: DeformFn, names, camera: Camera, size, levels: int = 21
    ):
        self.idx = lip_landmarks(mesh)
        self.camera, self.size = camera, tuple(size)
        self.groups = [g for g in PATTERN if group_members(g, names)]
        self.members = {g: group_members(g, names) for g in self.groups}
        self.a = np.linspace(0.0, 1.0, levels)
        self.base = mesh.vertices[self.idx].copy()
        self.table = np.zeros((len(self.groups), levels, len(self.idx), 3))
        for gi, g in enumerate(self.groups):
            for k, a in enumerate(self.a[1:], start=1):
                v = deform({m: float(a) for m in self.members[g]})
                self.table[gi, k] = v[self.idx] - self.base
        self.measurer = LipMeasurer(mesh, camera, self.size)

    def points(self, acts: np.ndarray) -> np.ndarray:
        """acts (T, G) in [0, 1] -> lip landmarks (T, 6, 3)."""
        acts = np.clip(acts, 0.0, 1.0)
        pos = acts * (len(self.a) - 1)
        k0 = np.minimum(np.floor(pos).astype(int), len(self.a) - 2)
        f = (pos - k0)[..., None, None]
        out = np.repeat(self.base[None], len(acts), axis=0)
        for gi in range(len(self.groups)):
            lo = self.table[gi, k0[:, gi]]
            hi = self.table[gi, k0[:, gi] + 1]
            out += lo + f[:, gi] * (hi - lo)
        return out

    def q(self, acts: np.ndarray) -> dict[str, np.ndarray]:
        """Normalised 3D lip parameters for activations (T, G)."""
        return self.measurer.q_points(self.points(acts))


def _pattern_slots(groups) -> list[tuple[str, str]]:
    return [(g, f) for g in groups for f in PATTERN[g]]


def _fit_nonlinear(
    resp: LipResponse,
    q_target: np.ndarray,
    feats: Mapping[str, np.ndarray],
    start: dict[tuple[str, str], float],
    loss: str = "soft_l1",
    free=None,
) -> dict[tuple[str, str], float]:
    """Gains (>= 0, on the sparse pattern) minimising the 3D-vs-target lip differences through
    the true response (scipy ``least_squares``, robust loss so a few tracking glitches do not
    steer the fit). q_target (T, 6) in the order of FIT_PARAMS (NaN: that target not used).
    ``free``: a predicate on a slot ``(group, feature)``; the others, and those whose feature is
    zero in every frame, stay at ``start``. The rows are fitted as the linear mapping
    (``clip(S f, 0, 1)``): with a response table they are what the joint solve
    (:func:`joint_activations`) is regularised toward and starts from."""
    from scipy.optimize import least_squares

    slots = _pattern_slots(resp.groups)
    F = np.stack([feats[f] for _, f in slots], axis=1)  # (T, n_slots)
    gidx = np.array([resp.groups.index(g) for g, _ in slots])
    G = np.zeros((len(slots), len(resp.groups)))
    G[np.arange(len(slots)), gidx] = 1.0

    use = np.isfinite(q_target)
    target = np.nan_to_num(q_target)

    def residual(x):
        q = resp.q((F * x[None, :]) @ G)
        return np.concatenate(
            [
                np.where(use[:, i], np.nan_to_num(q[k]) - target[:, i], 0.0)
                for i, k in enumerate(FIT_PARAMS)
            ]
        )

    x_all = np.array([start.get(s, 0.0) for s in slots])
    # an entry whose feature never occurs in these frames is not determined by them: it keeps
    # its start value (otherwise the solver moves it on rounding noise)
    fit = np.array([free is None or bool(free(s)) for s in slots]) & np.any(F != 0, axis=0)
    # a start exactly on the bound 0 can stall the bounded solver at its first step (its
    # finite differences and scaling see no room): free entries start just inside
    x0 = np.maximum(x_all[fit], 1e-3)

    def residual_free(xf):
        x = x_all.copy()
        x[fit] = xf
        return residual(x)

    sol = least_squares(
        residual_free,
        x0,
        bounds=(0.0, np.inf),
        loss=loss,
        f_scale=0.02,
        diff_step=1e-3,
        max_nfev=200,
    )
    x_all[fit] = sol.x
    return {s: float(v) for s, v in zip(slots, x_all)}


def _rows_from_slots(x: dict[tuple[str, str], float], names) -> dict[str, dict[str, float]]:
    """Rows of S from fitted slots."""
    rows: dict[str, dict[str, float]] = {}
    for (g, f), v in x.items():
        if v > 1e-4:
            for m in group_members(g, names):
                rows.setdefault(m, {})[f] = round(float(v), 4)
    return rows


def _slots_from_gains(gains: Gains, groups, names) -> dict[tuple[str, str], float]:
    out = {}
    for g, f in _pattern_slots(groups):
        vals = [gains.rows.get(m, {}).get(f, 0.0) for m in group_members(g, names)]
        out[(g, f)] = float(np.mean(vals)) if vals else 0.0
    return out


def calibrate(
    result: LipSyncResult,
    mesh: FaceMesh,
    deform: DeformFn,
    names,
    camera: Camera | None = None,
    size=(640, 640),
    base: Gains | None = None,
) -> Gains:
    """Fit S so the 3D lips follow this track (beyond the paper).

    The fidelity residual of every frame with lips (3D minus video normalised parameters,
    :data:`FIT_PARAMS`: the corner lift and rounding too, where the track has them) is minimised over the non-zero entries of S (:data:`PATTERN`,
    non-negative) through the head's true lip response (:class:`LipResponse`) with a robust
    least-squares solver, starting from ``base`` (default: the shipped defaults).
    """
    camera = camera or default_camera(mesh)
    found = result.found
    if not found.any():
        raise ValueError("the lip track has no frame with lips: nothing to calibrate on")
    resp = LipResponse(mesh, deform, names, camera, size)
    base = base or default_gains()
    q = np.stack(
        [
            np.asarray(result.q_video[k][found], float)
            if k in ("lift", "round")
            else np.nan_to_num(result.q_video[k][found])
            for k in FIT_PARAMS
        ],
        axis=1,
    )
    feats = base.features({k: v[found] for k, v in result.q_video.items()})
    # the rows are fitted as the linear mapping; a base with a response table keeps one (this
    # head's, through this camera), and the joint solve drives with both
    table = base.response
    if table is not None:
        table = LipTable.from_head(mesh, deform, names, camera, size)
    x = _fit_nonlinear(resp, q, feats, _slots_from_gains(base, resp.groups, names))
    return Gains(
        _rows_from_slots(x, names),
        base.neutral_frame,
        base.relaxed_fraction,
        base.lift_per_gap,
        table,
    )


def _main(argv=None) -> int:
    """Regenerate resources/lipsync_gains.json from the built-in head and muscle set."""
    import argparse

    from ..resources import resource_path
    from .atomic import atomic_write_json
    from .head import load_default_head
    from .placement import muscles_for

    ap = argparse.ArgumentParser(
        prog="python -m nurbsface.core.lipsync",
        description="derive the default lip-sync gains of the built-in head",
    )
    ap.add_argument("--out", default=str(resource_path(DEFAULT_GAINS_FILE)))
    args = ap.parse_args(argv)
    mesh = load_default_head()
    ms = muscles_for(mesh)
    g = derive_default_gains(mesh, ms.deform, ms.names)
    atomic_write_json(
        args.out,
        {
            "format": GAINS_FORMAT,
            "version": GAINS_VERSION,
            "doc": "derive_default_gains on the built-in head",
            "gains": g.to_dict(),
        },
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
