"""Exports: glTF (validated by the Khronos glTF-Validator, read back with pygltflib/trimesh),
CSV, OBJ and PNG sequences, MP4; atomicity and refusal to overwrite; the export command."""

from __future__ import annotations

import csv
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from nurbsface.core import export as E
from nurbsface.core import lipsync as L
from nurbsface.core.errors import Cancelled, OutputExistsError
from nurbsface.core.facs import EXPRESSION_NAMES
from nurbsface.core.lips.track import LipFrame, LipTrack
from nurbsface.core.project import Project, RenderSettings
from nurbsface.core.scene import Scene
from nurbsface.core.timeline import AUEvent, Keyframe, LipSource, Timeline, Track

ROOT = Path(__file__).resolve().parents[2]
TOOLS = ROOT / "tools"
FPS = 25.0
N_FRAMES = 16


# --------------------------------------------------------------------------- the validator
@pytest.fixture(scope="module")
def validate():
    """``validate(path) -> report`` with the Khronos glTF-Validator (npm ``gltf-validator``,
    installed into tools/node_modules when missing)."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None:
        pytest.skip("Node.js is not installed: cannot run the Khronos glTF-Validator")
    if not all((TOOLS / "node_modules" / m).is_dir() for m in ("gltf-validator", "three")):
        assert npm is not None, "node is present but npm is not: cannot install gltf-validator"
        r = subprocess.run(
            [npm, "ci", "--prefix", str(TOOLS), "--no-audit", "--no-fund"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, f"npm ci failed:\n{r.stdout}\n{r.stderr}"

    def run(path: Path) -> dict:
        r = subprocess.run(
            [node, str(TOOLS / "validate_gltf.mjs"), str(path)],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=TOOLS,
        )
        assert r.returncode == 0, r.stderr
        rep = json.loads(r.stdout)
        msgs = [
            f"{m['code']} {m.get('pointer')}: {m['message']}"
            for m in rep["issues"]["messages"]
            if m["severity"] == 0
        ]
        assert rep["issues"]["numErrors"] == 0, "glTF-Validator errors:\n" + "\n".join(msgs[:20])
        return rep

    return run


@pytest.fixture(scope="module")
def three_read(validate):
    """``three_read(path) -> {meshes, animations}`` as three.js's GLTFLoader (what web viewers
    use) sees the file (tools/three_read.mjs; installed with the validator)."""
    node = shutil.which("node")

    def run(path: Path) -> dict:
        r = subprocess.run(
            [node, str(TOOLS / "three_read.mjs"), str(path)],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=TOOLS,
        )
        assert r.returncode == 0, f"three.js could not load {path}: {r.stderr}"
        return json.loads(r.stdout)

    return run


def test_three_js_reads_names_targets_and_animation(builtin_scene, lip_scene, three_read, tmp_path):
    out = tmp_path / "expr.glb"
    E.export_glb(builtin_scene, out, expressions=True)
    d = three_read(out)
    # the head mesh has one primitive per moving face group (skin, and the jaw's teeth, gums,
    # tongue): three.js names the primitives' meshes head_1, head_2, ... (just "head" when one)
    heads = [m for m in d["meshes"] if re.fullmatch(r"head(_\d+)?", m["name"])]
    assert heads and all(h["morphTargets"] == list(EXPRESSION_NAMES) for h in heads)
    assert heads[0]["vertices"] == len(_skin_vid(builtin_scene.mesh))
    assert {m["name"] for m in d["meshes"]} >= {"eye_l", "eye_r"}
    anim = d["animations"][0]
    assert anim["duration"] == pytest.approx(len(EXPRESSION_NAMES) * E.EXPRESSION_PERIOD, abs=1e-4)
    assert anim["tracks"] == [f"{h['name']}.morphTargetInfluences" for h in heads]
    out = tmp_path / "lip.glb"
    res = E.export_glb(lip_scene, out)
    d = three_read(out)
    head = next(m for m in d["meshes"] if re.fullmatch(r"head(_1)?", m["name"]))
    assert (
        head["morphTargets"] == res["targets"] and "AU12 Lip corner puller" in head["morphTargets"]
    )
    assert d["animations"][0]["duration"] == pytest.approx((N_FRAMES - 1) / FPS, abs=1e-4)


def _tiny_glb(path: Path, wrong_max: bool) -> None:
    import pygltflib as g

    b = E._Glb("tiny")
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    acc = b.accessor(pos, "VEC3", 5126, target=34962, minmax=True)
    if wrong_max:
        b.gltf.accessors[acc].max = [2.0, 1.0, 0.0]
    ind = b.accessor(np.array([0, 1, 2], np.uint16), "SCALAR", 5123, target=34963)
    b.gltf.meshes.append(
        g.Mesh(primitives=[g.Primitive(attributes=g.Attributes(POSITION=acc), indices=ind)])
    )
    b.gltf.scenes[0].nodes = [b.node(mesh=0)]
    path.write_bytes(b.to_bytes())


def test_the_validator_catches_a_broken_file(validate, tmp_path):
    """The fixture really fails on errors: a wrong accessor max is ACCESSOR_MAX_MISMATCH."""
    _tiny_glb(tmp_path / "ok.glb", wrong_max=False)
    assert validate(tmp_path / "ok.glb")["issues"]["numErrors"] == 0
    _tiny_glb(tmp_path / "bad.glb", wrong_max=True)
    with pytest.raises(AssertionError, match="ACCESSOR_MAX_MISMATCH"):
        validate(tmp_path / "bad.glb")


def test_parts_split_groups_on_their_own_vertices():
    from nurbsface.core.mesh import FaceMesh

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 2, 0]], float)
    f = np.array([[0, 1, 2], [1, 3, 2], [2, 3, 4]])
    parts = E._parts(FaceMesh(v, f))
    assert [p.name for p in parts] == ["head"] and len(parts[0].vid) == 5
    parts = E._parts(FaceMesh(v, f, groups={"skin": [0, 1]}))
    assert [p.name for p in parts] == ["skin", "other"]
    skin, other = parts
    assert skin.vid.tolist() == [0, 1, 2, 3] and other.vid.tolist() == [2, 3, 4]
    np.testing.assert_array_equal(other.vid[other.faces], f[[2]])
    np.testing.assert_array_equal(skin.vid[skin.faces], f[[0, 1]])


# --------------------------------------------------------------------------- an independent reader
def _accessor(gltf, blob: bytes, i: int) -> np.ndarray:
    """Decode accessor ``i`` (dense or sparse) with numpy from pygltflib's parsed JSON."""
    a = gltf.accessors[i]
    dt = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}[a.componentType]
    ncomp = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[a.type]

    def view(bv_i, off, count, dtype, n):
        bv = gltf.bufferViews[bv_i]
        start = (bv.byteOffset or 0) + (off or 0)
        return np.frombuffer(blob, dtype, count * n, start).reshape(count, n)

    out = (
        view(a.bufferView, a.byteOffset, a.count, dt, ncomp).astype(float)
        if a.bufferView is not None
        else np.zeros((a.count, ncomp))
    )
    if a.sparse is not None:
        s = a.sparse
        idt = {5125: np.uint32, 5123: np.uint16, 5121: np.uint8}[s.indices.componentType]
        idx = view(s.indices.bufferView, s.indices.byteOffset, s.count, idt, 1).ravel()
        assert np.all(np.diff(idx.astype(np.int64)) > 0)
        out[idx] = view(s.values.bufferView, s.values.byteOffset, s.count, dt, ncomp)
    return out


