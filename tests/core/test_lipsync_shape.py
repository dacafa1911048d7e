"""Corner lift and rounding from the video, their mapping to the corner muscles, and the easing
of frames without lips (issue 11 items 2 and 3)."""

import json
import math

import numpy as np
import pytest

from nurbsface.core import lipsync as L
from nurbsface.core.lips import shape
from nurbsface.core.lips.model import inner_contour, model_contour
from nurbsface.core.lips.track import LipFrame, LipTrack
from tests.conftest import shared_file


def _frame(
    i=0,
    *,
    w=30.0,
    h1=9.0,
    h2=11.0,
    gap=0.0,
    gap_center=0.0,
    h1_mid=8.0,
    angle=0.0,
    center=(100.0, 120.0),
    found=True,
    fps=25.0,
):
    f = LipFrame(frame=i, time=i / fps, found=found)
    if not found:
        return f
    f.w, f.h1, f.h2, f.gap, f.gap_center, f.h1_mid = w, h1, h2, gap, gap_center, h1_mid
    f.x_off, f.delta, f.skew, f.angle_deg, f.center = 0.2 * w, 2.0, 0.0, angle, center
    f.inner_w, f.confidence = 0.8 * w, 1.0
    a = math.radians(angle)
    f.outer = model_contour(center, a, w, h1, h2, f.x_off, 2.0, n=25).tolist()
    f.inner = inner_contour(center, a, f.inner_w, gap, gap_center, 2.0, n=25).tolist()
    shape.annotate_frame(f)
    return f


# --------------------------------------------------------------------------- the measurement
@pytest.mark.parametrize("angle", [0.0, 18.0, -25.0])
def test_corner_lift_of_known_geometry(angle):
    # corners on the corner line (height 0); opening centred 4 px BELOW the line, 6 px tall:
    # the upper inner edge at the midline is 1 px below the corners -> lift = +1 / 60
    f = _frame(w=30.0, gap=6.0, gap_center=-4.0, angle=angle)
    assert f.lift == pytest.approx(1.0 / 60.0)
    assert shape.lift_from_contours(f.outer, f.inner) == pytest.approx(f.lift, abs=2e-3)
    # a frown: the opening above the corners
    g = _frame(w=30.0, gap=6.0, gap_center=3.0, angle=angle)
    assert g.lift == pytest.approx(-6.0 / 60.0)
    assert shape.lift_from_contours(g.outer, g.inner) == pytest.approx(g.lift, abs=2e-3)
    # thickness: upper + lower vermilion at the midline
    assert f.thickness == pytest.approx(8.0 + 11.0 - 6.0)


def test_lift_from_points_is_rotation_and_scale_free():
    a, b, m = np.array([0.0, 0.0]), np.array([60.0, 0.0]), np.array([30.0, 3.0])  # y down
    lift, width = shape.lift_from_points(a, b, m)
    assert width == pytest.approx(60.0) and lift == pytest.approx(0.05)  # corners 3 px higher
    rot = np.array([[math.cos(0.4), -math.sin(0.4)], [math.sin(0.4), math.cos(0.4)]])
    lift2, _ = shape.lift_from_points(2 * rot @ b, 2 * rot @ a, 2 * rot @ m)  # order swapped too
    assert lift2 == pytest.approx(lift)
    many = shape.lift_from_points(
        np.stack([a, a]), np.stack([b, b]), np.stack([m, a + (b - a) / 2])
    )[0]
    assert many == pytest.approx([0.05, 0.0])


def test_track_file_carries_the_new_fields_and_old_tracks_still_load():
    f = _frame(gap=6.0, gap_center=-4.0)
    d = f.to_dict()
    assert d["lift"] == pytest.approx(f.lift, abs=1e-4) and "thickness" in d
    back = LipFrame.from_dict(d)
    assert back.lift == pytest.approx(f.lift, abs=1e-4)
    old = {k: v for k, v in d.items() if k not in ("lift", "thickness")}
    g = LipFrame.from_dict(old)
    assert g.lift is None and g.thickness is None
    # the lip-sync driver computes the lift of an old track from its stored fit
    arrays, found = L.track_arrays([old, old])
    assert found.all() and arrays["lift"][0] == pytest.approx(f.lift, abs=1e-4)
    # and an old track without the opening's centre simply has no lift (zero features)
    older = {k: v for k, v in old.items() if k != "gap_center"}
    arrays, _ = L.track_arrays([older])
    assert np.isnan(arrays["lift"][0])
    q = L.normalise(arrays, L.neutral_reference(arrays, np.array([True])))
    assert L.features(q)["lift+"][0] == 0.0


