"""UndoStack and the edit commands: do/undo/redo round trips, merges, groups, clean state."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from nurbsface.core.commands import (
    AddEvent,
    AddKeyframe,
    AddTrack,
    BakeLipTrack,
    CallbackCommand,
    Command,
    DeleteKeyframe,
    EditEvent,
    MoveKeyframe,
    RemoveEvent,
    RemoveTrack,
    SetInterpolation,
    SetLipSource,
    SetValue,
    UndoStack,
)
from nurbsface.core.errors import NurbsfaceError
from nurbsface.core.timeline import AUEvent, Keyframe, LipSource, Timeline, TimelineError, Track

#: the smallest valid embedded lip track (no frames)
TINY_TRACK = {
    "format": "nurbsface-liptrack",
    "version": 1,
    "video": "clip.mp4",
    "fps": 25.0,
    "frame_size": [64, 48],
    "frames": [],
}

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")


class Box:
    def __init__(self, v=0.0):
        self.v = v


def timeline_state(tl: Timeline):
    """Everything observable about a timeline, for exact before/after comparisons."""
    return tl.to_dict()


def make_timeline() -> Timeline:
    return Timeline(
        fps=25,
        duration=4,
        tracks=[
            Track("au", "12", [Keyframe(0, 0), Keyframe(1, 0.8), Keyframe(2, 0.2, "linear")]),
            Track("muscle", "jaw", [Keyframe(0.5, 0.1, "constant"), Keyframe(1.5, 0.6)]),
        ],
        events=[AUEvent("6", 0.5, 1.0, 1.5, 2.0, 0.7)],
        lip_source=LipSource(data=TINY_TRACK, enabled=True),
    )


# --- stack ----------------------------------------------------------------------------------
def test_push_undo_redo_and_texts():
    box, st = Box(1.0), UndoStack()
    st.push(SetValue(box, "v", None, 2.0, text="Set v"))
    st.push(SetValue(box, "v", None, 3.0, text="Set v again"))
    assert box.v == 3.0 and st.index == 2 and st.undo_text() == "Set v again"
    st.undo()
    assert box.v == 2.0 and st.can_redo() and st.redo_text() == "Set v again"
    st.undo()
    assert box.v == 1.0 and not st.can_undo()
    st.undo()  # no-op at the bottom
    assert box.v == 1.0
    st.redo(), st.redo()
    assert box.v == 3.0 and not st.can_redo()


def test_push_after_undo_discards_redo_branch():
    box, st = Box(0), UndoStack()
    st.push(SetValue(box, "v", None, 1))
    st.push(SetValue(box, "v", None, 2))
    st.undo()
    st.push(SetValue(box, "v", None, 5))
    assert st.count == 2 and not st.can_redo()
    st.undo()
    assert box.v == 1


def test_clean_state_tracks_save_point():
    box, st = Box(0), UndoStack()
    assert not st.is_modified()
    st.push(SetValue(box, "v", None, 1))
    assert st.is_modified()
    st.set_clean()
    assert not st.is_modified()
    st.undo()
    assert st.is_modified()
    st.redo()
    assert not st.is_modified()
    # the saved state is lost when the redo branch holding it is discarded
    st.undo()
    st.push(SetValue(box, "v", None, 7))
    assert st.clean_index is None and st.is_modified()
    st.undo()
    assert st.is_modified()  # back at 0 but 0 was not the saved state


def test_changed_signal_fires_on_every_change():
    box, st = Box(0), UndoStack()
    n = []
    st.changed.connect(lambda: n.append(1))
    st.push(SetValue(box, "v", None, 1))
    st.undo()
    st.redo()
    st.set_clean()
    assert len(n) == 4


def test_slider_drag_merges_into_one_step_and_break_merge_splits():
    box, st = Box(0.0), UndoStack()
    for v in np.linspace(0.1, 1.0, 10):
        st.push(SetValue(box, "v", None, float(v), text="Drag", merge_key=("box", "v")))
    assert st.count == 1 and box.v == 1.0
    st.undo()
    assert box.v == 0.0
    st.redo()
    assert box.v == 1.0
    st.break_merge()  # mouse release
    st.push(SetValue(box, "v", None, 0.5, merge_key=("box", "v")))
    assert st.count == 2
    # a different key never merges
    st.push(SetValue(box, "v", None, 0.6, merge_key=("box", "other")))
    assert st.count == 3


def test_merge_does_not_cross_undo_or_clean():
    box, st = Box(0.0), UndoStack()
    st.push(SetValue(box, "v", None, 1.0, merge_key="k"))
    st.set_clean()
    st.push(SetValue(box, "v", None, 2.0, merge_key="k"))
    assert st.count == 2  # the saved state stays reachable
    st.undo()
    st.push(SetValue(box, "v", None, 3.0, merge_key="k"))
    assert st.count == 2 and st.index == 2
    st.undo()
    assert box.v == 1.0


def test_drag_back_to_start_is_obsolete():
    box, st = Box(0.5), UndoStack()
    st.push(SetValue(box, "v", None, 0.7, merge_key="k"))
    st.push(SetValue(box, "v", None, 0.5, merge_key="k"))
    assert st.count == 0 and box.v == 0.5 and not st.is_modified()


def test_setvalue_with_callables_and_arrays():
    state = {"p": np.array([1.0, 2.0, 3.0])}
    st = UndoStack()
    new = np.array([4.0, 5.0, 6.0])
    st.push(SetValue(state, lambda s: s["p"], lambda s, v: s.__setitem__("p", v), new))
    new[:] = 0  # the command holds its own copy
    np.testing.assert_array_equal(state["p"], [4, 5, 6])
    st.undo()
    np.testing.assert_array_equal(state["p"], [1, 2, 3])


def test_callback_command_and_merge_keeps_first_undo():
    log, st = [], UndoStack()
    val = {"x": 0}

    def setter(v):
        return lambda: (val.__setitem__("x", v), log.append(v))

    st.push(CallbackCommand(setter(1), setter(0), "cb", merge_key="x"))
    st.push(CallbackCommand(setter(2), setter(1), "cb", merge_key="x"))
    assert st.count == 1 and val["x"] == 2
    st.undo()
    assert val["x"] == 0
    st.redo()
    assert val["x"] == 2


def test_group_is_one_step_and_nests():
    box_a, box_b, st = Box(0), Box(0), UndoStack()
    with st.group("Both"):
        st.push(SetValue(box_a, "v", None, 1))
        with st.group("Inner"):
            st.push(SetValue(box_b, "v", None, 2))
            st.push(SetValue(box_b, "v", None, 3))
        assert not st.can_undo()  # no undo in the middle of a group
    assert st.count == 1 and st.undo_text() == "Both"
    st.undo()
    assert (box_a.v, box_b.v) == (0, 0)
    st.redo()
    assert (box_a.v, box_b.v) == (1, 3)
    with st.group("Empty"):
        pass
    assert st.count == 1


def test_group_rolls_back_on_error():
    box, st = Box(0), UndoStack()
    with pytest.raises(RuntimeError), st.group("Broken"):
        st.push(SetValue(box, "v", None, 1))
        raise RuntimeError("boom")
    assert box.v == 0 and st.count == 0


def test_failing_command_is_not_recorded():
    class Fails(Command):
        def do(self):
            raise NurbsfaceError("no")

        def undo(self):  # pragma: no cover
            raise AssertionError

    st = UndoStack()
    with pytest.raises(NurbsfaceError):
        st.push(Fails())
    assert st.count == 0


def test_limit_drops_oldest():
    box, st = Box(0), UndoStack(limit=3)
    for v in range(1, 6):
        st.push(SetValue(box, "v", None, v))
    assert st.count == 3
    while st.can_undo():
        st.undo()
    assert box.v == 2


def test_merge_id_is_a_qt_compatible_int():
    assert SetValue(Box(), "v", None, 1).merge_id == -1
    mid = SetValue(Box(), "v", None, 1, merge_key=("a", 1)).merge_id
    assert isinstance(mid, int) and 0 <= mid < 2**31


# --- timeline commands ----------------------------------------------------------------------
def run_roundtrip(tl: Timeline, commands):
    """Push all, undo all (state back exactly), redo all (state equal to after the pushes)."""
    st = UndoStack()
    before = timeline_state(tl)
    for c in commands:
        st.push(c)
    after = timeline_state(tl)
    while st.can_undo():
        st.undo()
    assert timeline_state(tl) == before
    while st.can_redo():
        st.redo()
    assert timeline_state(tl) == after
    return st, before, after


def test_add_keyframe_roundtrip_creates_and_replaces():
    tl = make_timeline()
    _, before, after = run_roundtrip(
        tl,
        [
            AddKeyframe(tl, "au", "12", Keyframe(1.5, 0.4)),
            AddKeyframe(tl, "au", "12", Keyframe(1.0, 0.3, "linear")),  # replaces the key at 1.0
            AddKeyframe(tl, "au", "25", Keyframe(0.0, 1.0)),  # creates the track
        ],
    )
    assert tl.track("au", "12").key_at(1.0) == Keyframe(1.0, 0.3, "linear")
    assert tl.find_track("au", "25") is not None
    assert len(after["tracks"]) == len(before["tracks"]) + 1


def test_keyframe_drag_merges_to_one_step():
    tl = make_timeline()
    st = UndoStack()
    t, v = 1.0, 0.8
    for i in range(1, 20):
        nt, nv = 1.0 + 0.03 * i, 0.8 - 0.02 * i
        st.push(MoveKeyframe(tl, "au", "12", t, nt, nv))
        t, v = nt, nv
    assert st.count == 1
    tr = tl.track("au", "12")
    assert tr.key_at(t).value == pytest.approx(v) and tr.key_at(1.0) is None
    st.undo()
    assert tr.key_at(1.0) == Keyframe(1.0, 0.8, "smooth") and len(tr) == 3
    st.redo()
    assert tr.key_at(t) is not None and tr.key_at(1.0) is None


def test_move_keyframe_across_neighbour_keeps_order_and_undoes():
    tl = make_timeline()
    tr = tl.track("au", "12")
    run_roundtrip(tl, [MoveKeyframe(tl, "au", "12", 0.0, 3.0, None)])
    assert [k.time for k in tr.keys] == [1.0, 2.0, 3.0]  # redone: the first key is now last
    assert tr.key_at(3.0).value == 0.0


def test_move_onto_other_key_is_refused_and_not_recorded():
    tl = make_timeline()
    st = UndoStack()
    before = timeline_state(tl)
    with pytest.raises(TimelineError):
        st.push(MoveKeyframe(tl, "au", "12", 0.0, 1.0, None))
    assert st.count == 0 and timeline_state(tl) == before


def test_delete_interp_track_event_commands_roundtrip():
    tl = make_timeline()
    ev = tl.events[0]
    new_event = AUEvent("1", 0.0, 0.1, 0.2, 0.3, 1.0)
    run_roundtrip(
        tl,
        [
            DeleteKeyframe(tl, "au", "12", 2.0),
            SetInterpolation(tl, "au", "12", "constant"),
            SetInterpolation(tl, "muscle", "jaw", "linear", times=[1.5]),
            AddTrack(tl, Track("muscle", "mentalis", [Keyframe(0, 0.2)])),
            RemoveTrack(tl, "au", "12"),
            AddEvent(tl, new_event),
            EditEvent(tl, ev, intensity=0.3, end=3.0),
            RemoveEvent(tl, new_event),
            SetLipSource(tl, None),
        ],
    )


def test_remove_track_undo_restores_position_and_signals():
    tl = make_timeline()
    st = UndoStack()
    st.push(RemoveTrack(tl, "au", "12"))
    st.undo()
    assert [t.target for t in tl.tracks] == ["12", "jaw"]
    got = []
    tl.key_added.connect(lambda tr, k: got.append((tr.target, k.time)))
    st.push(AddKeyframe(tl, "au", "12", Keyframe(3.0, 0.1)))
    assert got == [("12", 3.0)]  # the re-inserted track is wired to the timeline again


def test_edit_event_drag_merges():
    tl = make_timeline()
    st = UndoStack()
    ev = tl.events[0]
    for end in (2.1, 2.2, 2.3):
        st.push(EditEvent(tl, tl.events[0], end=end))
    assert st.count == 1 and tl.events[0].end == 2.3
    st.undo()
    assert tl.events[0] == ev
    # dragging back to the start leaves nothing to undo
    st.redo()
    st.undo()
    st.push(EditEvent(tl, tl.events[0], end=2.5))
    st.push(EditEvent(tl, tl.events[0], end=2.0))
    assert st.count == 0 and tl.events[0] == ev


def test_edit_event_validates():
    tl = make_timeline()
    with pytest.raises(TimelineError):
        EditEvent(tl, tl.events[0], end=0.1)  # end before apex_end


def test_bake_lip_track_replaces_atomically_and_undoes():
    tl = make_timeline()
    changed = []
    tl.changed.connect(lambda: changed.append(1))
    baked = [
        Track("muscle", "jaw", [Keyframe(0, 0.0), Keyframe(1, 1.0)]),
        Track("muscle", "orbicularis_oris", [Keyframe(0, 0.5)]),
    ]
    st, before, after = run_roundtrip(tl, [BakeLipTrack(tl, baked)])
    assert len(changed) == 3  # one 'changed' per do / undo / redo, not one per track
    assert tl.lip_source.enabled is False
    assert tl.track("muscle", "jaw").keys == baked[0].keys
    assert [t.target for t in tl.tracks] == ["12", "jaw", "orbicularis_oris"]
    st.undo()
    assert tl.lip_source.enabled is True and tl.track("muscle", "jaw").keys[0].interp == "constant"
    with pytest.raises(NurbsfaceError):
        BakeLipTrack(tl, [baked[0], baked[0].copy()])


# --- muscle commands (core/muscles.py) -------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _placed() -> str:
    from nurbsface.core.head import load_default_head
    from nurbsface.core.placement import place_muscles

    d = place_muscles(load_default_head()).to_dict()
    d["muscles"] = [m for m in d["muscles"] if m["name"] in ("zygomaticus_major_l", "jaw")]
    return json.dumps(d)


def make_muscle_set():
    """A real MuscleSet (core/muscles.py, placed on the built-in head), two controls kept."""
    from nurbsface.core.muscles import MuscleSet

    return MuscleSet.from_dict(json.loads(_placed()))


def test_set_muscle_param_drag_merges_and_undoes():
    from nurbsface.core.commands import SetMuscleParam

    ms = make_muscle_set()
    events = []
    ms.changed.connect(lambda name, field: events.append((name, field)))
    st = UndoStack()
    k0 = ms.get_param("zygomaticus_major_l", "K")
    for k in (1.2, 1.5, 2.0):
        st.push(SetMuscleParam(ms, "zygomaticus_major_l", "K", k))
    assert st.count == 1 and ms.get_param("zygomaticus_major_l", "K") == 2.0
    assert events and events[-1] == ("zygomaticus_major_l", "K")
    st.undo()
    assert ms.get_param("zygomaticus_major_l", "K") == k0
    st.redo()
    assert ms.get_param("zygomaticus_major_l", "K") == 2.0
    st.push(SetMuscleParam(ms, "zygomaticus_major_l", "rs", 25.0))  # another parameter: a new step
    assert st.count == 2


def test_set_muscle_param_rejected_value_is_a_clean_error():
    from nurbsface.core.commands import SetMuscleParam

    ms = make_muscle_set()
    k0 = ms.get_param("zygomaticus_major_l", "K")
    st = UndoStack()
    with pytest.raises(NurbsfaceError):
        st.push(SetMuscleParam(ms, "zygomaticus_major_l", "K", -5.0))  # K must be in [0, 10]
    with pytest.raises(NurbsfaceError, match="no parameter"):
        st.push(SetMuscleParam(ms, "zygomaticus_major_l", "colour", 1))
    with pytest.raises(NurbsfaceError, match="unknown muscle"):
        st.push(SetMuscleParam(ms, "nope", "K", 1))
    assert st.count == 0 and ms.get_param("zygomaticus_major_l", "K") == k0


def test_move_control_point_drag_merges_and_undoes():
    from nurbsface.core.commands import MoveControlPoint

    ms = make_muscle_set()
    before = ms.to_dict()
    st = UndoStack()
    p0 = ms.get_control_point("zygomaticus_major_l", 1)
    for dx in (0.5, 1.0, 1.5):
        st.push(MoveControlPoint(ms, "zygomaticus_major_l", 1, p0 + [dx, 0, 0]))
    assert st.count == 1
    np.testing.assert_array_equal(ms.get_control_point("zygomaticus_major_l", 1), p0 + [1.5, 0, 0])
    st.undo()
    assert ms.to_dict() == before
    st.redo()
    np.testing.assert_array_equal(ms.get_control_point("zygomaticus_major_l", 1), p0 + [1.5, 0, 0])
    with pytest.raises(NurbsfaceError):
        st.push(MoveControlPoint(ms, "zygomaticus_major_l", 7, [0, 0, 0]))
    st.break_merge()
    st.push(MoveControlPoint(ms, "zygomaticus_major_l", 1, p0))  # drag back: separate step
    assert st.count == 2 and ms.to_dict() == before


# --- property: any sequence of edits undoes and redoes exactly --------------------------------
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


def _random_command(data, tl: Timeline):
    tracks = [t for t in tl.tracks]
    kind = data.draw(
        st.sampled_from(
            [
                "add",
                "move",
                "delete",
                "interp",
                "add_track",
                "remove_track",
                "add_event",
                "edit_event",
                "remove_event",
                "bake",
            ]
        )
    )
    time_ = st.integers(0, 40).map(lambda i: i / 10)
    if kind == "add" or not tracks and kind in ("move", "delete", "interp", "remove_track"):
        target = data.draw(st.sampled_from(["12", "26", "jaw"]))
        k = "muscle" if target == "jaw" else "au"
        return AddKeyframe(
            tl,
            k,
            target,
            Keyframe(
                data.draw(time_),
                data.draw(st.floats(0, 1)),
                data.draw(st.sampled_from(["constant", "linear", "smooth"])),
            ),
        )
    if kind in ("move", "delete", "interp"):
        tr = data.draw(st.sampled_from(tracks))
        if not len(tr):
            return RemoveTrack(tl, tr.target_kind, tr.target)
        key = data.draw(st.sampled_from(tr.keys))
        if kind == "move":
            free = [t / 10 for t in range(41) if tr.key_at(t / 10) is None or t / 10 == key.time]
            return MoveKeyframe(
                tl,
                tr.target_kind,
                tr.target,
                key.time,
                data.draw(st.sampled_from(free)),
                data.draw(st.floats(0, 1)),
            )
        if kind == "delete":
            return DeleteKeyframe(tl, tr.target_kind, tr.target, key.time)
        return SetInterpolation(
            tl,
            tr.target_kind,
            tr.target,
            data.draw(st.sampled_from(["constant", "linear", "smooth"])),
            times=[key.time],
        )
    if kind == "add_track":
        name = f"m{data.draw(st.integers(0, 5))}"
        if tl.find_track("muscle", name) is not None:
            return RemoveTrack(tl, "muscle", name)
        return AddTrack(tl, Track("muscle", name, [Keyframe(0.5, 0.5)]))
    if kind == "remove_track":
        tr = data.draw(st.sampled_from(tracks))
        return RemoveTrack(tl, tr.target_kind, tr.target)
    if kind == "add_event" or not tl.events and kind in ("edit_event", "remove_event"):
        s = data.draw(st.floats(0, 3))
        return AddEvent(tl, AUEvent("12", s, s + 0.1, s + 0.5, s + 0.9, data.draw(st.floats(0, 1))))
    if kind == "edit_event":
        ev = data.draw(st.sampled_from(tl.events))
        return EditEvent(
            tl, ev, intensity=data.draw(st.floats(0, 1)), end=ev.end + data.draw(st.floats(0, 1))
        )
    if kind == "remove_event":
        return RemoveEvent(tl, data.draw(st.sampled_from(tl.events)))
    return BakeLipTrack(
        tl,
        [
            Track("muscle", "jaw", [Keyframe(0, 0.1), Keyframe(2, 0.9)]),
            Track("muscle", "m9", [Keyframe(1, 0.3)]),
        ],
    )


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_random_edit_sequences_undo_and_redo_exactly(data):
    tl = make_timeline()
    stack = UndoStack()
    times = np.linspace(-0.5, 4.5, 51)
    states = [(timeline_state(tl), tl.evaluate_many(times))]
    for _ in range(data.draw(st.integers(1, 12))):
        stack.push(_random_command(data, tl))
        stack.break_merge()
        states.append((timeline_state(tl), tl.evaluate_many(times)))
    assert stack.count == len(states) - 1

    def check(i):
        d, ev = states[i]
        assert timeline_state(tl) == d
        now = tl.evaluate_many(times)
        for kind in ("au", "muscle"):
            assert now[kind].keys() == ev[kind].keys()
            for k in now[kind]:
                np.testing.assert_array_equal(now[kind][k], ev[kind][k])

    for i in range(len(states) - 2, -1, -1):
        stack.undo()
        check(i)
    for i in range(1, len(states)):
        stack.redo()
        check(i)