def _read(path: Path):
    import pygltflib

    g = pygltflib.GLTF2().load(str(path))
    return g, g.binary_blob()


def _head(g):
    return next(m for m in g.meshes if m.name == "head")


def _skin_targets(g, blob):
    """(neutral (k, 3), targets (K, k, 3)) of the head mesh's skin primitive, model units."""
    prim = next(p for p in _head(g).primitives if p.targets)
    pos = _accessor(g, blob, prim.attributes.POSITION)
    tg = np.stack(
        [
            _accessor(g, blob, t["POSITION"] if isinstance(t, dict) else t.POSITION)
            for t in prim.targets
        ]
    )
    return pos, tg


def _skin_vid(mesh) -> np.ndarray:
    return np.unique(mesh.faces[mesh.groups["skin"]].ravel())


def _keys(g, blob):
    s = g.animations[0].samplers[0]
    t = _accessor(g, blob, s.input).ravel()
    w = _accessor(g, blob, s.output).reshape(len(t), -1)
    return t, w


# --------------------------------------------------------------------------- scenes
@pytest.fixture(scope="module")
def builtin_scene():
    return Scene.from_project(Project())


def _lip_track(n: int = N_FRAMES) -> LipTrack:
    frames = []
    for i in range(n):
        s = np.sin(2 * np.pi * i / n)
        frames.append(
            LipFrame(
                i,
                i / FPS,
                i != 5,
                w=60 * (1 + 0.12 * s),
                h1=12 + 3 * s,
                h2=14 + 5 * max(s, 0),
                x_off=0.5 * s,
                delta=0.1 * s,
                skew=0.0,
                angle_deg=0.0,
                center=(320.0, 300.0),
                gap=max(0.0, 9 * s),
                confidence=0.9,
            )
            if i != 5
            else LipFrame(i, i / FPS, False)
        )
    return LipTrack(video="synthetic.mp4", fps=FPS, frame_size=(640, 480), frames=frames)


