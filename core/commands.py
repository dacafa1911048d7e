"""Undoable edits: the core ``Command`` protocol, a standalone ``UndoStack`` and the edit commands.

Every user edit (a keyframe added, dragged or deleted, an AU event changed, a muscle parameter or
control point changed) is a :class:`Command`. The editor wraps each one in a single QUndoCommand
adapter (``redo() -> cmd.do()``, ``undo() -> cmd.undo()``, ``id() -> cmd.merge_id``,
``mergeWith(o) -> cmd.merge_with(o.cmd)``); the CLI and the tests use :class:`UndoStack` directly.

Merging (a slider drag or a keyframe drag is one undo step): when a command is pushed while the
top of the stack has the same non-``None`` ``merge_key`` and ``top.merge_with(new)`` returns True,
the new command has already been executed and is folded into the top one; nothing new is pushed.
Merging never crosses an undo, the clean state, a group boundary or :meth:`UndoStack.break_merge`
(call it on mouse release so two separate drags stay two undo steps).
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Callable, Hashable, Iterator, Sequence
from typing import Any

import numpy as np
from psygnal import Signal

from .errors import NurbsfaceError
from .timeline import INTERPOLATIONS, AUEvent, Keyframe, LipSource, Timeline, Track

__all__ = [
    "Command",
    "MacroCommand",
    "CallbackCommand",
    "SetValue",
    "UndoStack",
    "AddKeyframe",
    "MoveKeyframe",
    "DeleteKeyframe",
    "SetInterpolation",
    "AddTrack",
    "RemoveTrack",
    "AddEvent",
    "EditEvent",
    "RemoveEvent",
    "BakeLipTrack",
    "SetLipSource",
    "SetMuscleParam",
    "MoveControlPoint",
]


def _snapshot(value):
    """A private copy of a value held for undo (arrays copied, containers deep-copied)."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, (int, float, str, bool, type(None), tuple, frozenset)):
        return value
    return copy.deepcopy(value)


def _equal(a, b) -> bool:
    try:
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            return bool(np.array_equal(np.asarray(a), np.asarray(b)))
        return bool(a == b)
    except Exception:  # noqa: BLE001 - incomparable values are simply "not equal"
        return False


class Command:
    """One undoable edit.

    Subclasses implement :meth:`do` (apply, also used for redo) and :meth:`undo` (revert exactly).
    ``text`` is the label shown in the Edit menu ("Move keyframe"). ``merge_key`` (hashable or
    ``None``) names the target of a mergeable edit; two commands can merge only when their keys
    are equal and :meth:`merge_with` accepts. ``obsolete`` set True after a merge means the net
    edit is a no-op: the stack drops it.
    """

    text: str = ""
    merge_key: Hashable | None = None
    obsolete: bool = False

    def do(self) -> None:
        raise NotImplementedError

    def undo(self) -> None:
        raise NotImplementedError

    def merge_with(self, other: Command) -> bool:
        """Fold ``other`` (already executed, pushed right after ``self``) into ``self``."""
        return False

    @property
    def merge_id(self) -> int:
        """A non-negative int for QUndoCommand.id() (-1 when not mergeable)."""
        if self.merge_key is None:
            return -1
        return hash(self.merge_key) & 0x3FFFFFFF

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.text!r}>"


class MacroCommand(Command):
    """Several commands done in order and undone in reverse: one undo step."""

    def __init__(self, children: Sequence[Command] = (), text: str = ""):
        self.children: list[Command] = list(children)
        self.text = text

    def do(self) -> None:
        done: list[Command] = []
        try:
            for c in self.children:
                c.do()
                done.append(c)
        except BaseException:
            for c in reversed(done):
                c.undo()
            raise

    def undo(self) -> None:
        for c in reversed(self.children):
            c.undo()


