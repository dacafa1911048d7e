"""Timeline model: interpolation, AU events, evaluation, baking, signals, serialisation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import PchipInterpolator

from nurbsface.core.errors import FileFormatError
from nurbsface.core.timeline import (
    AUEvent,
    Keyframe,
    LipSource,
    Timeline,
    TimelineError,
    Track,
    bake_track,
    rdp_indices,
)

#: the smallest valid embedded lip track (no frames)
TINY_TRACK = {
    "format": "nurbsface-liptrack",
    "version": 1,
    "video": "clip.mp4",
    "fps": 25.0,
    "frame_size": [64, 48],
    "frames": [],
}

T = np.array([0.0, 0.3, 1.0, 1.5, 2.5, 3.0])
V = np.array([0.0, 1.0, 0.2, 0.2, 0.9, 0.4])

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")


def track_of(interp, t=T, v=V):
    return Track("au", "12", [Keyframe(a, b, interp) for a, b in zip(t, v)])


@pytest.mark.parametrize("interp", ["constant", "linear", "smooth"])
def test_exact_at_keys_and_held_outside(interp):
    tr = track_of(interp)
    np.testing.assert_allclose(tr.evaluate_many(T), V, atol=1e-15)
    assert tr.evaluate(-5.0) == V[0] and tr.evaluate(10.0) == V[-1]


def test_constant_is_a_step_linear_is_a_line():
    c, lin = track_of("constant"), track_of("linear")
    x = np.linspace(0, 3, 301)[:-1]
    i = np.searchsorted(T, x, side="right") - 1
    np.testing.assert_array_equal(c.evaluate_many(x), V[i])
    np.testing.assert_allclose(lin.evaluate_many(x), np.interp(x, T, V), atol=1e-14)


def test_smooth_equals_scipy_pchip():
    x = np.linspace(0, 3, 2001)
    ref = PchipInterpolator(T, V)(x)
    np.testing.assert_allclose(track_of("smooth").evaluate_many(x), ref, atol=1e-13)
    # two keys: PCHIP is the straight line
    tr2 = Track("au", "1", [Keyframe(0, 0), Keyframe(2, 1)])
    np.testing.assert_allclose(tr2.evaluate_many(x[x <= 2]), x[x <= 2] / 2, atol=1e-14)


def test_smooth_no_overshoot_on_monotone_data_and_flat_at_plateaus():
    t = np.array([0.0, 0.1, 0.2, 1.5, 1.6, 3.0])
    v = np.array([0.0, 0.0, 1.0, 1.0, 0.95, 0.0])  # steps a cubic spline would overshoot
    tr = track_of("smooth", t, v)
    x = np.linspace(0, 3, 3001)
    y = tr.evaluate_many(x)
    assert y.max() <= 1.0 + 1e-12 and y.min() >= -1e-12
    plateau = (x >= 0.2) & (x <= 1.5)
    np.testing.assert_allclose(y[plateau], 1.0, atol=1e-12)
    rising = (x >= 0.1) & (x <= 0.2)
    assert np.all(np.diff(y[rising]) >= -1e-12)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(0.01, 1.0),
            st.floats(-2, 2),
            st.sampled_from(["constant", "linear", "smooth"]),
        ),
        min_size=2,
        max_size=12,
    )
)
def test_every_segment_stays_between_its_keys(spec):
    t = np.cumsum([s[0] for s in spec])
    keys = [Keyframe(ti, s[1], s[2]) for ti, s in zip(t, spec)]
    tr = Track("muscle", "m", keys)
    for a, b in zip(keys[:-1], keys[1:]):
        x = np.linspace(a.time, b.time, 41)
        y = tr.evaluate_many(x)
        lo, hi = min(a.value, b.value), max(a.value, b.value)
        assert y.min() >= lo - 1e-9 and y.max() <= hi + 1e-9
        if a.value != b.value and a.interp != "constant":
            dy = np.diff(y) * np.sign(b.value - a.value)
            assert dy.min() >= -1e-9  # monotone inside the segment


def test_evaluate_many_shape_and_scalar_agree():
    tr = track_of("smooth")
    x = np.linspace(-1, 4, 12).reshape(3, 4)
    y = tr.evaluate_many(x)
    assert y.shape == (3, 4)
    assert tr.evaluate(x[1, 2]) == pytest.approx(y[1, 2], abs=1e-15)
    assert Track("au", "1").evaluate_many(np.zeros(5)).tolist() == [0.0] * 5


def test_track_rejects_duplicate_times_and_bad_keys():
    with pytest.raises(TimelineError):
        Track("au", "1", [Keyframe(1, 0), Keyframe(1, 1)])
    with pytest.raises(TimelineError):
        Keyframe(0, float("nan"))
    with pytest.raises(TimelineError):
        Keyframe(0, 0, "cubic")
    with pytest.raises(TimelineError):
        Track("viseme", "a")
    tr = Track("au", "1", [Keyframe(1, 0)])
    with pytest.raises(TimelineError):
        tr.add_key(Keyframe(1.0 + 1e-12, 0.5))


def test_keys_stay_sorted_through_edits_and_cache_invalidates():
    tr = track_of("linear")
    assert tr.evaluate(0.15) == pytest.approx(0.5)
    tr.move_key(0.3, 2.8, 0.0)
    assert [k.time for k in tr.keys] == sorted(k.time for k in tr.keys)
    assert tr.evaluate(0.15) == pytest.approx(0.2 * 0.15)  # line from (0, 0) to (1, 0.2)
    tr.remove_key(0.0)
    tr.add_key(Keyframe(0.5, 1.0, "linear"))
    assert tr.evaluate(0.75) == pytest.approx(0.6)


# --- AU events ------------------------------------------------------------------------------
def test_au_event_shape():
    e = AUEvent("12", 1.0, 1.5, 2.5, 4.0, 0.8)
    x = np.linspace(0, 5, 5001)
    y = e.evaluate_many(x)
    assert np.all(y[x < 1.0] == 0) and np.all(y[x > 4.0] == 0)
    np.testing.assert_allclose(y[(x >= 1.5) & (x <= 2.5)], 0.8)
    onset = (x >= 1.0) & (x <= 1.5)
    offset = (x >= 2.5) & (x <= 4.0)
    assert np.all(np.diff(y[onset]) >= 0) and np.all(np.diff(y[offset]) <= 0)
    assert e.evaluate_many(1.25) == pytest.approx(0.4)  # smoothstep midpoint
    assert e.evaluate_many(3.25) == pytest.approx(0.4)
    # zero slope at the ends of the ramps (smooth start, smooth arrival at the apex)
    h = 1e-4
    assert e.evaluate_many(1.0 + h) < 1e-6 and 0.8 - e.evaluate_many(1.5 - h) < 1e-6
    assert y.max() <= 0.8


def test_au_event_zero_length_ramps_are_steps_and_validation():
    e = AUEvent("1", 1.0, 1.0, 2.0, 2.0, 0.5)
    assert e.evaluate_many(np.array([0.999, 1.0, 1.5, 2.0, 2.001])).tolist() == [
        0,
        0.5,
        0.5,
        0.5,
        0,
    ]
    with pytest.raises(TimelineError):
        AUEvent("1", 1.0, 0.5, 2.0, 3.0)
    with pytest.raises(TimelineError):
        AUEvent("1", 0, 0, 1, 1, 1.5)


# --- evaluation -----------------------------------------------------------------------------
def facs_table(au):
    """A toy linear FACS table: AU12 -> zygomaticus 1.0, AU26 -> jaw 0.5 + mentalis 0.2."""
    z = np.zeros_like(next(iter(au.values())))
    return {
        "zygomaticus": au.get("12", z) * 1.0,
        "jaw": au.get("26", z) * 0.5,
        "mentalis": au.get("26", z) * 0.2,
    }


def test_evaluate_combines_sources():
    tl = Timeline(
        fps=10,
        duration=3,
        tracks=[
            Track("au", "12", [Keyframe(0, 0.6, "constant")]),
            Track("muscle", "jaw", [Keyframe(0, 0.1, "constant")]),
        ],
        events=[AUEvent("12", 0, 0, 2, 2, 0.7), AUEvent("26", 0, 0, 3, 3, 0.4)],
        lip_source=LipSource(data=TINY_TRACK, offset=0.5),
    )
    seen = []

    def lip(times):
        seen.append(times.copy())
        return {"orbicularis_oris": np.full(len(times), 0.3)}

    r = tl.evaluate(1.0, facs_table, lip)
    assert r["au"] == {"12": 1.0, "26": pytest.approx(0.4)}  # 0.6 + 0.7 clipped to 1
    assert r["muscle"] == {
        "zygomaticus": 1.0,
        "jaw": pytest.approx(0.3),
        "mentalis": pytest.approx(0.08),
        "orbicularis_oris": 0.3,
    }
    assert seen[-1].tolist() == [1.5]  # the lip track is read at t + offset
    r = tl.evaluate(2.5, facs_table, lip)
    assert r["au"]["12"] == pytest.approx(0.6)
    tl.set_lip_source(tl.lip_source.replace(enabled=False))
    assert "orbicularis_oris" not in tl.evaluate(1.0, facs_table, lip)["muscle"]


def test_evaluate_many_matches_evaluate():
    tl = Timeline(
        tracks=[track_of("smooth"), Track("muscle", "jaw", [Keyframe(0, 0), Keyframe(2, 1)])],
        events=[AUEvent("26", 0.5, 1, 1.2, 2, 0.9)],
    )
    times = tl.frame_times()
    many = tl.evaluate_many(times, facs_table)
    for k in (0, 13, 27, len(times) - 1):
        one = tl.evaluate(times[k], facs_table)
        for kind in ("au", "muscle"):
            for name, val in one[kind].items():
                assert many[kind][name][k] == pytest.approx(val, abs=1e-12)
    assert many["au"]["12"].shape == times.shape
    assert tl.n_frames == 125 and times[1] == pytest.approx(0.04)


# --- signals --------------------------------------------------------------------------------
def test_signals_on_every_change():
    tl = Timeline()
    log = []
    for name in (
        "track_added",
        "track_removed",
        "key_added",
        "key_removed",
        "key_moved",
        "key_changed",
        "event_added",
        "event_removed",
        "event_changed",
        "lip_source_changed",
    ):
        getattr(tl, name).connect(lambda *a, _n=name: log.append(_n))
    n_changed = []
    tl.changed.connect(lambda: n_changed.append(1))
    tr = tl.add_track(Track("au", "1"))
    tr.add_key(Keyframe(0, 0))
    tr.move_key(0, 1, 0.5)
    tr.set_interp(1, "linear")
    tr.remove_key(1)
    e = tl.add_event(AUEvent("1", 0, 1, 2, 3))
    tl.replace_event(e, e.replace(intensity=0.5))
    tl.remove_event(tl.events[0])
    tl.set_lip_source(None)
    tl.remove_track("au", "1")
    assert log == [
        "track_added",
        "key_added",
        "key_moved",
        "key_changed",
        "key_removed",
        "event_added",
        "event_changed",
        "event_removed",
        "lip_source_changed",
        "track_removed",
    ]
    assert len(n_changed) == len(log)
    tr.add_key(Keyframe(5, 1))  # a removed track no longer reaches the timeline
    assert log[-1] == "track_removed"


def test_key_signal_carries_the_track():
    tl = Timeline(tracks=[Track("au", "1"), Track("au", "2")])
    got = []
    tl.key_added.connect(lambda tr, k: got.append((tr.target, k.value)))
    tl.track("au", "2").add_key(Keyframe(0, 0.25))
    assert got == [("2", 0.25)]


# --- baking ---------------------------------------------------------------------------------
@pytest.mark.parametrize("interp", ["linear", "smooth"])
def test_bake_track_accuracy_and_reduction(interp):
    fps = 30
    rng = np.random.default_rng(0)
    t = np.arange(0, 6, 1 / fps)
    v = 0.5 + 0.4 * np.sin(2 * np.pi * 0.7 * t) * np.exp(-0.2 * t)
    for tol in (0.02, 0.005):
        tr = bake_track(t, v, "muscle", "jaw", tolerance=tol, interp=interp)
        err = np.abs(tr.evaluate_many(t) - v).max()
        assert err <= tol + 1e-12
        assert all(k.interp == interp for k in tr.keys)
        print(f"bake {interp} tol={tol}: {len(t)} samples -> {len(tr)} keys, max error {err:.4f}")
        assert len(tr) < len(t) / (4 if interp == "smooth" else 2.5)
    noisy = v + rng.normal(0, 0.003, len(t))  # measured lip motion jitters
    tr = bake_track(t, noisy, "muscle", "jaw", tolerance=0.02, interp=interp)
    assert np.abs(tr.evaluate_many(t) - noisy).max() <= 0.02 and len(tr) < len(t) / 3


def test_smooth_bake_needs_fewer_keys_than_linear():
    t = np.linspace(0, 4, 241)
    v = np.sin(t) ** 2
    assert len(bake_track(t, v, "au", "1", 0.005, "smooth")) < 0.7 * len(
        bake_track(t, v, "au", "1", 0.005, "linear")
    )


def test_bake_keeps_corners_and_endpoints():
    t = np.linspace(0, 2, 201)
    v = np.clip(1 - np.abs(t - 1) * 2, 0, None)  # a triangle on a flat base
    idx = rdp_indices(t, v, 1e-9)
    assert set(t[idx].round(6)) == {0.0, 0.5, 1.0, 1.5, 2.0}
    tr = bake_track(t, v, "au", "1", 1e-9, "linear")
    assert [k.time for k in tr.keys] == pytest.approx([0.0, 0.5, 1.0, 1.5, 2.0])
    with pytest.raises(TimelineError):
        bake_track([0, 1, 1], [0, 0, 0], "au", "1")
    assert len(bake_track([0.0], [0.3], "au", "1")) == 1


# --- serialisation --------------------------------------------------------------------------
def test_to_dict_from_dict_roundtrip():
    tl = Timeline(
        fps=30,
        duration=2.5,
        tracks=[track_of("smooth"), Track("muscle", "jaw")],
        events=[AUEvent("6", 0, 0.1, 0.2, 0.3, 0.4)],
        lip_source=LipSource(data=TINY_TRACK, enabled=False),
    )
    d = tl.to_dict()
    tl2 = Timeline.from_dict(d, "p.json")
    assert tl2.to_dict() == d


@pytest.mark.parametrize(
    "mutate,field",
    [
        (
            lambda d: d["tracks"][0]["keys"][1].__setitem__("time", "x"),
            "timeline.tracks[0].keys[1].time",
        ),
        (
            lambda d: d["tracks"][0]["keys"][1].__setitem__("time", 0.0),
            "timeline.tracks[0].keys[1].time",
        ),
        (lambda d: d["tracks"][0].__setitem__("kind", "viseme"), "timeline.tracks[0].kind"),
        (lambda d: d["tracks"][0]["keys"][0].pop("interp"), "timeline.tracks[0].keys[0].interp"),
        (lambda d: d["events"][0].__setitem__("end", -1.0), "timeline.events[0]"),
        (lambda d: d.__setitem__("fps", 0), "timeline.fps"),
        (lambda d: d.__setitem__("junk", 1), "timeline.junk"),
    ],
)
def test_from_dict_names_the_field(mutate, field):
    d = Timeline(
        tracks=[track_of("linear")], events=[AUEvent("6", 0, 0.1, 0.2, 0.3, 0.4)]
    ).to_dict()
    mutate(d)
    with pytest.raises(FileFormatError) as ei:
        Timeline.from_dict(d, "proj.json")
    assert ei.value.field == field
    assert str(ei.value).startswith(f"proj.json: {field}: ")


def test_real_facs_table_through_per_frame():
    from nurbsface.core.facs import load_facs
    from nurbsface.core.timeline import per_frame

    table = load_facs()
    names = [
        "zygomaticus_major_l",
        "zygomaticus_major_r",
        "orbicularis_oculi_l",
        "orbicularis_oculi_r",
    ]
    tl = Timeline(tracks=[Track("au", "12", [Keyframe(0, 0), Keyframe(1, 1, "linear")])])
    fn = per_frame(lambda au: table.activations(au, known=names))
    times = np.array([0.0, 0.25, 0.5, 1.0])
    res = tl.evaluate_many(times, fn)
    a12 = table.aus["12"].muscles["zygomaticus_major_*"]
    np.testing.assert_allclose(res["muscle"]["zygomaticus_major_l"], a12 * times)
    np.testing.assert_allclose(res["muscle"]["zygomaticus_major_r"], a12 * times)
    one = tl.evaluate(0.5, fn)
    assert one["muscle"]["zygomaticus_major_l"] == pytest.approx(a12 * 0.5)


def test_sampled_source_and_bake_tracks_reproduce_lip_activations():
    from nurbsface.core.timeline import bake_tracks, sampled_fn

    fps = 25.0
    frames = np.arange(100) / fps
    acts = {
        "orbicularis_oris": 0.5 + 0.3 * np.sin(frames * 3),
        "jaw": np.clip(np.sin(frames * 2), 0, 1),
    }
    tl = Timeline(fps=fps, duration=4.0, lip_source=LipSource(data=TINY_TRACK))
    lip = sampled_fn(frames, acts)
    live = tl.evaluate_many(tl.frame_times(), lip_fn=lip)["muscle"]
    np.testing.assert_allclose(live["jaw"], acts["jaw"], atol=1e-12)
    tracks = bake_tracks(frames, acts, tolerance=0.01)
    assert [t.target for t in tracks] == ["jaw", "orbicularis_oris"]
    baked = Timeline(fps=fps, duration=4.0, tracks=tracks).evaluate_many(tl.frame_times())["muscle"]
    for k in acts:
        assert np.abs(baked[k] - live[k]).max() <= 0.01 + 1e-12
    assert sum(len(t) for t in tracks) < 0.5 * 2 * len(frames)
    x = np.array([-1.0, 0.5 / fps, 99.0])
    np.testing.assert_allclose(
        lip(x)["jaw"], [acts["jaw"][0], acts["jaw"][:2].mean(), acts["jaw"][-1]]
    )


def test_range_limits():
    with pytest.raises(TimelineError):
        Keyframe(0, 1e7)
    with pytest.raises(TimelineError):
        Keyframe(1e8, 0)
    with pytest.raises(TimelineError):
        Timeline(fps=1e6)
    with pytest.raises(TimelineError):
        Timeline(duration=1e9)
    d = Timeline(tracks=[track_of("linear")]).to_dict()
    d["tracks"][0]["keys"][0]["value"] = 1e308
    with pytest.raises(
        FileFormatError, match=r"timeline.tracks\[0\].keys\[0\].value: must be <= 1e\+06"
    ):
        Timeline.from_dict(d, "p.json")
    # tiny secants do not warn or misbehave (harmonic mean overflow -> slope 0)
    tr = Track("au", "1", [Keyframe(0, 0), Keyframe(1, 1e-300), Keyframe(2, 1)])
    y = tr.evaluate_many(np.linspace(0, 2, 21))
    assert np.all(np.isfinite(y)) and np.all(np.diff(y) >= 0)
