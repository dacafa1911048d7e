"""Timeline model: keyframe tracks for AUs and muscles, FACS AU events, a lip-track source.

Times are seconds (float), values are AU intensities in [0, 1] or muscle activations (the muscle
model's units). Evaluating the timeline at times ``t`` gives ``{"au": {au: value},
"muscle": {muscle: activation}}``:

* AU value = clip(sum of the AU's keyframe track and of all its events, 0, 1).
* Muscle activation = ``au_to_muscles(au values)[m]`` (the FACS table, passed in)
  + ``lip_fn(t)[m]`` (the lip-sync mapping, passed in, only when the lip source is enabled)
  + the muscle's own keyframe track, clipped to ``muscle_range`` (default [0, 1], what
  ``MuscleSet.deform`` accepts; ``None`` to get the raw sum).
* The editor's slider pose (``overrides``) replaces an AU's value or a muscle's own track;
  live mode's activations (``live``) replace the lip source. :func:`nurbsface.core.scene.head_activations`
  is the one place that calls this to pose the head (CLI, exporters, editor, live mode).

Interpolation of a keyframe track (the interpolation of a key governs the segment from that key
to the next one; before the first key and after the last the value is held):

* ``"constant"``: the key's value until the next key (a step).
* ``"linear"``: straight line to the next key.
* ``"smooth"``: cubic Hermite with Fritsch-Carlson monotone slopes (PCHIP, Fritsch & Carlson
  1980, the end-slope rule of scipy.interpolate.PchipInterpolator): C1, exact at the keys and no
  overshoot: every segment stays between its two key values.

Every change is announced by the psygnal signals of :class:`Timeline` (views subscribe there
once); edits from the GUI go through the commands in :mod:`nurbsface.core.commands`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from psygnal import Signal

from .errors import FileFormatError, NurbsfaceError
from .jsonio import Reader

__all__ = [
    "INTERPOLATIONS",
    "TARGET_KINDS",
    "Keyframe",
    "Track",
    "AUEvent",
    "LipSource",
    "Timeline",
    "TimelineError",
    "pchip_slopes",
    "evaluate_keys",
    "bake_track",
    "rdp_indices",
    "per_frame",
    "sampled_fn",
    "bake_tracks",
]

INTERPOLATIONS = ("constant", "linear", "smooth")
TARGET_KINDS = ("au", "muscle")
TIME_EPS = 1e-9  # two keys closer than this (seconds) are at the same time
MAX_TIME = 1e7  # seconds (|time| bound: keeps the Hermite arithmetic far from overflow)
MAX_VALUE = 1e6  # |keyframe value| bound
MAX_FPS = 1000.0
MAX_DURATION = 86400.0  # seconds (a day of animation; bounds n_frames)

AUToMuscles = Callable[[dict[str, np.ndarray]], Mapping[str, Any]]
LipFn = Callable[[np.ndarray], Mapping[str, Any]]


class TimelineError(NurbsfaceError, ValueError):
    """An invalid timeline edit (a key at an occupied time, an unknown track...)."""


def per_frame(fn: Callable[[dict[str, float]], Mapping[str, float]]) -> AUToMuscles:
    """Wrap a scalar map ``{au: float} -> {muscle: float}`` (e.g. ``FacsTable.activations``, which
    is non-linear: ``1 - prod(1 - a)``) into the array form :meth:`Timeline.evaluate_many` takes.

    Calls ``fn`` once per sample; the result is ``{muscle: (n,) array}`` (0 where a muscle is
    absent from a sample's result). Example::

        table, names = load_facs(), muscle_set.names
        tl.evaluate_many(times, per_frame(lambda au: table.activations(au, known=names)))
    """

    def mapped(au_values: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if not au_values:
            return {}
        names = list(au_values)
        stack = np.stack(
            [np.asarray(au_values[k], dtype=float) for k in names], axis=1
        )  # (n, n_au)
        out: dict[str, np.ndarray] = {}
        for i, row in enumerate(stack):
            for m, a in fn(dict(zip(names, row.tolist()))).items():
                if m not in out:
                    out[m] = np.zeros(len(stack))
                out[m][i] = a
        return out

    return mapped


def _finite(x, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.floating, np.integer)):
        raise TimelineError(f"{what} must be a number, got {x!r}")
    x = float(x)
    if not math.isfinite(x):
        raise TimelineError(f"{what} must be finite, got {x!r}")
    return x


# --- keyframes and interpolation ------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Keyframe:
    """A key: ``time`` (s), ``value``, ``interp`` of the segment that starts at this key."""

    time: float
    value: float
    interp: str = "smooth"

    def __post_init__(self):
        object.__setattr__(self, "time", _finite(self.time, "keyframe time"))
        object.__setattr__(self, "value", _finite(self.value, "keyframe value"))
        if abs(self.time) > MAX_TIME or abs(self.value) > MAX_VALUE:
            raise TimelineError(
                f"keyframe out of range: time {self.time:g} s (|t| <= {MAX_TIME:g}), "
                f"value {self.value:g} (|v| <= {MAX_VALUE:g})"
            )
        if self.interp not in INTERPOLATIONS:
            raise TimelineError(
                f"unknown interpolation {self.interp!r} (use one of {', '.join(INTERPOLATIONS)})"
            )

    def replace(self, **changes) -> Keyframe:
        return dataclasses.replace(self, **changes)


def pchip_slopes(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Fritsch-Carlson monotone slopes at the knots (PCHIP, same as scipy's PchipInterpolator).

    t : (n,) strictly increasing seconds; v : (n,) values. Returns (n,) slopes dv/dt.
    Interior: 0 where the secants change sign or one is 0, else the weighted harmonic mean
    (w1 = 2h_k + h_{k-1}, w2 = h_k + 2h_{k-1}). Ends: the one-sided three-point formula,
    clamped to 0 on a sign change and to 3*secant when the secants differ in sign.
    """
    n = len(t)
    if n < 2:
        return np.zeros(n)
    h = np.diff(t)
    m = np.diff(v) / h
    if n == 2:
        return np.array([m[0], m[0]])
    d = np.zeros(n)
    m0, m1 = m[:-1], m[1:]
    h0, h1 = h[:-1], h[1:]
    w1 = 2 * h1 + h0
    w2 = h1 + 2 * h0
    ok = (np.sign(m0) * np.sign(m1)) > 0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        harm = (w1 + w2) / (w1 / m0 + w2 / m1)  # a tiny secant overflows to inf: slope -> 0
    d[1:-1] = np.where(ok, harm, 0.0)
    d[0] = _pchip_end(h[0], h[1], m[0], m[1])
    d[-1] = _pchip_end(h[-1], h[-2], m[-1], m[-2])
    return d


def _pchip_end(h0, h1, m0, m1) -> float:
    d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    if np.sign(d) != np.sign(m0):
        return 0.0
    if np.sign(m0) != np.sign(m1) and abs(d) > abs(3 * m0):
        return 3 * m0
    return float(d)


_INTERP_CODE = {name: i for i, name in enumerate(INTERPOLATIONS)}


def evaluate_keys(
    t: np.ndarray, v: np.ndarray, codes: np.ndarray, slopes: np.ndarray, times: np.ndarray
) -> np.ndarray:
    """Evaluate a key set at ``times`` (vectorised, one searchsorted and a Hermite per sample).

    t, v, codes (0 constant, 1 linear, 2 smooth), slopes : (n,) per key; times : any shape (s).
    Returns the values, same shape as ``times``. A linear segment is a Hermite with both slopes
    equal to the secant, a smooth one uses the PCHIP slopes, a constant one holds v_i.
    """
    times = np.asarray(times, dtype=float)
    n = len(t)
    if n == 0:
        return np.zeros(times.shape)
    if n == 1:
        return np.full(times.shape, v[0])
    flat = times.ravel()
    i = np.clip(np.searchsorted(t, flat, side="right") - 1, 0, n - 2)
    h = t[i + 1] - t[i]
    s = np.clip((flat - t[i]) / h, 0.0, 1.0)
    v0, v1 = v[i], v[i + 1]
    code = codes[i]
    secant = (v1 - v0) / h
    d0 = np.where(code == 2, slopes[i], secant)
    d1 = np.where(code == 2, slopes[i + 1], secant)
    s2, s3 = s * s, s * s * s
    out = (
        (2 * s3 - 3 * s2 + 1) * v0
        + (s3 - 2 * s2 + s) * h * d0
        + (-2 * s3 + 3 * s2) * v1
        + (s3 - s2) * h * d1
    )
    out = np.where(code == 0, v0, out)
    out = np.where(flat >= t[-1], v[-1], out)  # hold the last value (also exact at the last key)
    out = np.where(flat <= t[0], v[0], out)
    return out.reshape(times.shape)


class Track:
    """Keys for one target: an AU (``target_kind="au"``, target e.g. ``"12"``) or a muscle.

    Keys are kept sorted by time, at most one per time (within ``TIME_EPS``). Signals:
    ``key_added(key)``, ``key_removed(key)``, ``key_moved(old, new)``, ``key_changed(old, new)``
    (interpolation change). The :class:`Timeline` relays them with the track as first argument.
    """

    key_added = Signal(object)
    key_removed = Signal(object)
    key_moved = Signal(object, object)
    key_changed = Signal(object, object)

    def __init__(self, target_kind: str, target: str, keys: Sequence[Keyframe] = ()):
        if target_kind not in TARGET_KINDS:
            raise TimelineError(
                f"track kind must be one of {', '.join(TARGET_KINDS)}, got {target_kind!r}"
            )
        if not isinstance(target, str) or not target:
            raise TimelineError(f"track target must be a non-empty string, got {target!r}")
        self.target_kind = target_kind
        self.target = target
        self._keys: list[Keyframe] = []
        self._cache: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        for k in sorted(keys, key=lambda k: k.time):
            if self._keys and k.time - self._keys[-1].time <= TIME_EPS:
                raise TimelineError(f"track {target}: two keys at time {k.time:g} s")
            self._keys.append(k)

    def __repr__(self) -> str:
        return f"Track({self.target_kind!r}, {self.target!r}, {len(self._keys)} keys)"

    @property
    def keys(self) -> tuple[Keyframe, ...]:
        return tuple(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    def _find(self, time: float) -> int | None:
        times = self._arrays()[0]
        if len(times) == 0:
            return None
        j = int(np.searchsorted(times, time))
        for c in (j - 1, j):
            if 0 <= c < len(times) and abs(times[c] - time) <= TIME_EPS:
                return c
        return None

    def key_at(self, time: float) -> Keyframe | None:
        j = self._find(float(time))
        return None if j is None else self._keys[j]

    def require_key(self, time: float) -> Keyframe:
        k = self.key_at(time)
        if k is None:
            raise TimelineError(f"track {self.target}: no key at {float(time):g} s")
        return k

    def _insert(self, key: Keyframe) -> None:
        if self._find(key.time) is not None:
            raise TimelineError(f"track {self.target}: a key already exists at {key.time:g} s")
        times = [k.time for k in self._keys]
        self._keys.insert(int(np.searchsorted(times, key.time)), key)
        self._cache = None

    def add_key(self, key: Keyframe) -> Keyframe:
        self._insert(key)
        self.key_added.emit(key)
        return key

    def remove_key(self, time: float) -> Keyframe:
        j = self._find(float(time))
        if j is None:
            raise TimelineError(f"track {self.target}: no key at {float(time):g} s")
        key = self._keys.pop(j)
        self._cache = None
        self.key_removed.emit(key)
        return key

    def move_key(self, time: float, new_time: float, new_value: float) -> Keyframe:
        """Move the key at ``time`` to ``(new_time, new_value)``; refuses to land on another key."""
        j = self._find(float(time))
        if j is None:
            raise TimelineError(f"track {self.target}: no key at {float(time):g} s")
        old = self._keys[j]
        new = old.replace(time=new_time, value=new_value)
        other = self._find(new.time)
        if other is not None and other != j:
            raise TimelineError(f"track {self.target}: a key already exists at {new.time:g} s")
        del self._keys[j]
        self._cache = None
        self._insert(new)
        self.key_moved.emit(old, new)
        return new

    def set_interp(self, time: float, interp: str) -> Keyframe:
        j = self._find(float(time))
        if j is None:
            raise TimelineError(f"track {self.target}: no key at {float(time):g} s")
        old = self._keys[j]
        new = old.replace(interp=interp)
        self._keys[j] = new
        self._cache = None
        self.key_changed.emit(old, new)
        return new

    def _arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if self._cache is None:
            t = np.array([k.time for k in self._keys], dtype=float)
            v = np.array([k.value for k in self._keys], dtype=float)
            codes = np.array([_INTERP_CODE[k.interp] for k in self._keys], dtype=np.int8)
            self._cache = (t, v, codes, pchip_slopes(t, v))
        return self._cache

    def evaluate(self, time: float) -> float:
        return float(self.evaluate_many(np.array([time]))[0])

    def evaluate_many(self, times) -> np.ndarray:
        """Values at ``times`` (any shape, seconds) -> same shape. Zeros for an empty track."""
        return evaluate_keys(*self._arrays(), times)

    def copy(self) -> Track:
        return Track(self.target_kind, self.target, self._keys)

    def to_dict(self) -> dict:
        return {
            "kind": self.target_kind,
            "target": self.target,
            "keys": [{"time": k.time, "value": k.value, "interp": k.interp} for k in self._keys],
        }


# --- AU events ------------------------------------------------------------------------------
def _smoothstep(s: np.ndarray) -> np.ndarray:
    return s * s * (3.0 - 2.0 * s)


@dataclasses.dataclass(frozen=True)
class AUEvent:
    """A FACS-coded action: onset [start, apex_start], apex [apex_start, apex_end] at ``intensity``,
    offset [apex_end, end]. Times in seconds, intensity in [0, 1].

    The onset and offset ramps are smoothsteps (3s^2 - 2s^3): monotone, zero slope at both ends,
    no overshoot. A zero-length onset/offset is a step. The event is 0 outside [start, end].
    """

    au: str
    start: float
    apex_start: float
    apex_end: float
    end: float
    intensity: float = 1.0

    def __post_init__(self):
        if not isinstance(self.au, str) or not self.au:
            raise TimelineError(f"AU event: au must be a non-empty string, got {self.au!r}")
        for f in ("start", "apex_start", "apex_end", "end", "intensity"):
            object.__setattr__(self, f, _finite(getattr(self, f), f"AU event {f}"))
        if max(abs(self.start), abs(self.end)) > MAX_TIME:
            raise TimelineError(f"AU event: times must be within +-{MAX_TIME:g} s")
        if not (self.start <= self.apex_start <= self.apex_end <= self.end):
            raise TimelineError(
                "AU event: times must satisfy start <= apex_start <= apex_end <= end, got "
                f"{self.start:g}, {self.apex_start:g}, {self.apex_end:g}, {self.end:g}"
            )
        if not 0.0 <= self.intensity <= 1.0:
            raise TimelineError(f"AU event: intensity must be in [0, 1], got {self.intensity:g}")

    def replace(self, **changes) -> AUEvent:
        return dataclasses.replace(self, **changes)

    def evaluate_many(self, times) -> np.ndarray:
        """Intensity profile at ``times`` (any shape, s) -> same shape, values in [0, intensity]."""
        t = np.asarray(times, dtype=float)
        onset = self.apex_start - self.start
        offset = self.end - self.apex_end
        with np.errstate(divide="ignore", invalid="ignore"):
            up = (
                np.clip((t - self.start) / onset, 0.0, 1.0)
                if onset > 0
                else (t >= self.start).astype(float)
            )
            down = (
                np.clip((self.end - t) / offset, 0.0, 1.0)
                if offset > 0
                else (t <= self.end).astype(float)
            )
        return self.intensity * np.minimum(_smoothstep(up), _smoothstep(down))

    def to_dict(self) -> dict:
        return {
            "au": self.au,
            "start": self.start,
            "apex_start": self.apex_start,
            "apex_end": self.apex_end,
            "end": self.end,
            "intensity": self.intensity,
        }


# --- lip source -----------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class LipSource:
    """The lip track as a timeline source (core/lipsync.py turns it into activations).

    ``path``: the lip-track file (absolute in memory, stored relative in a project), or ``data``:
    the embedded :class:`~nurbsface.core.lips.track.LipTrack` (a ``{"format":
    "nurbsface-liptrack", ...}`` dict is parsed into one; it is serialised again only on save),
    exactly one of the two, or neither while no track is chosen. ``enabled``: add its muscle
    activations on evaluation. ``offset``: seconds added to timeline time to get track time
    (sync nudge). :attr:`track` is the LipTrack either way (a file is read once, on first use).
    """

    path: Path | None = None
    data: Any = None  # LipTrack | None
    enabled: bool = True
    offset: float = 0.0
    _loaded: Any = dataclasses.field(default=None, compare=False, repr=False)

    def __post_init__(self):
        from .lips.track import LipTrack

        if self.path is not None and self.data is not None:
            raise TimelineError("lip source: give a path or embedded data, not both")
        if self.path is not None:
            object.__setattr__(self, "path", Path(self.path))
        if isinstance(self.data, Mapping):
            if self.data.get("format") != "nurbsface-liptrack":
                raise TimelineError(
                    "lip source: embedded data must be a 'nurbsface-liptrack' object"
                )
            object.__setattr__(self, "data", LipTrack.from_dict(dict(self.data)))
        elif self.data is not None and not isinstance(self.data, LipTrack):
            raise TimelineError("lip source: embedded data must be a LipTrack")
        object.__setattr__(self, "enabled", bool(self.enabled))
        object.__setattr__(self, "offset", _finite(self.offset, "lip source offset"))

    @property
    def track(self):
        """The LipTrack (embedded, or read from ``path`` once), or None without one."""
        if self.data is not None:
            return self.data
        if self.path is None:
            return None
        if self._loaded is None:
            from .lips.track import LipTrack

            object.__setattr__(self, "_loaded", LipTrack.load(self.path))
        return self._loaded

    def replace(self, **changes) -> LipSource:
        changes.setdefault("_loaded", self._loaded if "path" not in changes else None)
        return dataclasses.replace(self, **changes)


# --- the timeline ---------------------------------------------------------------------------
class Timeline:
    """Tracks, AU events and a lip source over ``duration`` seconds at ``fps`` frames per second.

    Signals (emit after the change): ``track_added(track)``, ``track_removed(track)``,
    ``key_added(track, key)``, ``key_removed(track, key)``, ``key_moved(track, old, new)``,
    ``key_changed(track, old, new)``, ``event_added(event)``, ``event_removed(event)``,
    ``event_changed(old, new)``, ``lip_source_changed(lip_source)``, ``settings_changed()``
    (fps/duration), and ``changed()`` once per edit (once per :meth:`batch`): a view that just
    redraws listens to ``changed`` only.
    """

    track_added = Signal(object)
    track_removed = Signal(object)
    key_added = Signal(object, object)
    key_removed = Signal(object, object)
    key_moved = Signal(object, object, object)
    key_changed = Signal(object, object, object)
    event_added = Signal(object)
    event_removed = Signal(object)
    event_changed = Signal(object, object)
    lip_source_changed = Signal(object)
    settings_changed = Signal()
    changed = Signal()

    def __init__(
        self,
        fps: float = 25.0,
        duration: float = 5.0,
        tracks: Sequence[Track] = (),
        events: Sequence[AUEvent] = (),
        lip_source: LipSource | None = None,
    ):
        self._fps = self._check_fps(fps)
        self._duration = self._check_duration(duration)
        self._tracks: list[Track] = []
        self._events: list[AUEvent] = list(events)
        self._lip = lip_source
        self._batch = 0
        self._pending = False
        for tr in tracks:
            self._attach(tr, None)

    # --- settings ---------------------------------------------------------------------------
    @staticmethod
    def _check_fps(fps) -> float:
        fps = _finite(fps, "fps")
        if not 0 < fps <= MAX_FPS:
            raise TimelineError(f"fps must be in (0, {MAX_FPS:g}], got {fps:g}")
        return fps

    @staticmethod
    def _check_duration(d) -> float:
        d = _finite(d, "duration")
        if not 0 <= d <= MAX_DURATION:
            raise TimelineError(f"duration must be in [0, {MAX_DURATION:g}] s, got {d:g}")
        return d

    @property
    def fps(self) -> float:
        return self._fps

    @property
    def duration(self) -> float:
        return self._duration

    def set_fps(self, fps: float) -> None:
        self._fps = self._check_fps(fps)
        self.settings_changed.emit()
        self._changed()

    def set_duration(self, duration: float) -> None:
        self._duration = self._check_duration(duration)
        self.settings_changed.emit()
        self._changed()

    @property
    def n_frames(self) -> int:
        """Frames k = 0 .. n_frames-1 at times k / fps; n_frames = max(1, round(duration * fps))."""
        return max(1, int(round(self._duration * self._fps)))

    def frame_times(self) -> np.ndarray:
        """(n_frames,) seconds."""
        return np.arange(self.n_frames) / self._fps

    # --- change notification ----------------------------------------------------------------
    def _changed(self) -> None:
        if self._batch:
            self._pending = True
        else:
            self.changed.emit()

    @contextlib.contextmanager
    def batch(self) -> Iterator[None]:
        """Emit ``changed`` once at the end of the block (fine-grained signals still fire)."""
        self._batch += 1
        try:
            yield
        finally:
            self._batch -= 1
            if self._batch == 0 and self._pending:
                self._pending = False
                self.changed.emit()

    # --- tracks -----------------------------------------------------------------------------
    @property
    def tracks(self) -> tuple[Track, ...]:
        return tuple(self._tracks)

    @property
    def events(self) -> tuple[AUEvent, ...]:
        return tuple(self._events)

    @property
    def lip_source(self) -> LipSource | None:
        return self._lip

    def find_track(self, kind: str, target: str) -> Track | None:
        for tr in self._tracks:
            if tr.target_kind == kind and tr.target == target:
                return tr
        return None

    def track(self, kind: str, target: str) -> Track:
        tr = self.find_track(kind, target)
        if tr is None:
            raise TimelineError(f"no {kind} track for {target!r}")
        return tr

    def track_index(self, kind: str, target: str) -> int:
        return self._tracks.index(self.track(kind, target))

    def _attach(self, track: Track, index: int | None) -> None:
        if not isinstance(track, Track):
            raise TimelineError(f"not a Track: {track!r}")
        if self.find_track(track.target_kind, track.target) is not None:
            raise TimelineError(f"a {track.target_kind} track for {track.target!r} already exists")
        if index is None:
            self._tracks.append(track)
        else:
            self._tracks.insert(index, track)
        track.key_added.connect(self._on_key_added)
        track.key_removed.connect(self._on_key_removed)
        track.key_moved.connect(self._on_key_moved)
        track.key_changed.connect(self._on_key_changed)

    def _on_key_added(self, key):
        self.key_added.emit(Signal.sender(), key)
        self._changed()

    def _on_key_removed(self, key):
        self.key_removed.emit(Signal.sender(), key)
        self._changed()

    def _on_key_moved(self, old, new):
        self.key_moved.emit(Signal.sender(), old, new)
        self._changed()

    def _on_key_changed(self, old, new):
        self.key_changed.emit(Signal.sender(), old, new)
        self._changed()

    def add_track(self, track: Track, index: int | None = None) -> Track:
        self._attach(track, index)
        self.track_added.emit(track)
        self._changed()
        return track

    def remove_track(self, kind: str, target: str) -> Track:
        tr = self.track(kind, target)
        self._tracks.remove(tr)
        tr.key_added.disconnect(self._on_key_added)
        tr.key_removed.disconnect(self._on_key_removed)
        tr.key_moved.disconnect(self._on_key_moved)
        tr.key_changed.disconnect(self._on_key_changed)
        self.track_removed.emit(tr)
        self._changed()
        return tr

    # --- events -----------------------------------------------------------------------------
    def event_index(self, event: AUEvent) -> int:
        for i, e in enumerate(self._events):
            if e is event:
                return i
        for i, e in enumerate(self._events):
            if e == event:
                return i
        raise TimelineError(f"no such AU event: {event!r}")

    def add_event(self, event: AUEvent, index: int | None = None) -> AUEvent:
        if not isinstance(event, AUEvent):
            raise TimelineError(f"not an AUEvent: {event!r}")
        if index is None:
            self._events.append(event)
        else:
            self._events.insert(index, event)
        self.event_added.emit(event)
        self._changed()
        return event

    def remove_event(self, event: AUEvent) -> AUEvent:
        ev = self._events.pop(self.event_index(event))
        self.event_removed.emit(ev)
        self._changed()
        return ev

    def replace_event(self, old: AUEvent, new: AUEvent) -> None:
        i = self.event_index(old)
        old = self._events[i]
        self._events[i] = new
        self.event_changed.emit(old, new)
        self._changed()

    def set_lip_source(self, lip_source: LipSource | None) -> None:
        self._lip = lip_source
        self.lip_source_changed.emit(lip_source)
        self._changed()

    # --- evaluation -------------------------------------------------------------------------
    def au_names(self) -> list[str]:
        names = {tr.target for tr in self._tracks if tr.target_kind == "au"}
        names.update(e.au for e in self._events)
        return sorted(names, key=_au_sort_key)

    def evaluate_many(
        self,
        times,
        au_to_muscles: AUToMuscles | None = None,
        lip_fn: LipFn | None = None,
        muscle_range: tuple[float, float] | None = (0.0, 1.0),
        *,
        overrides: Mapping[tuple[str, str], float] | None = None,
        live: Mapping[str, float] | None = None,
    ) -> dict[str, dict[str, np.ndarray]]:
        """Evaluate at ``times`` ((n,) seconds) -> ``{"au": {au: (n,)}, "muscle": {m: (n,)}}``.

        ``au_to_muscles(au_values)`` maps ``{au: (n,) array}`` to ``{muscle: (n,) array}`` (it must
        work elementwise on arrays; a linear FACS table does). ``lip_fn(track_times)`` gives
        ``{muscle: (n,)}`` from the lip track (called with ``times + lip_source.offset``, only when
        the lip source is enabled). See the module docstring for how the sources combine.

        ``overrides`` ``{(kind, target): value}`` (the editor's slider pose): an AU value replaces
        that AU's tracks and events, a muscle value replaces that muscle's own keyframe track.
        ``live`` ``{muscle: activation}`` (live mode) replaces the lip source.
        """
        t = np.atleast_1d(np.asarray(times, dtype=float))
        if t.ndim != 1:
            raise TimelineError(f"times must be 1-D, got shape {t.shape}")
        n = len(t)
        au: dict[str, np.ndarray] = {}
        for tr in self._tracks:
            if tr.target_kind == "au" and len(tr):
                au[tr.target] = au.get(tr.target, 0.0) + tr.evaluate_many(t)
        for e in self._events:
            au[e.au] = au.get(e.au, 0.0) + e.evaluate_many(t)
        au = {k: np.clip(np.broadcast_to(v, (n,)), 0.0, 1.0) for k, v in au.items()}
        muscle_ov: dict[str, float] = {}
        for (kind, target), v in (overrides or {}).items():
            if kind == "au":
                au[target] = np.full(n, float(v))
            else:
                muscle_ov[target] = float(v)
        muscle: dict[str, np.ndarray] = {}

        def add(name, values):
            arr = np.broadcast_to(np.asarray(values, dtype=float), (n,))
            muscle[name] = muscle[name] + arr if name in muscle else arr.copy()

        if au_to_muscles is not None and au:
            for m, val in au_to_muscles(dict(au)).items():
                add(m, val)
        if live is not None:
            for m, val in live.items():
                add(m, val)
        elif lip_fn is not None and self._lip is not None and self._lip.enabled:
            for m, val in lip_fn(t + self._lip.offset).items():
                add(m, val)
        for tr in self._tracks:
            if tr.target_kind == "muscle" and len(tr) and tr.target not in muscle_ov:
                add(tr.target, tr.evaluate_many(t))
        for m, v in muscle_ov.items():
            add(m, v)
        if muscle_range is not None:
            muscle = {k: np.clip(v, *muscle_range) for k, v in muscle.items()}
        return {"au": au, "muscle": muscle}

    def evaluate(
        self,
        t: float,
        au_to_muscles: AUToMuscles | None = None,
        lip_fn: LipFn | None = None,
        muscle_range: tuple[float, float] | None = (0.0, 1.0),
        *,
        overrides: Mapping[tuple[str, str], float] | None = None,
        live: Mapping[str, float] | None = None,
    ) -> dict[str, dict[str, float]]:
        """Evaluate at one time (s) -> ``{"au": {au: value}, "muscle": {m: value}}`` (floats)."""
        res = self.evaluate_many(
            np.array([float(t)]),
            au_to_muscles,
            lip_fn,
            muscle_range,
            overrides=overrides,
            live=live,
        )
        return {kind: {k: float(v[0]) for k, v in d.items()} for kind, d in res.items()}

    # --- serialisation ----------------------------------------------------------------------
    def to_dict(self, relpath: Callable[[Path], str] | None = None) -> dict:
        """JSON-ready dict. ``relpath(path) -> str`` turns the lip-track path into a stored string."""
        lip = None
        if self._lip is not None:
            track: dict | None = None
            if self._lip.path is not None:
                track = {"path": relpath(self._lip.path) if relpath else self._lip.path.as_posix()}
            elif self._lip.data is not None:
                track = {"embedded": self._lip.data.to_dict()}
            lip = {"enabled": self._lip.enabled, "offset": self._lip.offset, "track": track}
        return {
            "fps": self._fps,
            "duration": self._duration,
            "tracks": [tr.to_dict() for tr in self._tracks],
            "events": [e.to_dict() for e in self._events],
            "lip_source": lip,
        }

    @classmethod
    def from_dict(
        cls,
        data,
        source=None,
        field: str = "timeline",
        resolve: Callable[[str, str], Path] | None = None,
    ) -> Timeline:
        """Validate and build. Errors are :class:`FileFormatError` naming ``source`` and the field
        (``timeline.tracks[2].keys[0].time``). ``resolve(stored, field) -> Path`` turns a stored
        lip-track path into a real one (the project checks that it exists)."""
        r = Reader(source)
        obj = r.obj(
            data, field, required=("fps", "duration", "tracks", "events"), optional=("lip_source",)
        )
        fps = r.number(obj["fps"], f"{field}.fps", lo=0.0, lo_open=True, hi=MAX_FPS)
        duration = r.number(obj["duration"], f"{field}.duration", lo=0.0, hi=MAX_DURATION)
        tracks: list[Track] = []
        seen: set[tuple[str, str]] = set()
        for i, td in enumerate(r.array(obj["tracks"], f"{field}.tracks")):
            f = f"{field}.tracks[{i}]"
            tobj = r.obj(td, f, required=("kind", "target", "keys"))
            kind = r.choice(tobj["kind"], f"{f}.kind", TARGET_KINDS)
            target = r.string(tobj["target"], f"{f}.target")
            if (kind, target) in seen:
                raise FileFormatError(
                    source, f"a second {kind} track for {target!r}", f"{f}.target"
                )
            seen.add((kind, target))
            keys: list[Keyframe] = []
            for j, kd in enumerate(r.array(tobj["keys"], f"{f}.keys")):
                fk = f"{f}.keys[{j}]"
                kobj = r.obj(kd, fk, required=("time", "value", "interp"))
                time = r.number(kobj["time"], f"{fk}.time", lo=-MAX_TIME, hi=MAX_TIME)
                value = r.number(kobj["value"], f"{fk}.value", lo=-MAX_VALUE, hi=MAX_VALUE)
                interp = r.choice(kobj["interp"], f"{fk}.interp", INTERPOLATIONS)
                if keys and time - keys[-1].time <= TIME_EPS:
                    raise FileFormatError(
                        source, "keys must be in strictly increasing time order", f"{fk}.time"
                    )
                keys.append(Keyframe(time, value, interp))
            tracks.append(Track(kind, target, keys))
        events: list[AUEvent] = []
        for i, ed in enumerate(r.array(obj["events"], f"{field}.events")):
            f = f"{field}.events[{i}]"
            eobj = r.obj(
                ed, f, required=("au", "start", "apex_start", "apex_end", "end", "intensity")
            )
            au = r.string(eobj["au"], f"{f}.au")
            start, apex_start, apex_end, end = (
                r.number(eobj[k], f"{f}.{k}", lo=-MAX_TIME, hi=MAX_TIME)
                for k in ("start", "apex_start", "apex_end", "end")
            )
            inten = r.number(eobj["intensity"], f"{f}.intensity", lo=0.0, hi=1.0)
            try:
                events.append(AUEvent(au, start, apex_start, apex_end, end, inten))
            except TimelineError as exc:
                raise FileFormatError(source, str(exc), f) from None
        lip = None
        if obj.get("lip_source") is not None:
            f = f"{field}.lip_source"
            lobj = r.obj(obj["lip_source"], f, required=("enabled", "offset", "track"))
            enabled = r.boolean(lobj["enabled"], f"{f}.enabled")
            offset = r.number(lobj["offset"], f"{f}.offset", lo=-MAX_TIME, hi=MAX_TIME)
            path = data_ = None
            if lobj["track"] is not None:
                tobj = r.obj(lobj["track"], f"{f}.track", optional=("path", "embedded"))
                if len(tobj) != 1:
                    raise FileFormatError(
                        source, "give exactly one of 'path' or 'embedded'", f"{f}.track"
                    )
                if "path" in tobj:
                    stored = r.string(tobj["path"], f"{f}.track.path")
                    path = resolve(stored, f"{f}.track.path") if resolve else Path(stored)
                else:
                    from .lips.track import LipTrack

                    where = f"{f}.track.embedded"
                    try:
                        data_ = LipTrack.from_dict(
                            r.obj(tobj["embedded"], where, opaque=True), source
                        )
                    except FileFormatError as exc:
                        raise FileFormatError(
                            source, exc.problem, f"{where}.{exc.field}" if exc.field else where
                        ) from None
            lip = LipSource(path=path, data=data_, enabled=enabled, offset=offset)
        return cls(fps, duration, tracks, events, lip)


def _au_sort_key(name: str):
    digits = "".join(ch for ch in name if ch.isdigit())
    return (int(digits) if digits else 10**9, name)


# --- baking ---------------------------------------------------------------------------------
def sampled_fn(times, values: Mapping[str, Any]) -> LipFn:
    """A source callable (``lip_fn`` of :meth:`Timeline.evaluate_many`) from sampled curves.

    times : (T,) increasing seconds (e.g. video frame k at k / fps); values : {name: (T,)}.
    Returns ``fn(t) -> {name: (n,)}``, linear between samples, held outside (np.interp).
    The lip-sync result (per-frame muscle activations) becomes a timeline source this way.
    """
    ts = np.asarray(times, dtype=float).ravel()
    vals = {k: np.asarray(v, dtype=float).ravel() for k, v in values.items()}
    for k, v in vals.items():
        if v.shape != ts.shape:
            raise TimelineError(f"sampled source {k!r}: {len(v)} values for {len(ts)} times")

    def fn(t) -> dict[str, np.ndarray]:
        t = np.asarray(t, dtype=float)
        return {k: np.interp(t, ts, v) for k, v in vals.items()}

    return fn


def bake_tracks(
    times,
    values: Mapping[str, Any],
    target_kind: str = "muscle",
    tolerance: float = 0.01,
    interp: str = "linear",
) -> list[Track]:
    """:func:`bake_track` for each curve of ``values`` {name: (T,)}: the tracks to give to
    ``commands.BakeLipTrack`` (names sorted, so the result is deterministic)."""
    return [bake_track(times, values[k], target_kind, k, tolerance, interp) for k in sorted(values)]


def rdp_indices(t: np.ndarray, v: np.ndarray, tolerance: float) -> np.ndarray:
    """Ramer-Douglas-Peucker (Ramer 1972, Douglas & Peucker 1973) on a sampled curve (t, v).

    The distance is the vertical one, |v_i - chord(t_i)| (value units): the kept points' linear
    interpolation is within ``tolerance`` of every sample. Returns sorted indices (first and last
    always kept). Iterative, one vectorised distance per split; O(n log n) typical.
    """
    n = len(t)
    if n <= 2:
        return np.arange(n)
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        ts, vs = t[a + 1 : b], v[a + 1 : b]
        chord = v[a] + (v[b] - v[a]) * (ts - t[a]) / (t[b] - t[a])
        err = np.abs(vs - chord)
        j = int(np.argmax(err))
        if err[j] > tolerance:
            m = a + 1 + j
            keep[m] = True
            stack.append((a, m))
            stack.append((m, b))
    return np.flatnonzero(keep)


def _refine_smooth(t: np.ndarray, v: np.ndarray, tolerance: float) -> np.ndarray:
    """Greedy key insertion for smooth (PCHIP) keys: start from the ends and the global extrema;
    each round, every segment whose worst sample misses by more than ``tolerance`` gets that sample
    as a new key. Stops when every sample is within tolerance (at worst every sample is a key)."""
    n = len(t)
    keep = np.zeros(n, dtype=bool)
    keep[[0, n - 1, int(np.argmax(v)), int(np.argmin(v))]] = True
    codes = None
    while True:
        idx = np.flatnonzero(keep)
        kt, kv = t[idx], v[idx]
        if codes is None or len(codes) != len(idx):
            codes = np.full(len(idx), _INTERP_CODE["smooth"], dtype=np.int8)
        err = np.abs(evaluate_keys(kt, kv, codes, pchip_slopes(kt, kv), t) - v)
        err[keep] = 0.0
        if err.max() <= tolerance:
            return _prune_smooth(t, v, idx, tolerance)
        seg = np.searchsorted(idx, np.arange(n), side="right") - 1  # segment of each sample
        bad = err > tolerance
        # worst sample of each bad segment: sort by (segment, -err) and take the first per segment
        cand = np.flatnonzero(bad)
        order = np.lexsort((-err[cand], seg[cand]))
        cand = cand[order]
        first = np.ones(len(cand), dtype=bool)
        first[1:] = seg[cand][1:] != seg[cand][:-1]
        keep[cand[first]] = True


def _smooth_error(t, v, idx) -> float:
    kt, kv = t[idx], v[idx]
    codes = np.full(len(idx), _INTERP_CODE["smooth"], dtype=np.int8)
    return float(np.abs(evaluate_keys(kt, kv, codes, pchip_slopes(kt, kv), t) - v).max())


def _prune_smooth(t, v, idx, tolerance) -> np.ndarray:
    """Drop every interior key whose removal keeps all samples within tolerance (one pass)."""
    keep = list(idx)
    i = 1
    while i < len(keep) - 1:
        trial = keep[:i] + keep[i + 1 :]
        if _smooth_error(t, v, np.array(trial)) <= tolerance:
            keep = trial
        else:
            i += 1
    return np.array(keep)


def bake_track(
    times, values, target_kind: str, target: str, tolerance: float = 0.01, interp: str = "linear"
) -> Track:
    """Bake a sampled curve (a lip-driven muscle activation, say) into an editable keyframe track.

    times : (n,) strictly increasing seconds; values : (n,). Keys are a subset of the samples, and
    the track is within ``tolerance`` (value units) of every sample:

    * ``interp="linear"`` (default): Ramer-Douglas-Peucker (:func:`rdp_indices`), ~1 ms per 1000
      samples;
    * ``interp="smooth"``: greedy insertion against the PCHIP curve (:func:`_refine_smooth`) then
      a pruning pass: C1 playback and fewer keys than linear on clean smooth motion (sin^2: 18 vs
      32 keys at 0.005), but more keys on jittery measured data (PCHIP flattens at every local
      extremum: 1800 noisy samples, tol 0.01: 230 vs 158 keys) and ~40x slower.

    Returns a new :class:`Track` (not attached to a timeline).
    """
    t = np.asarray(times, dtype=float).ravel()
    v = np.asarray(values, dtype=float).ravel()
    if t.shape != v.shape:
        raise TimelineError(f"bake: times and values differ in length ({len(t)} vs {len(v)})")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
        raise TimelineError("bake: times and values must be finite")
    if len(t) > 1 and np.any(np.diff(t) <= TIME_EPS):
        raise TimelineError("bake: times must be strictly increasing")
    if not tolerance >= 0:
        raise TimelineError(f"bake: tolerance must be >= 0, got {tolerance!r}")
    if interp not in ("linear", "smooth"):
        raise TimelineError(f"bake: interp must be 'linear' or 'smooth', got {interp!r}")
    if len(t) <= 2:
        idx = np.arange(len(t))
    elif interp == "smooth":
        idx = _refine_smooth(t, v, float(tolerance))
    else:
        idx = rdp_indices(t, v, float(tolerance))
    return Track(target_kind, target, [Keyframe(t[i], v[i], interp) for i in idx])