class CallbackCommand(Command):
    """A command made of two callables: ``do_fn()`` applies the edit, ``undo_fn()`` reverts it.

    With a ``merge_key`` and ``merge_fn(self, other) -> bool`` it can merge; without ``merge_fn``
    a merge keeps this command's ``undo_fn`` and takes the other's ``do_fn`` (right for "set to
    value" callbacks: undo returns to the state before the first, redo to the state after the last).
    """

    def __init__(
        self,
        do_fn: Callable[[], Any],
        undo_fn: Callable[[], Any],
        text: str = "",
        merge_key: Hashable | None = None,
        merge_fn: Callable[[CallbackCommand, CallbackCommand], bool] | None = None,
    ):
        self.do_fn, self.undo_fn = do_fn, undo_fn
        self.text = text
        self.merge_key = merge_key
        self.merge_fn = merge_fn

    def do(self) -> None:
        self.do_fn()

    def undo(self) -> None:
        self.undo_fn()

    def merge_with(self, other: Command) -> bool:
        if not isinstance(other, CallbackCommand):
            return False
        if self.merge_fn is not None:
            return bool(self.merge_fn(self, other))
        self.do_fn = other.do_fn
        return True


def _accessors(getter, setter):
    if isinstance(getter, str):
        name = getter
        getter = lambda t: getattr(t, name)  # noqa: E731
        if setter is None:
            setter = lambda t, v: setattr(t, name, v)  # noqa: E731
    if setter is None:
        raise TypeError("SetValue needs a setter unless the getter is an attribute name")
    return getter, setter


class SetValue(Command):
    """Set a value on ``target`` (a SetAttr generalised to any getter/setter pair).

    ``getter`` is ``getter(target) -> value`` or an attribute name (then ``setter`` may be None);
    ``setter(target, value)``. The old value is read on the first :meth:`do`. Consecutive
    ``SetValue`` with the same ``merge_key`` merge (a slider drag): undo returns to the value before
    the drag, redo to the last value; a drag that ends where it began is obsolete.
    """

    def __init__(
        self,
        target,
        getter: Callable[[Any], Any] | str,
        setter: Callable[[Any, Any], Any] | None,
        new,
        text: str = "",
        merge_key: Hashable | None = None,
    ):
        self.target = target
        self.getter, self.setter = _accessors(getter, setter)
        self.new = _snapshot(new)
        self.text = text or "Set value"
        self.merge_key = merge_key
        self._old = None
        self._have_old = False

    def do(self) -> None:
        if not self._have_old:
            self._old = _snapshot(self.getter(self.target))
            self._have_old = True
        self.setter(self.target, _snapshot(self.new))

    def undo(self) -> None:
        self.setter(self.target, _snapshot(self._old))

    def merge_with(self, other: Command) -> bool:
        if type(other) is not type(self) or other.target is not self.target:
            return False
        self.new = other.new
        self.obsolete = _equal(self.new, self._old)
        return True