@pytest.fixture(scope="module")
def lip_scene():
    """A lip-sync project: a synthetic lip track (one frame without lips) driving the mouth
    through the shipped gains, plus an AU 12 event and an AU 1 keyframe track."""
    tl = Timeline(
        fps=FPS,
        duration=N_FRAMES / FPS,
        events=[AUEvent("12", 0.08, 0.2, 0.36, 0.5, 0.8)],
        tracks=[
            Track("au", "1", [Keyframe(0.0, 0.0), Keyframe(0.3, 1.0, "linear"), Keyframe(0.6, 0.2)])
        ],
        lip_source=LipSource(data=_lip_track().to_dict()),
    )
    p = Project(timeline=tl, gains=L.default_gains(), render=RenderSettings(size=(96, 96), fps=FPS))
    scene = Scene.from_project(p)
    assert scene.lip_result is not None and any(
        a.max() > 0.05 for a in scene.lip_result.activations.values()
    )
    return scene


# --------------------------------------------------------------------------- glTF
def test_expressions_glb_validates_and_reads_back(builtin_scene, validate, tmp_path):
    import trimesh

    sc = builtin_scene
    out = tmp_path / "expr.glb"
    res = E.export_glb(sc, out, expressions=True)
    rep = validate(out)
    assert rep["info"]["hasMorphTargets"] and rep["info"]["animationCount"] == 1
    assert rep["info"]["totalTriangleCount"] == sc.mesh.n_faces

    g, blob = _read(out)
    assert _head(g).extras["targetNames"] == list(EXPRESSION_NAMES) == res["targets"]
    assert {n.name for n in g.nodes} >= {"head", "eye_l", "eye_r"}
    # the eyes do not move: static meshes without targets
    assert all(not p.targets for m in g.meshes if m.name != "head" for p in m.primitives)
    pos, tg = _skin_targets(g, blob)
    vid = _skin_vid(sc.mesh)
    assert pos.shape == (len(vid), 3)
    np.testing.assert_allclose(pos, sc.mesh.vertices[vid], atol=1e-4)
    known = set(sc.muscles.names)
    for k in (0, 6):  # happiness, bite lip: neutral + 1 * target == the exact expression
        exact = sc.muscles.deform(sc.facs.expression(EXPRESSION_NAMES[k], known))[vid]
        np.testing.assert_allclose(pos + tg[k], exact, atol=1e-3)
    t, w = _keys(g, blob)
    assert t[-1] == pytest.approx(len(EXPRESSION_NAMES) * E.EXPRESSION_PERIOD, abs=1e-5)
    assert w.shape == (len(t), 8) and np.all(w.max(axis=0) == 1.0)
    assert g.animations[0].channels[0].target.path == "weights"

    tm = trimesh.load(str(out), process=False)
    assert sum(len(x.vertices) for x in tm.geometry.values()) == res["vertices"]
    assert sum(len(x.faces) for x in tm.geometry.values()) == sc.mesh.n_faces
    # the root node scales model mm to metres: the head is about 0.2 m tall
    assert 0.1 < tm.extents[1] < 0.5


