"""Project files: exact round trip, movable folders, atomic saves, autosave, validation, fuzzing."""

from __future__ import annotations

import atexit
import copy
import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nurbsface.core import project as project_mod
from nurbsface.core.commands import SetValue, UndoStack
from nurbsface.core.errors import FileFormatError, NurbsfaceError
from nurbsface.core.lipsync import Gains
from nurbsface.core.muscles import MuscleSet
from nurbsface.core.project import (
    Project,
    RenderSettings,
    autosave_path,
    find_recovery,
    load_recovery,
    write_autosave,
)
from nurbsface.core.timeline import AUEvent, Keyframe, LipSource, Timeline, Track

#: the smallest valid embedded lip track (no frames)
TINY_TRACK = {
    "format": "nurbsface-liptrack",
    "version": 1,
    "video": "clip.mp4",
    "fps": 25.0,
    "frame_size": [64, 48],
    "frames": [],
}

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")


@functools.lru_cache(maxsize=1)
def _placed_muscles() -> str:
    from nurbsface.core.head import load_default_head
    from nurbsface.core.placement import place_muscles

    d = place_muscles(load_default_head()).to_dict()
    keep = {"zygomaticus_major_l", "orbicularis_oris", "jaw"}
    d["muscles"] = [m for m in d["muscles"] if m["name"] in keep]  # small but real
    return json.dumps(d)


def muscle_dict() -> dict:
    """A small valid muscle set, made through core/muscles.py's public API (placed on the
    built-in head, three controls kept)."""
    return json.loads(_placed_muscles())


def make_folder(folder: Path) -> Path:
    """A project folder with the files a project refers to; returns the project path."""
    (folder / "assets").mkdir(parents=True, exist_ok=True)
    (folder / "assets" / "head.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (folder / "assets" / "head.landmarks.json").write_text(
        json.dumps({"format": "nurbsface-landmarks", "version": 1, "landmarks": {"nose_tip": 0}})
    )
    (folder / "clip.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42")
    # a valid track with lips at the gains' neutral frame (3): load checks both
    (folder / "clip.liptrack.json").write_text(json.dumps(_track()))
    return folder / "scene.nfproj.json"


def _track() -> dict:
    frames = [
        {
            "frame": i,
            "time": i / 25,
            "found": True,
            "w": 30.0,
            "h1": 8.0,
            "h2": 9.0,
            "x_off": 0.0,
            "delta": 0.0,
            "skew": 0.0,
            "angle_deg": 0.0,
            "center": [32.0, 30.0],
            "gap": 1.0,
            "confidence": 0.9,
        }
        for i in range(5)
    ]
    return {
        "format": "nurbsface-liptrack",
        "version": 1,
        "video": "clip.mp4",
        "fps": 25.0,
        "frame_size": [64, 48],
        "frames": frames,
    }


def make_project(folder: Path, embedded: bool = False) -> Project:
    tl = Timeline(
        fps=30,
        duration=3.2,
        tracks=[
            Track("au", "12", [Keyframe(0, 0), Keyframe(0.5, 0.75), Keyframe(1.1, 0.1, "linear")]),
            Track("au", "26", [Keyframe(0.2, 0.3, "constant")]),
            Track("muscle", "jaw", [Keyframe(0, 0.1), Keyframe(1 / 3, 0.4), Keyframe(2.0, 0.0)]),
        ],
        events=[AUEvent("6", 0.1, 0.4, 1.0, 1.6, 0.55)],
        lip_source=(
            LipSource(data=_track())
            if embedded
            else LipSource(path=folder / "clip.liptrack.json", offset=0.04)
        ),
    )
    gains = Gains(
        {"zygomaticus_major_l": {"w+": 1.25}, "orbicularis_oris": {"w-": 0.8, "x_off-": 0.3}},
        neutral_frame=3,
        relaxed_fraction=0.25,
    )
    return Project(
        mesh=folder / "assets" / "head.obj",
        landmarks={"nose_tip": 0, "chin": 2}
        if embedded
        else folder / "assets" / "head.landmarks.json",
        muscles=muscle_dict(),
        timeline=tl,
        video=folder / "clip.mp4",
        gains=gains,
        render=RenderSettings((640, 480), "three-quarter", (10, 20, 30), 30.0),
    )


@pytest.fixture
def saved(tmp_path) -> Path:
    path = make_folder(tmp_path / "proj")
    make_project(path.parent).save(path)
    return path


def snapshot(folder: Path) -> dict:
    """Every file under ``folder`` with its bytes and mtime."""
    return {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in folder.rglob("*") if p.is_file()}