class UndoStack:
    """A linear undo history, usable without Qt (CLI, tests, scripted edits).

    ``changed`` is emitted after every push, undo, redo, clean-state change and clear.
    ``index`` counts the commands currently applied (0 = nothing); ``clean_index`` is the index
    at the last :meth:`set_clean` (the save), ``None`` when that state can no longer be reached.
    ``limit`` (0 = unlimited) drops the oldest commands.
    """

    changed = Signal()

    def __init__(self, limit: int = 0):
        self._commands: list[Command] = []
        self._index = 0
        self._clean: int | None = 0
        self._groups: list[MacroCommand] = []
        self._merge_open = True
        self.limit = int(limit)

    # --- state --------------------------------------------------------------------------------
    @property
    def index(self) -> int:
        return self._index

    @property
    def count(self) -> int:
        return len(self._commands)

    @property
    def clean_index(self) -> int | None:
        return self._clean

    def command(self, i: int) -> Command:
        return self._commands[i]

    def can_undo(self) -> bool:
        return not self._groups and self._index > 0

    def can_redo(self) -> bool:
        return not self._groups and self._index < len(self._commands)

    def undo_text(self) -> str:
        return self._commands[self._index - 1].text if self._index > 0 else ""

    def redo_text(self) -> str:
        return self._commands[self._index].text if self._index < len(self._commands) else ""

    def is_clean(self) -> bool:
        return self._clean == self._index

    def is_modified(self) -> bool:
        """True when the model differs from the last saved state ("unsaved changes" prompt)."""
        return not self.is_clean()

    def set_clean(self) -> None:
        self._clean = self._index
        self._merge_open = False
        self.changed.emit()

    def break_merge(self) -> None:
        """The next push starts a new undo step even if it could merge (end of a drag)."""
        self._merge_open = False

    def clear(self) -> None:
        if self._groups:
            raise NurbsfaceError("cannot clear the undo stack inside a group")
        self._commands.clear()
        self._index = 0
        self._clean = 0
        self.changed.emit()

    # --- edits --------------------------------------------------------------------------------
    def push(self, cmd: Command) -> Command:
        """Execute ``cmd.do()`` and record it (or merge it into the top command).

        If ``do()`` raises, nothing is recorded and the exception propagates (the command must
        leave the model unchanged when it fails). Returns the command that holds the edit.
        """
        cmd.do()
        if self._groups:
            self._groups[-1].children.append(cmd)
            return cmd
        top = self._commands[self._index - 1] if self._index > 0 else None
        if (
            top is not None
            and self._merge_open
            and self._index == len(self._commands)
            and self._clean != self._index
            and cmd.merge_key is not None
            and top.merge_key == cmd.merge_key
            and top.merge_with(cmd)
        ):
            if top.obsolete:
                del self._commands[self._index - 1]
                self._index -= 1
                if self._clean is not None and self._clean > self._index:
                    self._clean = None
            self.changed.emit()
            return top
        self._record(cmd)
        return cmd

    def _record(self, cmd: Command) -> None:
        del self._commands[self._index :]
        if self._clean is not None and self._clean > self._index:
            self._clean = None  # the saved state was on the discarded redo branch
        self._commands.append(cmd)
        self._index += 1
        self._merge_open = True
        if self.limit and len(self._commands) > self.limit:
            drop = len(self._commands) - self.limit
            del self._commands[:drop]
            self._index -= drop
            if self._clean is not None:
                self._clean = self._clean - drop if self._clean >= drop else None
        self.changed.emit()

    def undo(self) -> None:
        if not self.can_undo():
            return
        self._commands[self._index - 1].undo()
        self._index -= 1
        self._merge_open = False
        self.changed.emit()

    def redo(self) -> None:
        if not self.can_redo():
            return
        self._commands[self._index].do()
        self._index += 1
        self._merge_open = False
        self.changed.emit()

    @contextlib.contextmanager
    def group(self, text: str) -> Iterator[MacroCommand]:
        """Record every push inside the block as one undo step labelled ``text``.

        Groups nest (an inner group becomes one child of the outer). If the block raises, the
        commands already done inside it are undone and nothing is recorded. An empty group
        records nothing.
        """
        macro = MacroCommand(text=text)
        self._groups.append(macro)
        try:
            yield macro
        except BaseException:
            self._groups.pop()
            for c in reversed(macro.children):
                c.undo()
            raise
        self._groups.pop()
        if not macro.children:
            return
        if self._groups:
            self._groups[-1].children.append(macro)
        else:
            self._record(macro)


# --- timeline commands ----------------------------------------------------------------------
_TIME_EPS = 1e-9


class _TrackCommand(Command):
    def __init__(self, timeline: Timeline, kind: str, target: str):
        self.timeline, self.kind, self.target = timeline, kind, target

    def _track(self) -> Track:
        return self.timeline.track(self.kind, self.target)