def test_lipsync_glb_au_rig_and_baked(lip_scene, validate, tmp_path):
    sc = lip_scene
    times = sc.frame_times()
    res = E.export_glb(sc, tmp_path / "rig.glb")
    validate(tmp_path / "rig.glb")
    g, blob = _read(tmp_path / "rig.glb")
    names = _head(g).extras["targetNames"]
    assert names[:3] == ["AU1 Inner brow raiser", "AU2 Outer brow raiser", "AU4 Brow lowerer"]
    assert "AU12 Lip corner puller" in names and "orbicularis_oris" in names  # lip-driven muscle
    t, w = _keys(g, blob)
    assert len(t) == N_FRAMES and t[-1] == pytest.approx((N_FRAMES - 1) / FPS, abs=1e-6)
    i12 = names.index("AU12 Lip corner puller")
    np.testing.assert_allclose(w[:, i12], sc.au_values_many(times)["12"], atol=1e-6)
    # the rig's error is what rig_error reports for the written weights and targets
    pos, tg = _skin_targets(g, blob)
    vid = _skin_vid(sc.mesh)
    k = res["rig_error"]["worst_frame"]
    approx = pos + np.tensordot(w[k], tg, axes=1)
    exact = sc.vertices_at(times[k])[vid]
    assert np.linalg.norm(approx - exact, axis=1).max() == pytest.approx(
        res["rig_error"]["max_mm"], rel=1e-3
    )

    res_b = E.export_glb(sc, tmp_path / "baked.glb", baked=True)
    validate(tmp_path / "baked.glb")
    gb, bb = _read(tmp_path / "baked.glb")
    pos, tg = _skin_targets(gb, bb)
    t, w = _keys(gb, bb)
    assert len(t) == N_FRAMES and res_b["baked_error"]["max_mm"] == 0.0
    for k in (3, 5, 11):  # playback at a frame is the exact deformation (frame 5: no lips)
        approx = pos + np.tensordot(w[k], tg, axes=1)
        np.testing.assert_allclose(approx, sc.vertices_at(times[k])[vid], atol=2e-3)

    # with a cap the greedy sampling keeps the error small and reports it honestly
    res_c = E.export_glb(sc, tmp_path / "cap.glb", baked=True, max_targets=8)
    validate(tmp_path / "cap.glb")
    gc, bc = _read(tmp_path / "cap.glb")
    assert len(_head(gc).extras["targetNames"]) <= 8
    pos, tg = _skin_targets(gc, bc)
    t, w = _keys(gc, bc)
    errs = [
        np.linalg.norm(
            pos + np.tensordot(w[k], tg, axes=1) - sc.vertices_at(times[k])[vid], axis=1
        ).max()
        for k in range(N_FRAMES)
    ]
    np.testing.assert_allclose(errs, res_c["baked_error"]["per_frame_max_mm"], atol=2e-3)
    assert max(errs) > 0.01  # not every frame is a sample ...
    assert (
        res_c["baked_error"]["max_mm"] < 0.25 * res["rig_error"]["max_mm"]
    )  # ... still far better


def test_rig_error_zero_where_the_rig_is_exact(builtin_scene):
    """A single AU at intensity 1 is exactly its target; at 0.5 the muscles are not linear."""
    sc = builtin_scene
    sc.project.timeline.add_track(
        Track("au", "12", [Keyframe(0.0, 1.0, "constant"), Keyframe(0.08, 0.5, "constant")])
    )
    try:
        e = E.rig_error(sc, [0.0, 0.04, 0.08])
        e_half = E.rig_error(sc, [0.0, 0.04, 0.08], levels=(0.5,))  # an in-between at 0.5
    finally:
        sc.project.timeline.remove_track("au", "12")
    pf = [f["max_mm"] for f in e["per_frame"]]
    assert pf[0] < 1e-9 and pf[1] < 1e-9
    assert pf[2] > 1e-3 and e["max_mm"] == pf[2] and e["worst_frame"] == 2
    assert 0 < e["rms_mm"] < e["rms_moving_mm"] < e["max_mm"]
    assert e_half["targets"] == 2 * e["targets"] and e_half["max_mm"] < 1e-9