# --- round trip -----------------------------------------------------------------------------
@pytest.mark.parametrize("embedded", [False, True])
def test_save_load_save_is_byte_identical(tmp_path, embedded):
    path = make_folder(tmp_path)
    p = make_project(tmp_path, embedded)
    p.save(path)
    first = path.read_bytes()
    q = Project.load(path)
    assert q.to_dict() == p.to_dict()
    q.save(path)
    assert path.read_bytes() == first
    text = first.decode()
    assert text.endswith("}\n") and '"format": "nurbsface-project"' in text
    data = json.loads(text)
    assert data["mesh"] == "assets/head.obj" and data["video"] == "clip.mp4"
    if not embedded:
        assert data["timeline"]["lip_source"]["track"] == {"path": "clip.liptrack.json"}
    assert data["timeline"]["tracks"][2]["keys"][1]["time"] == 1 / 3  # floats exact (repr)


def test_loaded_model_matches(saved):
    p = Project.load(saved)
    folder = saved.parent
    assert p.mesh == folder / "assets" / "head.obj" and p.video == folder / "clip.mp4"
    assert p.landmarks == folder / "assets" / "head.landmarks.json"
    assert p.timeline.track("au", "12").evaluate(0.5) == 0.75
    assert p.timeline.lip_source.path == folder / "clip.liptrack.json"
    assert p.timeline.lip_source.offset == 0.04
    assert p.gains.rows["orbicularis_oris"]["w-"] == 0.8 and p.gains.neutral_frame == 3
    assert p.render.view == "three-quarter" and p.render.size == (640, 480)
    assert p.muscles.to_dict() == muscle_dict()
    assert p.path == saved


def test_canonicalises_hand_written_file(saved):
    data = json.loads(saved.read_text())
    data["timeline"]["fps"] = 30  # an int where the model holds a float
    saved.write_text(json.dumps(data))  # unsorted, no indent
    p = Project.load(saved)
    p.save(saved)
    once = saved.read_bytes()
    Project.load(saved).save(saved)
    assert saved.read_bytes() == once


def test_project_folder_can_be_moved(tmp_path, saved):
    before = saved.read_bytes()
    moved = tmp_path / "elsewhere" / "renamed"
    moved.parent.mkdir()
    shutil.move(str(saved.parent), str(moved))
    p = Project.load(moved / saved.name)
    assert p.mesh == moved / "assets" / "head.obj" and p.video == moved / "clip.mp4"
    p.save()
    assert (moved / saved.name).read_bytes() == before


def test_save_as_relativises_to_the_new_place(saved):
    p = Project.load(saved)
    sub = saved.parent / "versions" / "v2.json"
    p.save(sub)
    data = json.loads(sub.read_text())
    assert data["mesh"] == "../assets/head.obj" and data["video"] == "../clip.mp4"
    assert Project.load(sub).mesh == saved.parent / "assets" / "head.obj"
    assert p.path == sub


def test_builtin_mesh_and_empty_project(tmp_path):
    p = Project()
    assert p.mesh == "builtin" and p.mesh_path() is None
    path = tmp_path / "new.json"
    with pytest.raises(NurbsfaceError):
        p.save()  # no path yet
    p.save(path)
    q = Project.load(path)
    assert q.mesh == "builtin" and q.video is None and q.timeline.tracks == ()
    q.save(path)
    assert Project.load(path).to_dict() == p.to_dict()


# --- model events and undo ------------------------------------------------------------------
def test_field_events_and_timeline_relay(saved):
    p = Project.load(saved)
    got = []
    p.field_changed.connect(got.append)
    p.render = p.render.replace(view="front")
    p.timeline.track("au", "12").add_key(Keyframe(2.0, 0.5))
    assert got == ["render", "timeline"]
    new_tl = Timeline()
    p.timeline = new_tl
    old_tl_changes = len(got)
    Project.load(saved).timeline  # noqa: B018 - unrelated instance
    new_tl.add_track(Track("au", "1"))
    assert got[old_tl_changes:] == ["timeline"]


def test_project_field_edits_are_undoable(saved):
    p = Project.load(saved)
    stack = UndoStack()
    old = p.render
    stack.push(SetValue(p, "render", None, old.replace(size=(320, 240)), "Render size"))
    stack.push(SetValue(p, "gains", None, Gains({"jaw": {"h2+": 2.0}}), "Gains"))
    assert p.render.size == (320, 240) and p.gains.rows == {"jaw": {"h2+": 2.0}}
    stack.undo(), stack.undo()
    assert p.render == old and p.gains.rows["orbicularis_oris"]["w-"] == 0.8
    assert stack.is_modified() is False