class AddKeyframe(_TrackCommand):
    """Insert ``key`` into the track (kind, target), creating the track when absent.

    A key already at that time is replaced (and restored on undo).
    """

    def __init__(self, timeline: Timeline, kind: str, target: str, key: Keyframe):
        super().__init__(timeline, kind, target)
        self.key = key
        self.text = f"Add keyframe ({target})"
        self._replaced: Keyframe | None = None
        self._created = False

    def do(self) -> None:
        tr = self.timeline.find_track(self.kind, self.target)
        self._created = tr is None
        if tr is None:
            tr = self.timeline.add_track(Track(self.kind, self.target))
        self._replaced = tr.key_at(self.key.time)
        if self._replaced is not None:
            tr.remove_key(self._replaced.time)
        tr.add_key(self.key)

    def undo(self) -> None:
        tr = self._track()
        tr.remove_key(self.key.time)
        if self._replaced is not None:
            tr.add_key(self._replaced)
        if self._created:
            self.timeline.remove_track(self.kind, self.target)


class MoveKeyframe(_TrackCommand):
    """Move the key at ``time`` to ``(new_time, new_value)`` (``None`` keeps either).

    Consecutive moves of the same key (each starting where the previous ended) merge into one undo
    step: a drag.
    """

    def __init__(
        self,
        timeline: Timeline,
        kind: str,
        target: str,
        time: float,
        new_time: float | None = None,
        new_value: float | None = None,
    ):
        super().__init__(timeline, kind, target)
        self.time = float(time)
        self.new_time = None if new_time is None else float(new_time)
        self.new_value = None if new_value is None else float(new_value)
        self.text = f"Move keyframe ({target})"
        self.merge_key = ("move-key", id(timeline), kind, target)
        self._old: Keyframe | None = None
        self._new: Keyframe | None = None

    def do(self) -> None:
        tr = self._track()
        if self._old is None:
            self._old = tr.require_key(self.time)
            t = self._old.time if self.new_time is None else self.new_time
            v = self._old.value if self.new_value is None else self.new_value
            self._new = Keyframe(t, v, self._old.interp)
        assert self._new is not None  # set together with _old
        tr.move_key(self._old.time, self._new.time, self._new.value)

    def undo(self) -> None:
        assert self._old is not None and self._new is not None  # undo follows do
        self._track().move_key(self._new.time, self._old.time, self._old.value)

    def merge_with(self, other: Command) -> bool:
        if not isinstance(other, MoveKeyframe) or other._old is None or self._new is None:
            return False
        if abs(other._old.time - self._new.time) > _TIME_EPS or other._old.value != self._new.value:
            return False
        assert other._new is not None  # set together with other._old
        self._new = other._new
        self.new_time, self.new_value = self._new.time, self._new.value
        self.obsolete = self._new == self._old
        return True


class DeleteKeyframe(_TrackCommand):
    """Remove the key at ``time`` (the track stays, even when it becomes empty)."""

    def __init__(self, timeline: Timeline, kind: str, target: str, time: float):
        super().__init__(timeline, kind, target)
        self.time = float(time)
        self.text = f"Delete keyframe ({target})"
        self._old: Keyframe | None = None

    def do(self) -> None:
        self._old = self._track().remove_key(self.time)

    def undo(self) -> None:
        assert self._old is not None  # undo follows do
        self._track().add_key(self._old)


class SetInterpolation(_TrackCommand):
    """Set the interpolation of the keys at ``times`` (all keys when ``times`` is None)."""

    def __init__(
        self,
        timeline: Timeline,
        kind: str,
        target: str,
        interp: str,
        times: Sequence[float] | None = None,
    ):
        super().__init__(timeline, kind, target)
        if interp not in INTERPOLATIONS:
            raise NurbsfaceError(
                f"unknown interpolation {interp!r} (use one of {', '.join(INTERPOLATIONS)})"
            )
        self.interp = interp
        self.times = None if times is None else [float(t) for t in times]
        self.text = f"Set interpolation to {interp} ({target})"
        self._old: list[Keyframe] = []

    def do(self) -> None:
        tr = self._track()
        keys = tr.keys if self.times is None else [tr.require_key(t) for t in self.times]
        self._old = list(keys)
        for k in self._old:
            tr.set_interp(k.time, self.interp)

    def undo(self) -> None:
        tr = self._track()
        for k in self._old:
            tr.set_interp(k.time, k.interp)