def test_video_lift_follows_the_reference_on_a_shared_clip():
    """Per-frame corner lift of the tracker against MediaPipe's (outer[0], outer[10], inner[5])."""
    from nurbsface.core.lips.evaluate import load_reference
    from nurbsface.core.lips.track import analyze_video

    track = analyze_video(shared_file("video/single_face.mp4"))
    ref = load_reference(shared_file("video/single_face.mediapipe.json"))
    n = min(len(track.frames), len(ref))
    mine, theirs = np.full(n, np.nan), np.full(n, np.nan)
    for i in range(n):
        f, r = track.frames[i], ref[i]
        if f.found and f.lift is not None and r.get("face"):
            mine[i] = f.lift
            o, inn = np.asarray(r["outer"]), np.asarray(r["inner"])
            theirs[i] = shape.lift_from_points(o[0], o[10], inn[5])[0]
    ok = np.isfinite(mine) & np.isfinite(theirs)
    r = np.corrcoef(mine[ok], theirs[ok])[0, 1]
    err = np.median(np.abs((mine[ok] - np.median(mine[ok])) - (theirs[ok] - np.median(theirs[ok]))))
    print(
        f"\nsingle_face.mp4: video corner lift vs reference r {r:.3f}, median error {err:.4f} "
        f"mouth widths over {ok.sum()} frames"
    )
    assert ok.sum() > 60
    assert r > 0.5 and err < 0.015


# --------------------------------------------------------------------------- the mapping
@pytest.fixture(scope="module")
def rig():
    from nurbsface.core.head import load_default_head
    from nurbsface.core.placement import muscles_for

    mesh = load_default_head()
    return mesh, muscles_for(mesh)  # the set the app, the CLI and the gains file use


def _pose_last(rig, frames):
    """Drive the head with the default gains; lip landmarks (6, 3) of the rest head and of the
    track's last frame."""
    mesh, ms = rig
    r = L.drive(LipTrack("synthetic.mp4", 25.0, (200, 200), frames), L.default_gains())
    idx = L.lip_landmarks(mesh)
    return mesh.vertices[idx], ms.deform(r.activation_at(len(frames) - 1))[idx], r


def _corners_moved(i, up, **kw):
    """The neutral mouth (:func:`_frame`) with its corners moved ``up`` pixels: every height
    above the corner line drops by ``up``, every depth below it grows by ``up``."""
    return _frame(i, h1=9.0 - up, h1_mid=8.0 - up, h2=11.0 + up, gap_center=-up, **kw)


def _neutral_frames(k=10):
    return [_frame(i, gap=0.0, gap_center=0.0) for i in range(k)]


def _linear(gains):
    """The gains without their response table: the linear mapping ``clip(S f, 0, 1)``."""
    return L.Gains(gains.rows, gains.neutral_frame, gains.relaxed_fraction, gains.lift_per_gap)


def _head_q(mesh, ms, result, t):
    """The head's normalised lip parameters, posed at frame ``t`` of a lip-sync result."""
    meas = L.LipMeasurer(mesh, L.default_camera(mesh), (640, 640))
    return {k: float(v) for k, v in meas.q(ms.deform(result.activation_at(t))).items()}


def test_a_smile_in_the_video_raises_the_heads_corners(rig):
    # wider, corners above the lip line (closed smile), lips a little thinner
    smile = _corners_moved(10, 3.0, w=36.0)
    rest, pose, r = _pose_last(rig, _neutral_frames() + [smile])
    assert r.activations["zygomaticus_major_l"][-1] > 0.01
    up = 1  # the head's y axis points up
    corners = [0, 1]
    assert np.all(pose[corners, up] - rest[corners, up] > 0.1), (
        pose[corners, up] - rest[corners, up]
    )
    lift = lambda p: np.mean(p[corners, up]) - p[3, up]  # noqa: E731 - corners above the inner upper lip
    assert lift(pose) > lift(rest)
    # the joint solve: the head's picture-space width and lift are the video's (0.09, 0.021);
    # the linear mapping overshoots both (0.13, 0.046)
    q = _head_q(*rig, r, 10)
    for k in ("w", "lift", "h1", "h2"):
        assert q[k] == pytest.approx(r.q_video[k][10], abs=0.006), k


def test_a_frown_in_the_video_lowers_the_heads_corners(rig):
    frown = _corners_moved(10, -3.0)
    rest, pose, r = _pose_last(rig, _neutral_frames() + [frown])
    assert r.activations["depressor_anguli_oris_l"][-1] > 0.02
    assert r.activations.get("zygomaticus_major_l", np.zeros(11))[-1] == 0.0
    assert np.all(pose[[0, 1], 1] - rest[[0, 1], 1] < -0.1), pose[[0, 1], 1] - rest[[0, 1], 1]
    # the corners end up below the upper lip's inner midline by at least 40 % of the video's
    # change (3 px on a 60 px mouth: 0.05 mouth widths)
    width = np.linalg.norm(rest[0] - rest[1])
    lift = lambda p: (np.mean(p[[0, 1], 1]) - p[3, 1]) / width  # noqa: E731
    assert lift(pose) - lift(rest) < -0.4 * 0.05