# --- atomic saves ---------------------------------------------------------------------------
def _leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if ".tmp" in p.name]


def test_serializer_failing_midway_leaves_previous_file(saved, monkeypatch):
    before = snapshot(saved.parent)
    p = Project.load(saved)
    p.render = p.render.replace(fps=12.0)
    real = p.to_dict
    monkeypatch.setattr(
        p, "to_dict", lambda folder=None: {**real(folder), "zz_unserialisable": object()}
    )
    written = []
    orig = project_mod._iterencode

    def spy(obj):
        for chunk in orig(obj):
            written.append(chunk)
            yield chunk

    monkeypatch.setattr(project_mod, "_iterencode", spy)
    with pytest.raises(TypeError):
        p.save()
    assert len("".join(written)) > 1000  # most of the file had been streamed out
    assert snapshot(saved.parent) == before and not _leftovers(saved.parent)


def test_disk_full_midway_is_a_clean_error(saved, monkeypatch):
    before = snapshot(saved.parent)
    p = Project.load(saved)
    orig = project_mod._iterencode

    def full(obj):
        for i, chunk in enumerate(orig(obj)):
            if i == 200:
                raise OSError(28, "No space left on device")
            yield chunk

    monkeypatch.setattr(project_mod, "_iterencode", full)
    with pytest.raises(NurbsfaceError, match="cannot save: No space left on device"):
        p.save()
    assert snapshot(saved.parent) == before and not _leftovers(saved.parent)


