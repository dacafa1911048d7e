"""The editor's controller: owns the document (mesh, muscles, timeline, activations), runs every edit
through the undo stack, and tells the views what changed.

Data flow: a widget asks the controller for an edit -> the controller pushes a core Command on the
:class:`~nurbsface.app.undo.EditorUndoStack` -> the command mutates a core model -> the model's
event (or the command's callback) marks the controller dirty -> one 0 ms QTimer later the mesh is
deformed once and the viewport's points are moved in place. Many events in one event-loop turn give
one deformation and one render.

The head is posed by the core engine: :attr:`EditorController.scene` is a
:class:`nurbsface.core.scene.Scene` over the open document, the same evaluation the CLI and the
exporters use (:func:`nurbsface.core.scene.head_activations`), with the slider pose and live
mode's activations passed in.
"""

from __future__ import annotations

import copy
import logging
import time
from pathlib import Path

import numpy as np
from PySide6.QtCore import QObject, Qt, QTimer, Signal

from nurbsface.core.errors import NurbsfaceError

from ..undo import EditorUndoStack
from .facs import FacsView
from .muscles import MuscleAdapter

log = logging.getLogger(__name__)


class EditorController(QObject):
    """Document state + edits. Signals carry no heavy payloads; views read the state back.

    The document is a core :class:`~nurbsface.core.project.Project` (``self.project``): mesh,
    muscles, timeline, video, gains. On top of it the controller keeps the editor's session state:
    the playhead ``time`` (s), the slider *pose* ``overrides`` ``{(kind, target): value}`` (what
    the sliders set where no key is under the playhead; dropped when the playhead moves, as in
    Blender), the selected muscle and the points of a muscle being added.
    """

    meshReplaced = Signal()  # a new mesh (structure) is in place
    deformed = Signal()  # self.vertices changed (after coalescing)
    musclesChanged = Signal()  # muscle set structure or parameters changed
    selectionChanged = Signal()  # selected muscle / pending points changed
    poseChanged = Signal()  # slider values (overrides or timeline values) changed
    timeChanged = Signal(float)  # playhead moved (seconds)
    timelineChanged = Signal()  # tracks/keys/events changed
    documentChanged = Signal()  # path / dirty flag changed (title bar)
    lipChanged = Signal()  # lip track / video changed
    error = Signal(str)  # a one-line message for the user
    status = Signal(str)
    info = Signal(str)  # a one-line notice for the message bar (not an error)

    AUTOSAVE_MS = 60_000

    def __init__(self, parent=None):
        super().__init__(parent)
        self.undo_stack = EditorUndoStack(self)
        self.undo_stack.failed.connect(self.error)
        self.undo_stack.cleanChanged.connect(self._on_clean_changed)
        self.project = None
        self.mesh = None
        self.muscles: MuscleAdapter | None = None
        self.facs = FacsView()
        self.scene = None  # core Scene of the open document (the engine that poses the head)
        from .lipreview import LipReview

        self.lip = LipReview(self)
        self.lip.changed.connect(self._on_lip_changed)
        self.rest: np.ndarray | None = None
        self.vertices: np.ndarray | None = None
        self.time = 0.0
        self.overrides: dict[tuple[str, str], float] = {}
        self.selected: str | None = None
        self.pending: list[int] = []
        self.pending_kind: str | None = None
        self.last_deform_s = 0.0
        self.activations: dict[str, float] = {}
        self.live: dict[str, float] | None = None
        self.au_values: dict[str, float] = {}
        self._dirty = False
        self._deform_timer = QTimer(self)
        self._deform_timer.setObjectName("deform")
        self._deform_timer.setSingleShot(True)
        self._deform_timer.setInterval(0)
        self._deform_timer.timeout.connect(self._flush)
        self._autosave_timer = QTimer(self)
        self._autosave_timer.setObjectName("autosave")
        self._autosave_timer.setInterval(self.AUTOSAVE_MS)
        self._autosave_timer.timeout.connect(self.autosave)
        self._timeline = None
        self._project_conn = None
        self.playing = False
        self._play_timer = QTimer(self)
        self._play_timer.setObjectName("playback")
        # a coarse timer (Qt's default) may fire up to 5% late: a 33 ms period played a 30 fps
        # video at ~27 frames a second although each frame took less than its period
        self._play_timer.setTimerType(Qt.PreciseTimer)
        self._play_timer.timeout.connect(self._tick)
        self._play_t0 = 0.0
        self._play_wall0 = 0.0
        self._play_frame = 0

    # ------------------------------------------------------------------ document
    @property
    def path(self) -> Path | None:
        return None if self.project is None else self.project.path

    @property
    def timeline(self):
        return None if self.project is None else self.project.timeline

    def load_builtin(self) -> None:
        """A new document on the built-in head (the muscle template placed on it)."""
        self.new_document()

    def new_document(self) -> None:
        from nurbsface.core.head import load_default_head
        from nurbsface.core.project import Project

        self._install(Project(), load_default_head())
        self.status.emit("new project on the built-in head — F1 shows the mouse and keys")

    def open_project(self, path, *, recover: bool = False, project=None) -> bool:
        """Load a project (or its autosave with ``recover``); False + error signal on failure.
        ``project``: an already loaded Project to install instead (the window's relink flow)."""
        from nurbsface.core import project as core_project
        from nurbsface.core.scene import load_project_head

        try:
            proj = (
                project
                if project is not None
                else (
                    core_project.load_recovery(path) if recover else core_project.Project.load(path)
                )
            )
            mesh = load_project_head(proj)
        except (NurbsfaceError, OSError, ValueError) as exc:
            self.error.emit(str(exc))
            return False
        self._install(proj, mesh)
        self.status.emit(f"opened {Path(path).name}")
        return True

    def save_project(self, path=None) -> bool:
        if self.project is None:
            return False
        try:
            target = self.project.save(path)
        except (NurbsfaceError, OSError) as exc:
            self.error.emit(str(exc))
            return False
        self.undo_stack.setClean()
        self.documentChanged.emit()
        self.status.emit(f"saved {target}")
        return True

    def autosave(self) -> None:
        """Write the autosave beside the project file when there are unsaved edits."""
        if self.project is None or self.project.path is None or not self.modified:
            return
        try:
            from nurbsface.core.project import write_autosave

            write_autosave(self.project)
        except Exception as exc:  # noqa: BLE001 - a timer slot never raises
            log.warning("autosave failed: %s", exc)

    def _install(self, project, mesh) -> None:
        if self._timeline is not None:
            try:
                self._timeline.changed.disconnect(self._on_timeline_changed)
            except Exception:  # noqa: BLE001
                pass
        self.project = project
        self.undo_stack.clear()
        self.overrides.clear()
        self.pending.clear()
        self.pending_kind = None
        self.landmark_target = None  # landmark picking belongs to the head it was started on
        self.selected = None
        self.time = 0.0
        self._timeline = project.timeline
        self._timeline.changed.connect(self._on_timeline_changed)
        self.mesh = mesh
        self.rest = np.asarray(mesh.vertices, dtype=float)
        self.vertices = self.rest.copy()
        from nurbsface.core.scene import Scene

        self.muscles = MuscleAdapter(project, mesh, self._on_muscles_changed)
        self.facs.set_muscles(self.muscles.names)
        self.scene = Scene(project, mesh, self.muscles.muscle_set, self.facs.table)
        if self._project_conn is not None:
            try:
                self._project_conn.field_changed.disconnect(self._on_project_field)
            except Exception:  # noqa: BLE001
                pass
        project.field_changed.connect(self._on_project_field)
        self._project_conn = project
        self.lip.sync()
        self.scene.set_lip(self.lip.track, self.lip.result)
        self._autosave_timer.start()
        self.meshReplaced.emit()
        self.musclesChanged.emit()
        self.timelineChanged.emit()
        self.lipChanged.emit()
        self.timeChanged.emit(self.time)
        self.selectionChanged.emit()
        self.documentChanged.emit()
        self.mark_dirty()

    def set_mesh(self, mesh) -> None:
        """Use ``mesh`` as the head of a new document (muscles placed from its landmarks)."""
        from nurbsface.core.project import Project

        proj = Project(mesh=mesh.source) if mesh.source else Project()
        self._install(proj, mesh)

    def import_mesh(self, path) -> bool:
        """Load a mesh file as the head; False (and an error signal) when it cannot be read."""
        from nurbsface.core.mesh import load_mesh

        try:
            mesh = load_mesh(path)
        except (NurbsfaceError, OSError, ValueError) as exc:
            self.error.emit(str(exc))
            return False
        from nurbsface.core.project import Project

        self._install(Project(mesh=Path(path)), mesh)
        self.status.emit(f"imported {Path(path).name}: {mesh.n_vertices} vertices")
        return True

    @property
    def modified(self) -> bool:
        return self.undo_stack.document_modified()

    def make_scene(self):
        """A core Scene of the current document with a private copy of the muscle set (for an
        export running while the user edits)."""
        import dataclasses

        from nurbsface.core.muscles import MuscleSet

        ms = MuscleSet.from_dict(self.muscles.data()).bind(self.mesh)
        return dataclasses.replace(self.scene, muscles=ms)

    # ------------------------------------------------------------------ edits
    def push(self, cmd) -> bool:
        """Run a core Command through the undo stack (the only way widgets change the models)."""
        return self.undo_stack.push_command(cmd)

    def end_drag(self) -> None:
        self.undo_stack.break_merge()

    def _on_clean_changed(self, _clean: bool) -> None:
        self.documentChanged.emit()

    def _on_lip_changed(self) -> None:
        if self.scene is not None:
            self.scene.set_lip(self.lip.track, self.lip.result)
        self.lipChanged.emit()
        self.mark_dirty()

    def _on_project_field(self, name: str) -> None:
        if name in ("video", "gains"):
            self.lip.sync()
            self.lipChanged.emit()
            self.mark_dirty()

    def _on_timeline_changed(self) -> None:
        self.lip.sync()
        tl = self.timeline
        if tl is not None:
            # a shorter timeline or a new frame rate (a video import, its undo) keeps the
            # playhead on the timeline and on a frame of it; the slider pose stays
            t = min(max(self.time, 0.0), self.last_time)
            t = min(round(t * tl.fps) / tl.fps, self.last_time)
            if t != self.time:
                self.time = t
                self.timeChanged.emit(t)
        self.timelineChanged.emit()
        self.poseChanged.emit()
        self.mark_dirty()

    def _on_muscles_changed(self) -> None:
        if self.scene is not None:
            self.scene.muscles = self.muscles.muscle_set
        if list(self.facs.known) != self.muscles.names:
            self.facs.set_muscles(self.muscles.names)
        self.musclesChanged.emit()
        self.mark_dirty()

    # ------------------------------------------------------------------ muscles
    def select_muscle(self, name: str | None) -> None:
        name = name or None
        if name is not None and (self.muscles is None or name not in self.muscles.names):
            name = None
        if name != self.selected:
            self.selected = name
            self.selectionChanged.emit()

    def _structure_edit(self, new_data: dict, text: str, select: str | None = None) -> bool:
        """Replace the muscle set by ``new_data`` (one undo step; the selection follows)."""
        from nurbsface.core.commands import CallbackCommand

        ms = self.muscles
        old_data, old_sel = ms.data(), self.selected

        def apply(d, sel):
            ms.set_data(copy.deepcopy(d))
            self.selected = sel if sel in ms.names else None
            self.selectionChanged.emit()

        return self.push(
            CallbackCommand(
                lambda: apply(new_data, select), lambda: apply(old_data, old_sel), text=text
            )
        )

    def _unique(self, base: str) -> str:
        names = set(self.muscles.names)
        if base not in names:
            return base
        i = 2
        while f"{base}_{i}" in names:
            i += 1
        return f"{base}_{i}"

    def start_add(self, kind: str) -> None:
        self.pending_kind = kind
        self.pending = []
        self.selected = None  # so that clicks pick new points instead of grabbing old ones
        self.landmark_target = None
        self.selectionChanged.emit()
        self.status.emit(f"adding a {kind} muscle: click its points on the skin")

    def cancel_add(self) -> None:
        self.pending_kind = None
        self.pending = []
        self.selectionChanged.emit()

    # -- landmarks (for an imported mesh) and template placement
    landmark_target: str | None = None

    def set_landmark_target(self, name: str | None) -> None:
        """The next picked vertex becomes landmark ``name`` (None: picks do not set landmarks)."""
        self.landmark_target = name or None
        self.selectionChanged.emit()

    def _set_landmarks(self, marks: dict) -> None:
        self.mesh.landmarks.clear()
        self.mesh.landmarks.update(marks)
        if self.project is not None:
            self.project._set("landmarks", dict(marks), emit=False)
        self.selectionChanged.emit()

    def set_landmark(self, name: str, vid: int) -> bool:
        from nurbsface.core.commands import CallbackCommand

        old = dict(self.mesh.landmarks)
        new = dict(old)
        new[name] = int(vid)
        return self.push(
            CallbackCommand(
                lambda: self._set_landmarks(new),
                lambda: self._set_landmarks(old),
                text=f"Set landmark {name}",
            )
        )

    def missing_landmarks(self) -> list[str]:
        from nurbsface.core.mesh import LANDMARK_NAMES

        return [n for n in LANDMARK_NAMES if n not in self.mesh.landmarks]

    def place_template(self) -> bool:
        """Replace the muscles by the built-in template placed from the landmarks (undoable)."""
        from nurbsface.core.placement import place_muscles

        try:
            ms = place_muscles(self.mesh)
        except (NurbsfaceError, ValueError) as exc:
            self.error.emit(f"cannot place the muscle template: {exc}")
            return False
        return self._structure_edit(ms.to_dict(), "Place muscle template")

    def pick_vertex(self, vid: int) -> None:
        """A vertex was picked in the viewport: a landmark, or a point of the muscle being added."""
        if self.landmark_target is not None:
            name = self.landmark_target
            self.set_landmark(name, vid)
            missing = self.missing_landmarks()
            self.landmark_target = missing[0] if missing else None
            self.status.emit(
                f"landmark {name} = vertex {vid}"
                + (f"; next: {self.landmark_target}" if self.landmark_target else "")
            )
            self.selectionChanged.emit()
            return
        if self.pending_kind is None:
            self.status.emit(f"vertex {vid} at {np.round(self.rest[vid], 3).tolist()}")
            return
        if vid in self.pending:
            return
        limit = 5 if self.pending_kind == "linear" else 16
        if len(self.pending) >= limit:
            self.error.emit(
                f"a {self.pending_kind} muscle has at most {limit} points: press Finish"
            )
            return
        self.pending.append(int(vid))
        self.selectionChanged.emit()

    def finish_add(self, name: str = "") -> bool:
        """Make the muscle from the picked points (an undoable edit)."""
        kind, pts_idx = self.pending_kind, list(self.pending)
        if kind is None:
            return False
        need = 3 if kind == "linear" else 4
        if len(pts_idx) < need:
            self.error.emit(f"a {kind} muscle needs at least {need} points; {len(pts_idx)} picked")
            return False
        pts = self.rest[pts_idx]
        name = self._unique(name or f"{kind}_muscle")
        if kind == "linear":
            length = float(np.linalg.norm(pts[-1] - pts[0]))
            m = {
                "name": name,
                "type": "linear",
                "control_points": pts.tolist(),
                "degree": min(2, len(pts) - 1),
                "reference": 0,
                "current": 0,
                "K": 1.0,
                "zone_angle": 40.0,
                "rs": 0.55 * length,
                "rf": 1.2 * length,
                "gain": 2.0,
                "samples": 16,
                "zone_axis": "centroid",
                "lip": "both",
                "fat": [],
            }
        else:
            # like the template's orbicularis oris: every other point driven (raising all weights
            # alike would leave a rational curve unchanged), gain 3
            r = float(np.linalg.norm(pts - pts.mean(axis=0), axis=1).mean())
            cur = list(range(1, len(pts), 2))
            m = {
                "name": name,
                "type": "sphincter",
                "control_points": pts.tolist(),
                "current": cur,
                "gains": [3.0] * len(cur),
                "degree": 3,
                "K": 1.0,
                "ra": 0.5 * r,
                "rb": 1.4 * r,
                "samples": 64,
            }
        data = self.muscles.data()
        data["muscles"] = list(data["muscles"]) + [m]
        self.pending_kind, self.pending = None, []
        ok = self._structure_edit(data, f"Add muscle {name}", select=name)
        if ok:
            self.status.emit(
                f"added {kind} muscle {name}: drive it with its slider, Ctrl+drag its points"
            )
        if not ok:
            self.selectionChanged.emit()
        return ok

    def delete_muscle(self, name: str) -> bool:
        data = self.muscles.data()
        data["muscles"] = [m for m in data["muscles"] if m["name"] != name]
        return self._structure_edit(data, f"Delete muscle {name}")

    def rename_muscle(self, old: str, new: str) -> bool:
        new = new.strip()
        if not new or new == old:
            return False
        if new in self.muscles.names:
            self.error.emit(f"there is already a muscle called {new!r}")
            self.musclesChanged.emit()
            return False
        data = self.muscles.data()
        for m in data["muscles"]:
            if m["name"] == old:
                m["name"] = new
        return self._structure_edit(data, f"Rename {old} to {new}", select=new)

    def duplicate_muscle(self, name: str) -> bool:
        data = self.muscles.data()
        src = next(m for m in data["muscles"] if m["name"] == name)
        dup = copy.deepcopy(src)
        dup["name"] = self._unique(f"{name}_copy")
        data["muscles"].append(dup)
        ok = self._structure_edit(data, f"Duplicate {name}", select=dup["name"])
        if ok:
            self.status.emit(f"duplicated {name} as {dup['name']}")
        return ok

    def mirror_muscle(self, name: str) -> bool:
        """A copy on the other side of the face (control points mirrored across the midline)."""
        data = self.muscles.data()
        src = next(m for m in data["muscles"] if m["name"] == name)
        dup = copy.deepcopy(src)
        pts = self.muscles.muscle_set.face.mirror_x(np.asarray(src["control_points"], float))
        # snap the mirrored points onto the nearest skin vertices
        from scipy.spatial import cKDTree

        _, idx = cKDTree(self.rest).query(pts)
        dup["control_points"] = self.rest[idx].tolist()
        for a, b in (("_l", "_r"), ("_r", "_l"), ("_L", "_R"), ("_R", "_L")):
            if name.endswith(a):
                dup["name"] = name[: -len(a)] + b
                break
        else:
            dup["name"] = f"{name}_mirror"
        dup["name"] = self._unique(dup["name"])
        data["muscles"].append(dup)
        ok = self._structure_edit(data, f"Mirror {name}", select=dup["name"])
        if ok:
            self.status.emit(f"mirrored {name} as {dup['name']}")
        return ok

    def set_muscle_param(self, name: str, param: str, value) -> bool:
        from nurbsface.core.commands import SetMuscleParam

        return self.push(SetMuscleParam(self.muscles, name, param, value))

    def set_fat(self, name: str, fat: list) -> bool:
        data = self.muscles.data()
        for m in data["muscles"]:
            if m["name"] == name:
                m["fat"] = [dict(f) for f in fat]
        return self._structure_edit(data, f"Fatty tissue of {name}", select=name)

    def set_driven(self, name: str, driven: list) -> bool:
        """A sphincter's driven control points ``[{"index", "gain"}]`` (one undo step; refused
        with a message when the muscle set would be invalid, e.g. an index out of range)."""
        data = self.muscles.data()
        for m in data["muscles"]:
            if m["name"] == name:
                m["current"] = [int(d["index"]) for d in driven]
                m["gains"] = [float(d["gain"]) for d in driven]
        return self._structure_edit(data, f"Driven points of {name}", select=name)

    def move_control_point(self, name: str, index: int, vid: int) -> bool:
        """Put control point ``index`` of ``name`` on vertex ``vid`` (drags merge)."""
        from nurbsface.core.commands import MoveControlPoint

        cur = self.muscles.control_points(name)[index]
        if np.allclose(cur, self.rest[vid]):
            return True
        return self.push(MoveControlPoint(self.muscles, name, index, self.rest[vid]))

    # ------------------------------------------------------------------ playhead and pose
    @property
    def last_time(self) -> float:
        """The playhead's latest position: the timeline's last frame, (n_frames - 1) / fps (a
        2.40 s video at 30 fps has frames 0-71: the end, 2.40 s, is no frame of it)."""
        tl = self.timeline
        return 0.0 if tl is None else (tl.n_frames - 1) / tl.fps

    def set_time(self, t: float) -> None:
        """Move the playhead (clamped to the timeline's frames); drops the slider pose."""
        tl = self.timeline
        t = float(max(0.0, min(float(t), self.last_time if tl is not None else float(t))))
        if tl is not None:
            t = min(round(t * tl.fps) / tl.fps, self.last_time)
        if t == self.time and not self.overrides:
            return
        self.time = t
        self.overrides.clear()
        self.timeChanged.emit(t)
        self.poseChanged.emit()
        self.mark_dirty()

    def step(self, frames: int) -> None:
        self.pause()
        self.set_time(self.time + frames / self.timeline.fps)

    playStateChanged = Signal(bool)

    def toggle_play(self) -> None:
        self.pause() if self.playing else self.play()

    def play(self) -> None:
        """Play at real speed (the wall clock drives the playhead; frames may be skipped)."""
        if self.timeline is None or self.playing:
            return
        if self.time >= self.last_time - 1e-9:
            self.set_time(0.0)
        self.playing = True
        self._play_t0 = self.time
        self._play_wall0 = time.perf_counter()
        self._play_frame = 0
        # ticks at twice the frame rate; a frame is shown when the wall clock enters it (see
        # _tick): a frame's work that overran its period delays the next frame by less than
        # half a period instead of dropping it
        self._play_timer.start(max(1, int(500 / self.timeline.fps)))
        self.playStateChanged.emit(True)

    def pause(self) -> None:
        if not self.playing:
            return
        self.playing = False
        self._play_timer.stop()
        self.playStateChanged.emit(False)

    def _tick(self) -> None:
        try:
            elapsed = time.perf_counter() - self._play_wall0
            if self._play_t0 + elapsed >= self.last_time:
                self.set_time(self.last_time)
                self.pause()
                return
            # the playhead steps frame by frame (from where play started) at the wall clock's
            # pace: the frame the clock is in, once; frames whose time passed while an earlier
            # one was drawn are dropped
            k = int(elapsed * self.timeline.fps + 1e-9)
            if k == self._play_frame:
                return
            self._play_frame = k
            self.set_time(self._play_t0 + k / self.timeline.fps)
        except Exception:  # noqa: BLE001
            log.exception("playback tick failed")
            self.pause()

    def _set_overrides(self, values: dict) -> None:
        self.overrides = dict(values)
        self.poseChanged.emit()
        self.mark_dirty()

    def set_slider(self, kind: str, target: str, value: float) -> None:
        """A slider moved: edit the key under the playhead if there is one, else the pose."""
        from nurbsface.core.commands import CallbackCommand, MoveKeyframe

        tl = self.timeline
        tr = tl.find_track(kind, target) if tl is not None else None
        if tr is not None and tr.key_at(self.time) is not None:
            self.push(MoveKeyframe(tl, kind, target, self.time, None, float(value)))
            return
        old = dict(self.overrides)
        new = dict(old)
        new[(kind, target)] = float(value)
        cmd = CallbackCommand(
            lambda: self._set_overrides(new),
            lambda: self._set_overrides(old),
            text=f"Set {'AU' if kind == 'au' else ''}{target}",
            merge_key=("pose", kind, target),
        )
        cmd.pose_only = True  # undoable, but poses are not saved: not a document change
        self.push(cmd)

    def apply_expression(self, name: str) -> None:
        """Set the sliders to a basic expression (one undo step)."""
        from nurbsface.core.commands import CallbackCommand

        aus = self.facs.expression(name)
        old = dict(self.overrides)
        new = {}
        for au in self.facs.au_ids():
            new[("au", au)] = float(aus.get(au, 0.0))
        for m, a in self.facs.expression_muscles(name).items():
            new[("muscle", m)] = a
        cmd = CallbackCommand(
            lambda: self._set_overrides(new),
            lambda: self._set_overrides(old),
            text=f"Expression: {name}",
        )
        cmd.pose_only = True
        self.push(cmd)

    def reset_pose(self) -> None:
        from nurbsface.core.commands import CallbackCommand

        if not self.overrides:
            return
        old = dict(self.overrides)
        cmd = CallbackCommand(
            lambda: self._set_overrides({}), lambda: self._set_overrides(old), text="Neutral pose"
        )
        cmd.pose_only = True
        self.push(cmd)

    def slider_values(self) -> dict[tuple[str, str], float]:
        """What each slider shows: the pose where set, else the timeline's value at the playhead."""
        ev = self.evaluate_timeline(self.time)
        out = {("au", k): v for k, v in ev["au"].items()}
        out.update({("muscle", k): v for k, v in self._muscle_track_values().items()})
        out.update(self.overrides)
        return out

    def keyed_targets(self) -> set[tuple[str, str]]:
        tl = self.timeline
        if tl is None:
            return set()
        return {(tr.target_kind, tr.target) for tr in tl.tracks if tr.key_at(self.time) is not None}

    def _muscle_track_values(self) -> dict[str, float]:
        tl = self.timeline
        return (
            {
                tr.target: float(tr.evaluate(self.time))
                for tr in tl.tracks
                if tr.target_kind == "muscle" and len(tr)
            }
            if tl is not None
            else {}
        )

    # ------------------------------------------------------------------ timeline edits
    def add_key(
        self, kind: str, target: str, value: float | None = None, interp: str = "smooth"
    ) -> bool:
        """Keyframe ``target`` at the playhead with the slider's value (or ``value``)."""
        from nurbsface.core.commands import AddKeyframe, MacroCommand
        from nurbsface.core.timeline import Keyframe

        v = self.slider_values().get((kind, target), 0.0) if value is None else float(value)
        cmds = self._rest_keys([(kind, target)])
        cmds.append(AddKeyframe(self.timeline, kind, target, Keyframe(self.time, float(v), interp)))
        ok = self.push(
            cmds[0] if len(cmds) == 1 else MacroCommand(cmds, text=f"Add keyframe ({target})")
        )
        if ok:
            self.overrides.pop((kind, target), None)
        return ok

    def key_pose(self) -> bool:
        """Keyframe every slider the pose has set (non-zero AUs and muscles) in one undo step."""
        from nurbsface.core.commands import AddKeyframe, MacroCommand
        from nurbsface.core.timeline import Keyframe

        vals = self.slider_values()
        keyed = {(tr.target_kind, tr.target) for tr in self.timeline.tracks}
        targets = [k for k, v in self.overrides.items() if v > 0 or k in keyed]
        if not targets:
            self.status.emit("nothing to key: move a slider or pick an expression first")
            return False
        cmds = self._rest_keys(targets)
        cmds += [
            AddKeyframe(
                self.timeline,
                kind,
                target,
                Keyframe(self.time, float(vals[(kind, target)]), "smooth"),
            )
            for kind, target in targets
        ]
        ok = self.push(MacroCommand(cmds, text=f"Key pose at {self.time:.2f} s"))
        if ok:
            for k in targets:
                self.overrides.pop(k, None)
            fr = round(self.time * self.timeline.fps)
            self.status.emit(f"keyed {len(targets)} slider(s) at {self.time:.2f} s (f{fr})")
        return ok

    def _rest_keys(self, targets) -> list:
        """A new track keyed after 0 s starts from rest: a 0 key at 0 s (else the timeline would
        hold its first value back to the start)."""
        from nurbsface.core.commands import AddKeyframe
        from nurbsface.core.timeline import Keyframe

        if self.time <= 0:
            return []
        return [
            AddKeyframe(self.timeline, kind, target, Keyframe(0.0, 0.0, "smooth"))
            for kind, target in targets
            if self.timeline.find_track(kind, target) is None
        ]

    def move_key(self, kind: str, target: str, t: float, new_t: float, new_v: float) -> bool:
        from nurbsface.core.commands import MoveKeyframe

        return self.push(MoveKeyframe(self.timeline, kind, target, t, new_t, new_v))

    def delete_key(self, kind: str, target: str, t: float) -> bool:
        from nurbsface.core.commands import DeleteKeyframe

        return self.push(DeleteKeyframe(self.timeline, kind, target, t))

    def set_interp(self, kind: str, target: str, t: float, interp: str) -> bool:
        from nurbsface.core.commands import SetInterpolation

        return self.push(SetInterpolation(self.timeline, kind, target, interp, [t]))

    def add_event(
        self,
        au: str,
        intensity: float = 1.0,
        onset: float = 0.25,
        apex: float = 0.5,
        offset: float = 0.35,
    ) -> bool:
        """An AU event starting at the playhead: onset, apex and offset durations in seconds."""
        from nurbsface.core.commands import AddEvent
        from nurbsface.core.timeline import AUEvent

        t = self.time
        ev = AUEvent(
            str(au), t, t + onset, t + onset + apex, t + onset + apex + offset, float(intensity)
        )
        return self.push(AddEvent(self.timeline, ev))

    def move_event(self, index: int, start: float) -> bool:
        """Shift AU event ``index`` (position in timeline.events) to begin at ``start`` (s);
        a drag merges into one undo step."""
        from nurbsface.core.commands import EditEvent

        ev = self.timeline.events[index]
        dt = float(start) - ev.start
        return self.push(
            EditEvent(
                self.timeline,
                ev,
                start=ev.start + dt,
                apex_start=ev.apex_start + dt,
                apex_end=ev.apex_end + dt,
                end=ev.end + dt,
            )
        )

    def edit_event(self, index: int, changes: dict | None = None, **fields) -> bool:
        """Set fields of AU event ``index`` (``start``, ``apex_start``, ``apex_end``, ``end`` in
        s, ``intensity`` in [0, 1]; absolute values) through one :class:`EditEvent`: the edits of
        one handle drag merge into one undo step (until :meth:`end_drag`). An edit breaking
        start <= apex_start <= apex_end <= end or the intensity range is refused with an error
        message and changes nothing."""
        from nurbsface.core.commands import EditEvent

        fields = {**(changes or {}), **fields}
        tl = self.timeline
        if tl is None or not 0 <= index < len(tl.events):
            self.error.emit(f"no AU event {index}")
            return False
        ev = tl.events[index]
        bad = set(fields) - {"start", "apex_start", "apex_end", "end", "intensity"}
        if bad:
            self.error.emit(f"AU event: unknown field(s) {', '.join(sorted(bad))}")
            return False
        fields = {k: float(v) for k, v in fields.items() if float(v) != getattr(ev, k)}
        if not fields:
            return True
        try:
            cmd = EditEvent(tl, ev, **fields)
        except NurbsfaceError as exc:
            self.error.emit(str(exc))
            return False
        return self.push(cmd)

    def set_lip_offset(self, seconds: float) -> bool:
        """The lip track's time offset (``LipSource.offset``, s added to timeline time to get
        track time); consecutive changes merge into one undo step (until :meth:`end_drag`)."""
        from nurbsface.core.commands import SetValue

        tl = self.timeline
        if tl is None or tl.lip_source is None:
            self.error.emit("no lip track: import a video first")
            return False
        v = float(seconds)
        if v == tl.lip_source.offset:
            return True
        return self.push(
            SetValue(
                tl,
                lambda t: t.lip_source.offset,
                lambda t, o: t.set_lip_source(t.lip_source.replace(offset=o)),
                v,
                text="Lip offset",
                merge_key=("lip-offset", id(tl)),
            )
        )

    def delete_event(self, index: int) -> bool:
        from nurbsface.core.commands import RemoveEvent

        return self.push(RemoveEvent(self.timeline, self.timeline.events[index]))

    def set_duration(self, d: float) -> bool:
        from nurbsface.core.commands import SetValue

        tl = self.timeline
        return self.push(
            SetValue(
                tl,
                "duration",
                lambda t, v: t.set_duration(v),
                float(d),
                text="Set duration",
                merge_key=("duration", id(tl)),
            )
        )

    # ------------------------------------------------------------------ evaluation
    def au_to_muscles(self, au_values):
        return self.facs.au_to_muscles(au_values)

    def lip_fn(self):
        return self.scene.lip_fn() if self.scene is not None else None

    def set_live_activations(self, acts: dict[str, float] | None) -> None:
        """Live mode: these muscle activations take the lip source's place (None: live off)."""
        self.live = None if acts is None else dict(acts)
        self.mark_dirty()

    def evaluate_timeline(self, t: float) -> dict:
        """The core timeline's evaluation at ``t`` (AU values and muscle activations, no pose)."""
        au, muscle = self.scene.activations_at(t)
        return {"au": au, "muscle": muscle}

    def current_activations(self) -> tuple[dict[str, float], dict[str, float]]:
        """(AU values, muscle activations) at the playhead, with the slider pose and live mode
        applied: the core engine's head at time t (:meth:`Scene.activations_at`)."""
        if self.scene is None:
            return {}, {}
        return self.scene.activations_at(self.time, overrides=self.overrides, live=self.live)

    def compute_vertices(self) -> np.ndarray:
        """Deformed skin (n, 3) for the current activations."""
        self.au_values, self.activations = self.current_activations()
        return self.muscles.muscle_set.deform(self.activations)

    def vertices_at(self, t: float) -> np.ndarray:
        """Skin at time ``t`` from the timeline alone (no pose): :meth:`Scene.vertices_at`."""
        return self.scene.vertices_at(t)

    # ------------------------------------------------------------------ deformation
    def mark_dirty(self) -> None:
        """Schedule one deformation + view update (coalesced, 0 ms timer)."""
        self._dirty = True
        self._deform_timer.start()

    def flush(self) -> None:
        """Run a pending deformation now (tests, latency measurements)."""
        self._deform_timer.stop()
        self._flush()

    def _flush(self) -> None:
        if not self._dirty or self.rest is None:
            return
        self._dirty = False
        try:
            t0 = time.perf_counter()
            self.vertices = np.asarray(self.compute_vertices(), dtype=float)
            self.last_deform_s = time.perf_counter() - t0
            self.deformed.emit()
        except Exception as exc:  # noqa: BLE001 - never raise in a timer slot
            log.exception("deformation failed")
            self.error.emit(f"deformation failed: {exc}")

    def shutdown(self) -> None:
        self.lip.shutdown()
        self.pause()
        self._play_timer.stop()
        self._deform_timer.stop()
        self._autosave_timer.stop()