class AddTrack(Command):
    def __init__(self, timeline: Timeline, track: Track):
        self.timeline, self.track = timeline, track
        self.text = f"Add track ({track.target})"

    def do(self) -> None:
        self.timeline.add_track(self.track)

    def undo(self) -> None:
        self.timeline.remove_track(self.track.target_kind, self.track.target)


class RemoveTrack(Command):
    def __init__(self, timeline: Timeline, kind: str, target: str):
        self.timeline, self.kind, self.target = timeline, kind, target
        self.text = f"Remove track ({target})"
        self._track: Track | None = None
        self._pos = 0

    def do(self) -> None:
        self._pos = self.timeline.track_index(self.kind, self.target)
        self._track = self.timeline.remove_track(self.kind, self.target)

    def undo(self) -> None:
        assert self._track is not None  # undo follows do
        self.timeline.add_track(self._track, index=self._pos)


class AddEvent(Command):
    def __init__(self, timeline: Timeline, event: AUEvent):
        self.timeline, self.event = timeline, event
        self.text = f"Add AU{event.au} event"

    def do(self) -> None:
        self.timeline.add_event(self.event)

    def undo(self) -> None:
        self.timeline.remove_event(self.event)


class EditEvent(Command):
    """Replace ``event`` by a copy with ``changes`` (e.g. ``end=2.0, intensity=0.5``).

    Consecutive edits of the same event merge (dragging a handle of the event bar).
    """

    def __init__(self, timeline: Timeline, event: AUEvent, **changes):
        self.timeline, self.event = timeline, event
        self.new = event.replace(**changes)  # validates
        self.text = f"Edit AU{event.au} event"
        self.merge_key = ("edit-event", id(timeline))

    def do(self) -> None:
        self.timeline.replace_event(self.event, self.new)

    def undo(self) -> None:
        self.timeline.replace_event(self.new, self.event)

    def merge_with(self, other: Command) -> bool:
        if not isinstance(other, EditEvent) or other.event is not self.new:
            return False
        self.new = other.new
        self.obsolete = self.new == self.event
        if self.obsolete:
            # the top command is dropped, but the model holds other.new (equal to self.event)
            self.timeline.replace_event(other.new, self.event)
        return True


class RemoveEvent(Command):
    def __init__(self, timeline: Timeline, event: AUEvent):
        self.timeline, self.event = timeline, event
        self.text = f"Remove AU{event.au} event"
        self._pos = 0

    def do(self) -> None:
        self._pos = self.timeline.event_index(self.event)
        self.timeline.remove_event(self.event)

    def undo(self) -> None:
        self.timeline.add_event(self.event, index=self._pos)


class SetLipSource(Command):
    """Replace the timeline's lip source (enable/disable it, point it at another track)."""

    def __init__(self, timeline: Timeline, lip_source: LipSource | None):
        self.timeline, self.new = timeline, lip_source
        self.text = "Change lip source"
        self._old: LipSource | None = None

    def do(self) -> None:
        self._old = self.timeline.lip_source
        self.timeline.set_lip_source(self.new)

    def undo(self) -> None:
        self.timeline.set_lip_source(self._old)