def test_a_pucker_in_the_video_narrows_the_heads_mouth(rig):
    pucker = _frame(10, w=24.0, h1=9.0, h2=11.0, h1_mid=8.5, gap=0.0, gap_center=0.0)
    rest, pose, r = _pose_last(rig, _neutral_frames() + [pucker])
    q = {k: v[-1] for k, v in r.q_video.items()}
    assert q["round"] > 0.05 and q["w"] < -0.15
    assert r.activations["orbicularis_oris"][-1] > 0.3
    width = lambda p: np.linalg.norm(p[0] - p[1])  # noqa: E731
    assert width(pose) < 0.9 * width(rest)


def test_lip_height_features_are_net_of_the_corner_lift():
    """Corners moved with the lips unmoved (the frown of :func:`_corners_moved`) give corner
    features only: no lip-height feature for levator / mentalis to answer a second time."""
    # each held for 5 frames (drive's running median of the lift removes single frames)
    frames = _neutral_frames() + [_corners_moved(10 + i, -3.0) for i in range(5)]
    frames += [_corners_moved(15 + i, 3.0) for i in range(5)]
    r = L.drive(LipTrack("synthetic.mp4", 25.0, (200, 200), frames), L.default_gains())
    f = L.features(r.q_video)
    assert f["lift-"][12] == pytest.approx(0.05, abs=1e-6) and f["lift+"][17] == pytest.approx(
        0.05, abs=1e-6
    )
    for k in ("h1+", "h1-", "h2+", "h2-"):
        assert abs(f[k][12]) < 1e-9 and abs(f[k][17]) < 1e-9, k
    # and a real lip change still reads as one with the corners still
    q = {k: np.array([0.0]) for k in ("w", "x_off", "delta", "gap", "lift", "round")}
    q.update(h1=np.array([0.04]), h2=np.array([-0.03]))
    f = L.features(q)
    assert f["h1+"][0] == pytest.approx(0.04) and f["h2-"][0] == pytest.approx(0.03)


def test_default_gains_are_stable_under_small_changes_of_the_head(rig):
    """derive_default_gains is well posed: another random sample, every muscle's response
    scaled by up to +-5 % (a slightly different head, e.g. a jaw or teeth change), or the lower
    lip's depressor 20 % weaker moves no entry by more than 25 % (before the lip-height features
    were taken net of the corner lift, the teeth head moved the frown gain by a factor 6, and
    the weaker depressor labii took it from 0.14 to 0.001)."""
    mesh, ms = rig
    shipped = L.default_gains().rows
    rng = np.random.default_rng(7)
    scale = {m: 1.0 + rng.uniform(-0.05, 0.05) for m in ms.names}
    weak = {m: 0.8 if m.startswith("depressor_labii_inferioris") else 1.0 for m in ms.names}
    base = mesh.vertices

    def scaled(s):
        def deform(acts):
            out = base.copy()
            for m, a in acts.items():
                if a:
                    out = out + (ms.deform({m: a}) - base) * s[m]
            return out

        return deform

    # a muscle whose response is scaled by s needs its gains scaled by about 1/s to move the
    # lips as much: that is the expected value, the bound is on the rest of the change
    for label, g, s in (
        ("seed", L.derive_default_gains(mesh, ms.deform, ms.names, seed=1), None),
        ("head", L.derive_default_gains(mesh, scaled(scale), ms.names), scale),
        ("weak DLI", L.derive_default_gains(mesh, scaled(weak), ms.names), weak),
    ):
        for m, row in shipped.items():
            for f, v in row.items():
                want = v / s[m] if s is not None and m in s else v
                got = g.rows.get(m, {}).get(f, 0.0)
                assert abs(got - want) <= 0.25 * abs(want) + 0.02, (label, m, f, got, want)