def test_hat_weights_interpolate_between_levels():
    w = E._hat_weights(np.array([0.0, 0.125, 0.25, 0.5, 1.0, -0.1]), [0.25, 1.0])
    np.testing.assert_allclose(w, [[0, 0], [0.5, 0], [1, 0], [2 / 3, 1 / 3], [0, 1], [-0.4, 0]])


def test_empty_timeline_exports_targets_without_animation(builtin_scene, validate, tmp_path):
    res = E.export_glb(builtin_scene, tmp_path / "rig.glb")
    validate(tmp_path / "rig.glb")
    g, _ = _read(tmp_path / "rig.glb")
    assert not g.animations and res["keys"] == 0 and "rig_error" not in res
    assert len(_head(g).extras["targetNames"]) == len(builtin_scene.facs.aus)
    with pytest.raises(E.NurbsfaceError, match="nothing to bake"):
        E.export_glb(builtin_scene, tmp_path / "b.glb", baked=True)
    assert not (tmp_path / "b.glb").exists()


# --------------------------------------------------------------------------- CSV, OBJ, PNG, MP4
def test_csv_columns_rows_and_lip_parameters(lip_scene, tmp_path):
    sc = lip_scene
    res = E.export_csv(sc, tmp_path / "curves.csv")
    rows = list(csv.DictReader(open(tmp_path / "curves.csv", encoding="utf-8")))
    assert len(rows) == N_FRAMES == res["rows"]
    cols = list(rows[0])
    assert cols[:2] == ["frame", "time"]
    assert {f"AU{a}" for a in sc.facs.aus} <= set(cols) and set(sc.muscles.names) <= set(cols)
    lips = [c for c in cols if c.startswith("lip_") and c[4:] in E.lip_csv_columns(_lip_track())]
    assert lips[:6] == ["lip_w", "lip_h1", "lip_h2", "lip_x_off", "lip_delta", "lip_gap"]
    assert cols[-len(lips) :] == lips  # the shape measures it has (lift, thickness) after them
    times = sc.frame_times()
    au12 = sc.au_values_many(times)["12"]
    np.testing.assert_allclose([float(r["AU12"]) for r in rows], au12, atol=1e-5)
    acts = sc.activations_many(times)
    np.testing.assert_allclose(
        [float(r["orbicularis_oris"]) for r in rows],
        [a.get("orbicularis_oris", 0.0) for a in acts],
        atol=1e-5,
    )
    track = _lip_track()
    assert rows[5]["lip_w"] == ""  # no lips in frame 5
    assert float(rows[3]["lip_w"]) == pytest.approx(track.frames[3].w, rel=1e-5)
    assert float(rows[3]["lip_gap"]) == pytest.approx(track.frames[3].gap, rel=1e-5)


def test_obj_sequence_matches_the_scene(lip_scene, tmp_path):
    from nurbsface.core.mesh import load_mesh

    sc = lip_scene
    res = E.export_obj_sequence(sc, tmp_path / "objs", fps=FPS / 4)
    files = sorted((tmp_path / "objs").glob("*.obj"))
    assert len(files) == N_FRAMES // 4 == res["frames"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    times = sc.frame_times(FPS / 4)
    for k in (0, 2):
        m = load_mesh(files[k])
        np.testing.assert_allclose(m.vertices, sc.vertices_at(times[k]), atol=1e-4)
        assert set(m.groups) == set(sc.mesh.groups)
        assert len(m.groups["eye_l"]) == len(sc.mesh.groups["eye_l"])
    assert m.n_faces == sc.mesh.n_faces