class BakeLipTrack(Command):
    """Put baked tracks on the timeline in one undo step.

    Each track in ``tracks`` replaces the track with the same (kind, target), or is added. With
    ``disable_lip_source`` (default) the lip source is disabled so the baked keys are not added on
    top of the live lip-sync. Undo restores the previous tracks (same positions) and lip source.
    """

    def __init__(
        self,
        timeline: Timeline,
        tracks: Sequence[Track],
        disable_lip_source: bool = True,
        text: str = "Bake lip track",
    ):
        self.timeline = timeline
        self.tracks = list(tracks)
        keys = [(t.target_kind, t.target) for t in self.tracks]
        if len(set(keys)) != len(keys):
            raise NurbsfaceError("bake: two tracks for the same target")
        self.disable_lip_source = disable_lip_source
        self.text = text
        self._replaced: list[tuple[int, Track]] = []
        self._old_lip: LipSource | None = None

    def do(self) -> None:
        tl = self.timeline
        self._old_lip = tl.lip_source
        self._replaced = []
        with tl.batch():
            for tr in self.tracks:
                old = tl.find_track(tr.target_kind, tr.target)
                if old is not None:
                    pos = tl.track_index(tr.target_kind, tr.target)
                    tl.remove_track(tr.target_kind, tr.target)
                    tl.add_track(tr, index=pos)
                    self._replaced.append((pos, old))
                else:
                    tl.add_track(tr)
            if self.disable_lip_source and tl.lip_source is not None and tl.lip_source.enabled:
                tl.set_lip_source(tl.lip_source.replace(enabled=False))

    def undo(self) -> None:
        tl = self.timeline
        with tl.batch():
            for tr in reversed(self.tracks):
                tl.remove_track(tr.target_kind, tr.target)
            for pos, old in sorted(self._replaced, key=lambda p: p[0]):
                tl.add_track(old, index=pos)
            tl.set_lip_source(self._old_lip)


# --- muscle commands ------------------------------------------------------------------------
@contextlib.contextmanager
def _user_errors():
    """The muscle model rejects bad edits with KeyError/ValueError/IndexError: one line for the user."""
    try:
        yield
    except NurbsfaceError:
        raise
    except (KeyError, ValueError, IndexError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
        raise NurbsfaceError(str(msg)) from None


class SetMuscleParam(Command):
    """Set parameter ``param`` of muscle ``name`` of a :class:`nurbsface.core.muscles.MuscleSet`
    (``get_param``/``set_param``, validated there); a slider drag merges into one undo step.
    A rejected value raises :class:`NurbsfaceError` and leaves the muscle unchanged."""

    def __init__(self, muscle_set, name: str, param: str, value):
        self.muscle_set, self.name, self.param = muscle_set, name, param
        self.value = _snapshot(value)
        self.text = f"Set {name}.{param}"
        self.merge_key = ("muscle-param", id(muscle_set), name, param)
        self._old = None
        self._have_old = False

    def _get(self):
        with _user_errors():
            return self.muscle_set.get_param(self.name, self.param)

    def _set(self, value):
        with _user_errors():
            self.muscle_set.set_param(self.name, self.param, value)

    def do(self) -> None:
        if not self._have_old:
            self._old = _snapshot(self._get())
            self._have_old = True
        self._set(_snapshot(self.value))

    def undo(self) -> None:
        self._set(_snapshot(self._old))

    def merge_with(self, other: Command) -> bool:
        if type(other) is not type(self) or other.muscle_set is not self.muscle_set:
            return False
        self.value = other.value
        self.obsolete = _equal(self.value, self._old)
        return True


class MoveControlPoint(Command):
    """Move control point ``index`` of muscle ``name`` to ``xyz`` (model units, mm); drags merge."""

    def __init__(self, muscle_set, name: str, index: int, xyz):
        self.muscle_set, self.name, self.index = muscle_set, name, int(index)
        self.xyz = np.asarray(xyz, dtype=float).reshape(3).copy()
        self.text = f"Move control point {index} of {name}"
        self.merge_key = ("control-point", id(muscle_set), name, self.index)
        self._old: np.ndarray | None = None

    def _get(self) -> np.ndarray:
        with _user_errors():
            return np.asarray(
                self.muscle_set.get_control_point(self.name, self.index), dtype=float
            ).copy()

    def _set(self, xyz: np.ndarray) -> None:
        with _user_errors():
            self.muscle_set.set_control_point(self.name, self.index, xyz.copy())

    def do(self) -> None:
        if self._old is None:
            self._old = self._get()
        self._set(self.xyz)

    def undo(self) -> None:
        assert self._old is not None  # undo follows do
        self._set(self._old)

    def merge_with(self, other: Command) -> bool:
        if type(other) is not type(self) or other.muscle_set is not self.muscle_set:
            return False
        self.xyz = other.xyz
        self.obsolete = self._old is not None and bool(np.array_equal(self.xyz, self._old))
        return True