# --------------------------------------------------------------------------- easing
def _gap_track(fps, lost_s=1.0, before_s=1.0, after_s=1.0, smile=True):
    n0, n1, n2 = (int(round(s * fps)) for s in (before_s, lost_s, after_s))
    kw = dict(w=36.0, gap=10.0, gap_center=-8.0) if smile else {}
    frames = [_frame(i, fps=fps, **(kw if i >= n0 // 2 else {})) for i in range(n0)]
    frames += [_frame(n0 + i, fps=fps, found=False) for i in range(n1)]
    frames += [_frame(n0 + n1 + i, fps=fps) for i in range(n2)]
    return LipTrack("synthetic.mp4", fps, (200, 200), frames), (n0, n1, n2)


def test_missing_frames_hold_then_ease_to_neutral_without_a_jump():
    for fps in (25.0, 60.0):
        track, (n0, n1, n2) = _gap_track(fps)
        r = L.drive(track, L.default_gains())
        a = np.stack(list(r.activations.values()))  # (muscles, T)
        last = a[:, n0 - 1]
        assert last.max() > 0.3  # the mouth was open and smiling
        t = np.arange(a.shape[1]) / fps
        lost = slice(n0, n0 + n1)
        held = (t[lost] - t[n0 - 1]) <= L.EASE_HOLD_S
        assert np.allclose(a[:, lost][:, held], last[:, None])  # held
        gone = (t[lost] - t[n0 - 1]) >= L.EASE_HOLD_S + L.EASE_OUT_S
        assert np.allclose(a[:, lost][:, gone], 0.0)  # then neutral
        # no snap: the largest step while easing is a fraction of the whole change, and it is
        # the same motion in seconds at either frame rate
        step = np.abs(np.diff(a[:, n0 - 1 : n0 + n1 + n2], axis=1)).max()
        assert step < 2.0 / (L.EASE_OUT_S * fps) * last.max() + 1e-9
        # coming back: eased in from neutral, not snapped to the measured mouth
        back = a[:, n0 + n1]
        assert np.abs(back).max() < 0.5 * max(np.abs(a[:, -1]).max(), 1e-9) + 1e-9
        assert np.allclose(a[:, -1], a[:, -2])  # settled on the measurement


def test_easing_reaches_the_baked_keys(rig):
    """Scene.lip_bake_tracks keys carry the eased activations: no snap across the gap."""
    from types import SimpleNamespace

    from nurbsface.core.scene import Scene

    mesh, ms = rig
    fps = 25.0
    track, (n0, n1, n2) = _gap_track(fps)
    project = SimpleNamespace(timeline=SimpleNamespace(lip_source=SimpleNamespace(offset=0.0)))
    scene = Scene(project, mesh, ms, None, track, L.drive(track, L.default_gains()))
    tracks = {t.target: t for t in scene.lip_bake_tracks(tolerance=0.005)}
    times = np.arange(n0 + n1 + n2) / fps
    zm = tracks["zygomaticus_major_l"].evaluate_many(times)
    assert zm[n0 - 1] > 0.1
    assert zm[n0 + 1] == pytest.approx(zm[n0 - 1], abs=0.01)  # held in the keys
    steps = np.abs(np.diff(zm[n0 - 1 :]))
    assert steps.max() < 0.5 * zm[n0 - 1]  # eased, not snapped
    assert zm[n0 + n1 - 1] == pytest.approx(0.0, abs=0.01)  # neutral by the gap's end


def test_calibration_fits_the_corner_rows(rig):
    """calibrate() fits the lift / rounding entries too: started from gains without them, on a
    track of smiles and frowns it gives them weight and the head's corner lift follows the video's."""
    mesh, ms = rig
    frames = []
    for i in range(40):
        phase = i % 8
        if phase in (2, 3):  # closed smile: corners 3 px up (the lips, seen from them, lower)
            frames.append(_corners_moved(i, 3.0))
        elif phase in (5, 6):  # frown: corners 3 px down
            frames.append(_corners_moved(i, -3.0))
        else:
            frames.append(_frame(i))
    track = LipTrack("synthetic.mp4", 25.0, (200, 200), frames)
    full = L.default_gains()
    bare = L.Gains(
        {m: {f: g for f, g in r.items() if f not in L.SHAPE_FEATURES} for m, r in full.rows.items()}
    )
    bare.rows = {m: r for m, r in bare.rows.items() if r}
    cam = L.default_camera(mesh)

    def lift_error(g):
        r = L.measure_result(L.drive(track, g), mesh, ms.deform, cam, (640, 640))
        return float(np.median(np.abs(r.q_3d["lift"] - r.q_video["lift"])))

    cal = L.calibrate(L.drive(track, bare), mesh, ms.deform, ms.names, cam, (640, 640), base=bare)
    assert any(f in L.SHAPE_FEATURES for r in cal.rows.values() for f in r)
    e0, e1 = lift_error(bare), lift_error(cal)
    print(f"\ncalibrated corner-lift error {e1:.4f} vs {e0:.4f} without the corner rows")
    assert e1 < 0.7 * e0


def test_the_streaming_driver_eases_like_the_offline_one():
    """LipStream (live mode) holds and eases frames without lips with the same numbers as
    drive()/ease_missing on the activations it measured."""
    track, (n0, n1, n2) = _gap_track(25.0)
    gains = L.default_gains()
    raw = L.LipStream(gains, warmup=3)
    raw._ease = lambda acts, t: acts if acts is not None else {}  # the measured activations only
    measured = [raw.push(f) for f in track.frames]
    stream = L.LipStream(gains, warmup=3)
    shown = [stream.push(f) for f in track.frames]
    names = sorted({m for a in measured for m in a})
    A = {m: np.array([a.get(m, 0.0) for a in measured]) for m in names}
    found = np.array([f.found for f in track.frames])
    want = L.ease_missing(A, found, np.array([f.time for f in track.frames]))
    for m in names:
        got = np.array([a.get(m, 0.0) for a in shown])
        assert np.allclose(got, want[m], atol=1e-12), m
    zm = np.array([a.get("zygomaticus_major_l", 0.0) for a in shown])
    assert zm[n0 - 1] > 0.1 and zm[n0 + 1] == pytest.approx(zm[n0 - 1])  # held, not zeroed


# --------------------------------------------------------------------------- lift smoothing
def test_lift_median_removes_a_spike_and_keeps_an_onset():
    fps = 25.0
    t = np.arange(30) / fps
    lift = np.zeros(30)
    lift[5] = 0.12  # one frame where the fit lost a corner
    lift[15:] = 0.06  # a smile from frame 15 on
    found = np.ones(30, bool)
    out = shape.smooth_lift(lift, found, t)
    assert out[5] == pytest.approx(0.0)
    assert np.all(out[:15] == 0.0) and np.all(out[15:] == pytest.approx(0.06))  # onset in place
    # a frame rate three times higher: the same span in seconds removes a 3-frame spike
    t3 = np.arange(90) / (3 * fps)
    l3 = np.zeros(90)
    l3[30:33] = 0.12
    assert np.allclose(shape.smooth_lift(l3, np.ones(90, bool), t3), 0.0)
    # the window never mixes frames across a gap without lips, and frames without lips stay
    l2 = np.array([0.0, 0.0, 0.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1])
    f2 = np.array([1, 1, 1, 0, 1, 1, 1, 1, 1], bool)
    l2[3] = np.nan
    out2 = shape.smooth_lift(l2, f2, np.arange(9) / fps)
    assert np.isnan(out2[3]) and np.allclose(out2[:3], 0.0) and np.allclose(out2[4:], 0.1)


def test_a_one_frame_lift_spike_does_not_move_the_heads_corners():
    """drive() smooths the lift before the features: a single-frame corner glitch leaves the
    zygomaticus at rest, a held closed smile drives it from its first frame."""
    frames = _neutral_frames(12)
    frames[6] = _corners_moved(6, 4.0)  # one frame only
    frames += [_corners_moved(12 + i, 3.0) for i in range(8)]
    track = LipTrack("synthetic.mp4", 25.0, (200, 200), frames)
    r = L.drive(track, _linear(L.default_gains()))
    zm = r.activations["zygomaticus_major_l"]
    assert zm[6] == pytest.approx(zm[5], abs=1e-9)
    assert zm[12] > 0.03 and zm[12] == pytest.approx(zm[16], rel=1e-6)
    # the joint solve: the frame's lift target is the smoothed one, so the head's corners stay
    # about level on the glitch (its lip heights, not smoothed, follow the frame and pull them
    # a little) and rise with the held smile from its first frame
    g = L.default_gains()
    rj = L.drive(track, g)
    lift = g.response.q(g.response.group_matrix(rj.activations, len(frames)))["lift"]
    assert lift[12] > 0.03 and lift[12] == pytest.approx(lift[16], abs=1e-6)
    assert abs(lift[6] - lift[5]) < 0.1 * lift[12]


# --------------------------------------------------------------------------- the opening's drag
def test_the_frown_feature_counts_the_fall_beyond_the_openings_own_drag():
    lpg = -0.44
    gap = np.array([0.0, 0.2, 0.2, 0.2, 0.0])
    lift = np.array([-0.03, lpg * 0.2, lpg * 0.2 - 0.03, 0.04, 0.04])
    q = {k: np.zeros(5) for k in ("w", "h1", "h2", "x_off", "delta", "round")}
    q.update(gap=gap, lift=lift)
    f = L.features(q, lpg)
    # closed mouth: as measured; an opening that drags the corners as the head's jaw does:
    # no frown; a fall 0.03 beyond that drag: 0.03
    assert f["lift-"] == pytest.approx([0.03, 0.0, 0.03, 0.0, 0.0])
    # the rise is counted from the corner line as measured, opening or not
    assert f["lift+"] == pytest.approx([0.0, 0.0, 0.0, 0.04, 0.04])
    # without the head's figure: the lift as measured on both sides (the old behaviour)
    f0 = L.features(q)
    assert f0["lift-"] == pytest.approx(np.maximum(-lift, 0.0))


def _open_vowel(i, gap, extra_fall=0.0, lpg=-0.44, w=30.0):
    """An open mouth whose corners fall by ``lpg`` per unit of opening (in mouth widths: the
    head's own jaw drag) plus ``extra_fall`` mouth widths."""
    lift = lpg * gap / (2 * w) - extra_fall  # corner lift in mouth widths (neutral lift 0)
    return _frame(i, w=w, gap=gap, gap_center=-gap / 2 - 2 * w * lift)


def test_an_open_vowel_leaves_the_depressor_at_rest_a_frown_on_top_does_not(rig):
    gains = _linear(L.default_gains())  # the rows of S (the joint solve's regularisation)
    lpg = gains.lift_per_gap
    frames = _neutral_frames(10)
    frames += [_open_vowel(10 + i, 12.0, lpg=lpg) for i in range(5)]
    frames += [_open_vowel(15 + i, 12.0, extra_fall=0.04, lpg=lpg) for i in range(5)]
    track = LipTrack("synthetic.mp4", 25.0, (200, 200), frames)
    # the joint solve: the head's corners follow the video's, the opening's drag and the
    # frown on top of it alike
    rj = L.drive(track, L.default_gains())
    head = {t: _head_q(*rig, rj, t)["lift"] for t in (12, 17)}
    half_tol = 0.5 * L.JOINT_TOLERANCE[L.JOINT_PARAMS.index("lift")]
    for t in (12, 17):
        assert head[t] == pytest.approx(rj.q_video["lift"][t], abs=half_tol)
    assert head[17] < head[12] - 0.03  # the frown on top shows
    r = L.drive(track, gains)
    assert r.q_video["lift"][12] < -0.05  # the video's corners do fall with the opening
    dao = r.activations["depressor_anguli_oris_l"]
    assert dao[12] == pytest.approx(0.0, abs=1e-9)
    assert dao[17] > 0.05
    # gains without the head's figure (a record written before it) frown on the open vowel
    old = L.Gains(gains.rows, gains.neutral_frame, gains.relaxed_fraction)
    r0 = L.drive(track, old)
    assert r0.activations["depressor_anguli_oris_l"][12] > 0.05


def test_gains_records_carry_lift_per_gap_and_old_ones_still_load(tmp_path):
    from nurbsface.core.errors import FileFormatError

    g = L.Gains({"jaw": {"gap+": 1.0}}, None, 0.2, -0.4)
    back = L.Gains.from_dict(g.to_dict(), "p.json", complete=True)
    assert back.lift_per_gap == pytest.approx(-0.4) and back.rows == g.rows
    old = {k: v for k, v in g.to_dict().items() if k != "lift_per_gap"}
    assert L.Gains.from_dict(old, "p.json", complete=True).lift_per_gap == 0.0
    with pytest.raises(FileFormatError, match="lift_per_gap"):
        L.Gains.from_dict(dict(g.to_dict(), lift_per_gap=0.5), "p.json")


@pytest.mark.xfail(
    strict=True,
    reason=(
        "measured r 0.78, median difference 0.0102 mouth widths (r 0.54, 0.026 before the "
        "corner heights were followed from the commissure, core/lips/track.py _mouth_ends): "
        "the turned copy's patch frame follows its fitted corner line, so the corner walk sees "
        "a differently resampled mouth; the lift formula itself is rotation-free "
        "(test_lift_from_points_is_rotation_and_scale_free, test_corner_lift_of_known_geometry)"
    ),
)
def test_the_tracked_lift_of_a_turned_copy_is_the_upright_ones():
    """single_face.mp4 and its copy turned 18 degrees (variants/single_face_tilt18.mp4, the
    same frames): the per-frame corner lift of the two tracks agrees (each track's median
    removed: r >= 0.85, median difference <= 0.01 mouth widths)."""
    from nurbsface.core.lips.track import analyze_video

    a, fa = L.track_arrays(analyze_video(shared_file("video/single_face.mp4")))
    b, fb = L.track_arrays(analyze_video(shared_file("video/variants/single_face_tilt18.mp4")))
    n = min(len(fa), len(fb))
    ok = fa[:n] & fb[:n] & np.isfinite(a["lift"][:n]) & np.isfinite(b["lift"][:n])
    la, lb = a["lift"][:n][ok], b["lift"][:n][ok]
    r = np.corrcoef(la, lb)[0, 1]
    d = np.median(np.abs((la - np.median(la)) - (lb - np.median(lb))))
    print(f"\nupright vs turned 18 degrees: lift r {r:.3f}, median difference {d:.4f}")
    assert ok.sum() > 60
    assert r >= 0.85 and d <= 0.01


# --------------------------------------------------------------------------- closed lip line
def _closed_mouth_patch(line_y: float, H: int = 48, W: int = 64):
    """A synthetic closed mouth in patch pixels: lips (L* 50, probability 0.9) from row 14 to
    row 34, a dark crease (L* 25, Gaussian, sigma 0.8 px) centred at row ``line_y``, skin
    (L* 70, probability 0.05) around; the fitted outer model of the same lips."""
    from nurbsface.core.lips.model import LipParams

    rows = np.arange(H, dtype=float)[:, None]
    lips = (rows >= 14) & (rows <= 34)
    L_ = np.where(lips, 50.0, 70.0) - 25.0 * np.exp(-0.5 * ((rows - line_y) / 0.8) ** 2)
    L_ = np.repeat(L_, W, axis=1)
    p = np.repeat(np.where(lips, 0.9, 0.05), W, axis=1)
    fit = LipParams(
        center=(32.0, 24.0), angle=0.0, w=16.0, h1=10.0, h1_mid=10.0, h2=10.0, x_off=0.0,
        delta=2.0, skew=0.0, gap=0.0, gap_center=0.0, inner_w=12.8, score=1.0,
    )  # fmt: skip
    return L_, p, fit


@pytest.mark.parametrize("line_y", [20.0, 20.3, 21.6, 26.5])
def test_the_lip_line_of_a_closed_mouth_is_its_dark_crease_to_a_fraction_of_a_pixel(line_y):
    """The crease, not the middle of the lip region (row 24 here): height above the corner
    line (row 24, up) within 0.2 px, wherever it lies between the lips."""
    L_, p, fit = _closed_mouth_patch(line_y)
    h = shape.lip_line_height(L_, fit, p)
    assert h == pytest.approx(24.0 - line_y, abs=0.2)


def test_no_lip_line_without_a_crease_or_between_lip_and_non_lip():
    """No contrast (an evenly lit closed mouth without a visible crease): None, the caller keeps
    the region's middle. A dark edge with no lip above it (the lower lip under teeth or a
    moustache): not a lip line."""
    L_, p, fit = _closed_mouth_patch(22.0)
    flat = np.where(L_ < 50.0, 50.0, L_)  # the crease removed
    assert shape.lip_line_height(flat, fit, p) is None
    p_lower_only = p.copy()
    p_lower_only[:22] = 0.05  # only the lower lip is lip-coloured
    assert shape.lip_line_height(L_, fit, p_lower_only) is None
    assert shape.lip_line_height(L_, fit) is not None  # without p the crease alone counts


# --------------------------------------------------------------------------- the head's own lift inverse
@pytest.fixture(scope="module")
def table_rig():
    from nurbsface.core.lipsync_video import default_rig

    mesh, ms = default_rig()
    table = L.LipTable.from_head(mesh, ms.deform, ms.names, L.default_camera(mesh))
    return mesh, ms, table


def test_lip_table_gives_the_heads_measured_lips(table_rig):
    """The picture-space table (displacements summed, then measured) agrees with the head
    deformed and measured through the camera."""
    mesh, ms, table = table_rig
    meas = L.LipMeasurer(mesh, L.default_camera(mesh), (640, 640))
    rng = np.random.default_rng(3)
    A = rng.uniform(0.0, 0.5, size=(6, len(table.groups)))
    q_tab = table.q(A)
    for t in range(len(A)):
        acts = {
            m: A[t, gi] for gi, g in enumerate(table.groups) for m in L.group_members(g, ms.names)
        }
        q = meas.q(ms.deform(acts))
        for k in ("w", "h1", "h2", "gap", "lift"):
            assert q_tab[k][t] == pytest.approx(float(q[k]), abs=0.006), (t, k)


def test_box_qp_is_the_exact_bounded_minimum():
    """The vectorised active-set solver against scipy's bounded least squares (BVLS) on random
    positive definite problems, with variables starting on both bounds."""
    from scipy.optimize import lsq_linear

    rng = np.random.default_rng(0)
    n, G = 200, 6
    M = rng.normal(size=(n, 9, G))
    H = np.einsum("nkg,nkh->ngh", M, M) * rng.uniform(0.01, 3, (n, 1, 1)) + 1e-3 * np.eye(G)
    g = rng.normal(size=(n, G)) * 3
    a = rng.uniform(0, 1, (n, G))
    a[rng.uniform(size=(n, G)) < 0.3] = 0.0
    a[rng.uniform(size=(n, G)) < 0.1] = 1.0
    lo, hi = -a, 1 - a
    d = L._box_qp(H, g, lo, hi)
    assert np.all(d >= lo - 1e-12) and np.all(d <= hi + 1e-12)
    for i in range(n):
        C = np.linalg.cholesky(H[i])  # 0.5 d'Hd + g'd = 0.5 |C'd + C^-1 g|^2 + const
        x = lsq_linear(C.T, -np.linalg.solve(C, g[i]), bounds=(lo[i], hi[i]), method="bvls").x
        f = lambda v, i=i: 0.5 * v @ H[i] @ v + g[i] @ v  # noqa: E731
        assert f(d[i]) <= f(x) + 1e-9


def test_the_joint_solve_reaches_what_the_head_can_show(table_rig):
    """Targets the head itself makes (random activations of the solved groups): the solve,
    started from other activations, reproduces their features within a tenth of each
    tolerance; held groups stay, bounds hold, NaN targets are left out, a frame without any
    target keeps its start, and one frame alone gives what it gives in a batch."""
    mesh, ms, table = table_rig
    rng = np.random.default_rng(5)
    n, G = 40, len(table.groups)
    held = np.array([g in L.JOINT_HELD for g in table.groups])
    A_true = rng.uniform(0.0, 0.6, (n, G)) * (rng.uniform(size=(n, G)) < 0.6)
    A_ref = np.where(held, A_true, np.clip(A_true + rng.normal(0, 0.15, (n, G)), 0, 1))
    q = table.q(A_true)
    target = np.stack([q[k] for k in L.JOINT_PARAMS], axis=1)
    target[3, L.JOINT_PARAMS.index("lift")] = np.nan  # a frame without a lift measure
    target[4] = np.nan  # a frame without lips
    A = L.solve_joint(table, target, A_ref)
    assert np.all((A >= 0) & (A <= 1))
    assert np.array_equal(A[:, held], A_ref[:, held])
    assert np.array_equal(A[4], A_ref[4])
    qa = table.q(A)
    err = np.stack([qa[k] for k in L.JOINT_PARAMS], axis=1) - target
    tol = np.asarray(L.JOINT_TOLERANCE)
    ok = np.isfinite(target)
    assert np.all(np.abs(err[ok]) / np.broadcast_to(tol, err.shape)[ok] < 0.1)
    start = table.q(A_ref)
    err0 = np.stack([start[k] for k in L.JOINT_PARAMS], axis=1) - target
    assert np.nanmedian(np.abs(err0) / tol) > 5 * np.nanmedian(np.abs(err) / tol)
    for t in (0, 3, 17):  # frames are solved independently: the live path is the batch's
        assert np.allclose(
            L.solve_joint(table, target[t : t + 1], A_ref[t : t + 1]), A[t], atol=1e-9
        )


def test_the_joint_solve_prefers_the_linear_mapping_where_the_features_do_not_decide(table_rig):
    """No feature change (the rest target) from a start that is not at rest: the groups the
    features see go back to rest; with a stronger pull toward the start they stay nearer it."""
    mesh, ms, table = table_rig
    G = len(table.groups)
    target = np.zeros((1, len(L.JOINT_PARAMS)))
    A_ref = np.full((1, G), 0.2)
    A = L.solve_joint(table, target, A_ref)
    qa = table.q(A)
    assert all(abs(float(qa[k][0])) < 0.1 * t for k, t in zip(L.JOINT_PARAMS, L.JOINT_TOLERANCE))
    A_strong = L.solve_joint(table, target, A_ref, reg=50.0)
    assert np.abs(A_strong - A_ref).sum() < np.abs(A - A_ref).sum()


def test_gains_with_a_response_table_drive_and_round_trip(table_rig):
    from nurbsface.core.errors import FileFormatError

    mesh, ms, table = table_rig
    g = L.default_gains()
    gt = L.Gains(g.rows, g.neutral_frame, g.relaxed_fraction, g.lift_per_gap, table)
    back = L.Gains.from_dict(json.loads(json.dumps(gt.to_dict())), "p.json", complete=True)
    assert back.response is not None and back.response.groups == table.groups
    assert np.allclose(back.response.disp, table.disp, atol=1e-6)
    assert L.Gains.from_dict(_linear(g).to_dict(), "p.json").response is None  # records without
    assert g.response is not None and g.response.groups == table.groups  # the shipped default
    bad = gt.to_dict()
    bad["response"]["levels"] = bad["response"]["levels"][::-1]
    with pytest.raises(FileFormatError, match="response.levels"):
        L.Gains.from_dict(bad, "p.json")
    # a closed smile: with the table the head's measured lift is the track's
    frames = _neutral_frames(10) + [_corners_moved(10 + i, 3.0) for i in range(8)]
    track = LipTrack("synthetic.mp4", 25.0, (200, 200), frames)
    r = L.measure_result(L.drive(track, back), mesh, ms.deform, L.default_camera(mesh), (640, 640))
    f = r.found
    assert np.median(np.abs(r.q_3d["lift"][f] - r.q_video["lift"][f])) < 0.004
    assert r.q_video["lift"][14] > 0.02 and r.q_3d["lift"][14] > 0.02