def test_png_sequence_and_mp4(lip_scene, tmp_path):
    import av
    import cv2

    sc = lip_scene
    res = E.export_png_sequence(sc, tmp_path / "png", fps=FPS / 4, size=(64, 64), view="mouth")
    files = sorted((tmp_path / "png").glob("frame_*.png"))
    assert len(files) == res["frames"] == 4
    imgs = [cv2.imread(str(f)) for f in files]
    assert all(i.shape == (64, 64, 3) and i.std() > 5 for i in imgs)
    assert np.abs(imgs[1].astype(int) - imgs[0].astype(int)).max() > 10  # the mouth moves
    E.export_mp4(sc, tmp_path / "a.mp4", fps=FPS / 4, size=(64, 64))
    with av.open(str(tmp_path / "a.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == 4


# --------------------------------------------------------------------------- atomicity, refusal
def _stop_after(n: int):
    calls = []

    def progress(done, total, label):
        calls.append(done)
        if len(calls) > n:
            raise Cancelled("stop")

    return progress


@pytest.mark.parametrize("kind", ["glb", "csv", "obj", "png"])
def test_failure_mid_export_leaves_nothing(lip_scene, tmp_path, kind):
    fn = {
        "glb": lambda p, **k: E.export_glb(lip_scene, p, baked=True, **k),
        "csv": lambda p, **k: E.export_csv(lip_scene, p, **k),
        "obj": lambda p, **k: E.export_obj_sequence(lip_scene, p, **k),
        "png": lambda p, **k: E.export_png_sequence(lip_scene, p, size=(32, 32), fps=FPS / 4, **k),
    }[kind]
    out = tmp_path / f"out.{kind}"
    with pytest.raises(Cancelled):
        fn(out, progress=_stop_after(2))
    assert list(tmp_path.iterdir()) == []
    # refusal to overwrite: an existing target is left untouched
    out.write_text("keep")
    with pytest.raises(OutputExistsError):
        fn(out)
    assert out.read_text() == "keep" and len(list(tmp_path.iterdir())) == 1


def test_atomic_folder_only_adds_with_force(tmp_path):
    """An output folder receives the files written and nothing else changes (issue 13 item 1:
    --force once deleted the whole folder, the user's project and notes with it)."""
    target = tmp_path / "seq"
    target.mkdir()
    (target / "old.txt").write_text("old")
    (target / "new.txt").write_text("previous")
    with pytest.raises(OutputExistsError):
        with E.atomic_folder(target, force=False, pattern="new.*"):
            pass
    with E.atomic_folder(target, force=True, pattern="new.*") as tmp:
        (tmp / "new.txt").write_text("new")
        assert (target / "new.txt").read_text() == "previous"
    assert sorted(p.name for p in target.iterdir()) == ["new.txt", "old.txt"]
    assert (target / "old.txt").read_text() == "old" and (target / "new.txt").read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["seq"]


# --------------------------------------------------------------------------- the command
def test_export_command_several_outputs_and_refusal(tmp_path, capsys, validate):
    from nurbsface.app.cli import main

    glb, csv_path = tmp_path / "e.glb", tmp_path / "e.csv"
    rc = main(
        [
            "export",
            "builtin",
            "--glb",
            str(glb),
            "--expressions",
            "--csv",
            str(csv_path),
            "--fps",
            "5",
            "--quiet",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    assert "8 morph targets" in capsys.readouterr().out
    validate(glb)
    n_rows = len(csv_path.read_text().splitlines()) - 1
    assert n_rows == 25  # the empty builtin timeline: 5 s at 5 fps of the neutral face
    before = glb.read_bytes()
    rc = main(
        ["export", "builtin", "--csv", str(tmp_path / "new.csv"), "--glb", str(glb), "--quiet"]
    )
    err = capsys.readouterr().err
    assert rc == 1 and "already exists" in err and err.count("\n") == 1
    assert glb.read_bytes() == before and not (tmp_path / "new.csv").exists()
    assert main(["export", str(tmp_path / "missing.json"), "--csv", str(tmp_path / "x.csv")]) == 1
    assert "Traceback" not in capsys.readouterr().err