def test_killed_mid_save_leaves_previous_file(saved):
    before = saved.read_bytes()
    script = textwrap.dedent(f"""
        import sys, time
        from nurbsface.core import project as pm
        p = pm.Project.load({str(saved)!r})
        from nurbsface.core.timeline import Keyframe, Track
        p.render = p.render.replace(fps=5.0)
        p.timeline.add_track(Track("muscle", "big", [Keyframe(i / 100, (i % 7) / 7) for i in range(2000)]))
        orig = pm._iterencode
        def slow(obj):
            for i, chunk in enumerate(orig(obj)):
                if i == 15000:
                    print("WRITING", flush=True)
                    time.sleep(30)
                yield chunk
        pm._iterencode = slow
        p.save()
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, cwd=ROOT)
    try:
        assert proc.stdout.readline().strip() == b"WRITING"
        tmp = _leftovers(saved.parent)
        assert len(tmp) == 1 and tmp[0].stat().st_size > 0  # the temp file was being written
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
    assert saved.read_bytes() == before
    assert Project.load(saved).render.fps == 30.0


# --- autosave -------------------------------------------------------------------------------
def test_autosave_recovery_cycle(saved):
    auto = autosave_path(saved)
    assert auto.parent == saved.parent and auto.name == ".scene.nfproj.autosave.json"
    assert find_recovery(saved) is None
    p = Project.load(saved)
    p.timeline.track("au", "12").add_key(Keyframe(3.0, 1.0))
    assert write_autosave(p) == auto
    t = saved.stat().st_mtime
    os.utime(auto, (t + 5, t + 5))
    assert find_recovery(saved) == auto
    r = load_recovery(saved)
    assert r.path == saved and r.timeline.track("au", "12").key_at(3.0) is not None
    assert Project.load(saved).timeline.track("au", "12").key_at(3.0) is None  # project untouched
    os.utime(auto, (t - 5, t - 5))
    assert find_recovery(saved) is None  # an older autosave is not offered
    os.utime(auto, (t + 5, t + 5))
    r.save()
    assert not auto.exists() and find_recovery(saved) is None
    assert Project.load(saved).timeline.track("au", "12").key_at(3.0) is not None


def test_autosave_of_a_project_never_saved(tmp_path):
    make_folder(tmp_path)
    target = tmp_path / "untitled.json"
    p = make_project(tmp_path)
    write_autosave(p, target)
    assert find_recovery(target) == autosave_path(target)  # the project file does not exist
    assert load_recovery(target).to_dict() == p.to_dict(folder=tmp_path)


# --- validation -----------------------------------------------------------------------------
def _set(path, value):
    def f(d):
        obj = d
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value

    return f


def _del(path):
    def f(d):
        obj = d
        for k in path[:-1]:
            obj = obj[k]
        del obj[path[-1]]

    return f


CORRUPTIONS = [
    ("missing field", _del(["render"]), "render", "missing"),
    (
        "missing nested",
        _del(["timeline", "tracks", 2, "keys", 0, "time"]),
        "timeline.tracks[2].keys[0].time",
        "missing",
    ),
    (
        "mistyped",
        _set(["timeline", "tracks", 2, "keys", 0, "time"], "0.5"),
        "timeline.tracks[2].keys[0].time",
        "must be a number",
    ),
    ("bool for number", _set(["timeline", "fps"], True), "timeline.fps", "must be a number"),
    ("unknown version", _set(["version"], 2), "version", "unsupported version 2"),
    (
        "wrong format",
        _set(["format"], "nurbsface-landmarks"),
        "format",
        "expected 'nurbsface-project'",
    ),
    (
        "missing mesh file",
        _set(["mesh"], "assets/gone.obj"),
        "mesh",
        "referenced file 'assets/gone.obj' not found",
    ),
    ("missing video", _set(["video"], "../clip.mp4"), "video", "not found"),
    (
        "missing lip track",
        _set(["timeline", "lip_source", "track", "path"], "x.json"),
        "timeline.lip_source.track.path",
        "not found",
    ),
    ("missing landmarks", _set(["landmarks", "path"], "lm.json"), "landmarks.path", "not found"),
    ("folder as file", _set(["mesh"], "assets"), "mesh", "not found"),
    ("out of range", _set(["render", "size", 0], 100000), "render.size[0]", "must be <= 8192"),
    ("bad view", _set(["render", "view"], "top"), "render.view", "must be one of"),
    (
        "bad interp",
        _set(["timeline", "tracks", 0, "keys", 0, "interp"], "cubic"),
        "timeline.tracks[0].keys[0].interp",
        "must be one of",
    ),
    (
        "event order",
        _set(["timeline", "events", 0, "end"], 0.0),
        "timeline.events[0]",
        "start <= apex_start",
    ),
    (
        "intensity",
        _set(["timeline", "events", 0, "intensity"], 1.5),
        "timeline.events[0].intensity",
        "must be <= 1",
    ),
    (
        "unknown field",
        _set(["timeline", "tracks", 0, "colour"], "red"),
        "timeline.tracks[0].colour",
        "unknown field",
    ),
    (
        "gain type",
        _set(["gains", "rows", "orbicularis_oris", "w-"], "big"),
        "gains.rows.orbicularis_oris.w-",
        "must be a number",
    ),
    ("muscles no format", _set(["muscles"], {"muscles": []}), "muscles.format", "missing"),
    (
        "muscle param",
        _set(["muscles", "muscles", 0, "type"], "bicep"),
        "muscles.muscles[0].type",
        "unknown type",
    ),
    (
        "duplicate track",
        lambda d: d["timeline"]["tracks"].append(copy.deepcopy(d["timeline"]["tracks"][0])),
        "timeline.tracks[3].target",
        "a second au track",
    ),
]


@pytest.mark.parametrize("name,mutate,field,problem", CORRUPTIONS, ids=[c[0] for c in CORRUPTIONS])
def test_bad_file_names_file_and_field_and_touches_nothing(saved, name, mutate, field, problem):
    data = json.loads(saved.read_text())
    mutate(data)
    saved.write_text(json.dumps(data))
    before = snapshot(saved.parent)
    with pytest.raises(FileFormatError) as ei:
        Project.load(saved)
    err = ei.value
    assert err.field == field and problem in err.problem, str(err)
    assert str(err).startswith(f"{saved}: {field}: ")
    assert snapshot(saved.parent) == before


@pytest.mark.parametrize(
    "text,problem",
    [
        (b'{"format": "nurbsface-project",', "not valid JSON"),
        (b"", "not valid JSON"),
        (b"[1, 2]", "must be an object"),
        (b'{"a": NaN}', "NaN is not allowed"),
        (b"\xff\xfe{}", "not UTF-8"),
        (b"[" * 100000 + b"]" * 100000, "not valid JSON"),
    ],
    ids=["truncated", "empty", "array", "nan", "not-utf8", "deep-nesting"],
)
def test_unreadable_files(tmp_path, text, problem):
    path = tmp_path / "p.json"
    path.write_bytes(text)
    before = snapshot(tmp_path)
    with pytest.raises(FileFormatError) as ei:
        Project.load(path)
    assert problem in str(ei.value) and str(ei.value).startswith(str(path))
    assert snapshot(tmp_path) == before


def test_missing_project_file_and_folder(tmp_path):
    with pytest.raises(FileFormatError, match="no such file"):
        Project.load(tmp_path / "nope.json")
    with pytest.raises(FileFormatError, match="folder"):
        Project.load(tmp_path)


def test_check_files_false_loads_with_missing_references(saved):
    (saved.parent / "clip.mp4").unlink()
    with pytest.raises(FileFormatError):
        Project.load(saved)
    p = Project.load(saved, check_files=False)
    assert p.video == saved.parent / "clip.mp4"


# --- fuzzing --------------------------------------------------------------------------------
_FUZZ_DIR = Path(tempfile.mkdtemp(prefix="nf-fuzz-"))
atexit.register(shutil.rmtree, _FUZZ_DIR, True)
_FUZZ_PATH = make_folder(_FUZZ_DIR)
make_project(_FUZZ_DIR).save(_FUZZ_PATH)
_VALID = json.loads(_FUZZ_PATH.read_text())
_FUZZ_EMB = _FUZZ_DIR / "emb.json"
make_project(_FUZZ_DIR, embedded=True).save(_FUZZ_EMB)
_VALID_EMB = json.loads(_FUZZ_EMB.read_text())


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


JUNK = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**30), 10**30)
    | st.floats(allow_nan=False)
    | st.text(max_size=8)
    | st.sampled_from(["builtin", "assets", "clip.mp4", "../", "\x00", "smooth", "au"]),
    lambda ch: st.lists(ch, max_size=3) | st.dictionaries(st.text(max_size=5), ch, max_size=3),
    max_leaves=6,
)
NUMBERS = st.sampled_from(
    [-1, -1e-9, 0, 0.5, 1, 1.0000001, 2, 255, 256, 16, 15, 8193, 1e308, -1e308, 10**400, 3.5, -0.0]
)


@st.composite
def corrupted(draw):
    data = copy.deepcopy(draw(st.sampled_from([_VALID, _VALID_EMB])))
    n_edits = draw(st.integers(1, 3))
    for _ in range(n_edits):
        paths = list(_paths(data))
        # pick a top-level section first so the big muscle set does not get most of the edits
        sections = sorted({p[0] for p in paths if p}, key=str)
        section = draw(st.sampled_from(sections + ["<root>"]))
        path = draw(st.sampled_from([p for p in paths if p and p[0] == section] or [()]))
        kind = draw(st.sampled_from(["delete", "retype", "junk", "number", "dup"]))
        parent = data
        for k in path[:-1]:
            parent = parent[k]
        if not path:
            if kind == "junk":
                data = draw(JUNK)
            continue
        key = path[-1]
        if kind == "delete":
            del parent[key]
        elif kind == "retype":
            parent[key] = draw(JUNK)
        elif kind == "number":
            parent[key] = draw(NUMBERS)
        elif kind == "dup" and isinstance(parent, list):
            parent.append(copy.deepcopy(parent[key]))
        elif kind == "junk":
            target = parent[key]
            if isinstance(target, dict):
                target[draw(st.text(max_size=6))] = draw(JUNK)
            elif isinstance(target, list):
                target.insert(draw(st.integers(0, len(target))), draw(JUNK))
            else:
                parent[key] = draw(JUNK)
    text = json.dumps(data, allow_nan=True)
    if (
        draw(st.integers(0, 9)) == 9
    ):  # sometimes truncate the file too (0 is what hypothesis favours)
        text = text[: draw(st.integers(0, len(text) - 1))]
    return text


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(corrupted())
def test_fuzzed_files_load_or_raise_fileformaterror(text):
    path = _FUZZ_DIR / "fuzz.json"
    path.write_text(text)
    try:
        p = Project.load(path)
    except FileFormatError as exc:
        msg = str(exc)
        assert msg.startswith(str(path)) and "\n" not in msg
        return
    # it loaded: it must be a valid project that round-trips exactly
    out = _FUZZ_DIR / "fuzz-out.json"
    p.save(out)
    once = out.read_bytes()
    Project.load(out).save(out)
    assert out.read_bytes() == once


def test_muscle_set_built_lazily_edits_saved_and_relayed(saved):
    p = Project.load(saved)
    got = []
    p.field_changed.connect(got.append)
    ms = p.muscle_set()
    assert isinstance(ms, MuscleSet) and p.muscle_set() is ms and got == []
    ms.set_param("zygomaticus_major_l", "K", 2.5)  # K in [0, 10]
    assert got == ["muscles"]
    p.save()
    q = Project.load(saved)
    assert q.muscle_set().get_param("zygomaticus_major_l", "K") == 2.5
    once = saved.read_bytes()
    q.save()
    assert saved.read_bytes() == once


def test_core_modules_import_without_qt():
    code = (
        "import sys; sys.modules['PySide6'] = None; sys.modules['pyvistaqt'] = None; "
        "import nurbsface.core.commands, nurbsface.core.timeline, nurbsface.core.project; "
        "assert 'vtk' not in sys.modules and 'pyvista' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, timeout=60)
