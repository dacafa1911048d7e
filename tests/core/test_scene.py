"""A project posed at any time: AU keyframes through FACS, the animate command."""

import numpy as np
import pytest

from nurbsface.core.commands import AddEvent, AddKeyframe
from nurbsface.core.project import Project
from nurbsface.core.scene import Scene
from nurbsface.core.timeline import AUEvent, Keyframe, Timeline


@pytest.fixture(scope="module")
def scene_and_path(tmp_path_factory):
    tl = Timeline(fps=10, duration=2.0)
    AddKeyframe(tl, "au", "12", Keyframe(0.0, 0.0, "linear")).do()
    AddKeyframe(tl, "au", "12", Keyframe(1.0, 1.0, "linear")).do()
    AddEvent(tl, AUEvent("26", 1.0, 1.5, 1.6, 2.0, 1.0)).do()
    p = Project(timeline=tl)
    path = tmp_path_factory.mktemp("proj") / "demo.json"
    p.save(path)
    return Scene.from_project(Project.load(path)), path


def test_timeline_drives_the_head(scene_and_path):
    scene, _ = scene_and_path
    mesh = scene.mesh
    lm = mesh.landmarks
    v0 = scene.vertices_at(0.0)
    np.testing.assert_array_equal(v0, mesh.vertices)  # nothing active at t = 0
    v1 = scene.vertices_at(1.0)  # AU 12 at full: the mouth corners rise
    for c in ("mouth_corner_l", "mouth_corner_r"):
        assert v1[lm[c], 1] > mesh.vertices[lm[c], 1] + 1.0
    v15 = scene.vertices_at(1.55)  # jaw drop at its apex: the lips part
    gap0 = mesh.vertices[lm["upper_lip_bottom"], 1] - mesh.vertices[lm["lower_lip_top"], 1]
    gap = v15[lm["upper_lip_bottom"], 1] - v15[lm["lower_lip_top"], 1]
    assert gap > gap0 + 5.0
    # the same as evaluating the core timeline and deforming by hand
    acts = scene.project.timeline.evaluate(0.5, scene.au_to_muscles)["muscle"]
    np.testing.assert_allclose(scene.vertices_at(0.5), scene.muscles.deform(acts))


def test_animate_command(scene_and_path, tmp_path):
    import cv2

    from nurbsface.app.cli import main

    _, path = scene_and_path
    out = tmp_path / "a.mp4"
    assert main(["animate", str(path), "--out", str(out), "--size", "160x160", "--quiet"]) == 0
    cap = cv2.VideoCapture(str(out))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 20
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(10.0)
    assert main(["animate", str(path), "--out", str(out), "--quiet"]) == 1  # no --force


def test_bad_project_is_one_clear_error(tmp_path, capsys):
    from nurbsface.app.cli import main

    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "nurbsface-project", "version": 1, "mesh": 5}')
    before = bad.read_bytes()
    assert main(["animate", str(bad), "--out", str(tmp_path / "x.mp4")]) == 1
    err = capsys.readouterr().err
    assert "bad.json" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert bad.read_bytes() == before and not (tmp_path / "x.mp4").exists()


def test_new_project_from_video_baked_and_reloaded(tmp_path):
    from nurbsface.app.cli import main
    from tests.conftest import shared_file

    video = shared_file("video/single_face.mp4")
    proj = tmp_path / "lip.json"
    assert main(["new", str(proj), "--video", str(video), "--bake", "--quiet"]) == 0
    p = Project.load(proj)
    assert p.gains.rows, "a new project has the built-in head's default gains"
    assert p.timeline.duration == pytest.approx(72 / 30)
    tracks = [t for t in p.timeline.tracks if t.target_kind == "muscle"]
    assert {t.target for t in tracks} >= {"jaw"}
    assert not p.timeline.lip_source.enabled  # baked: the keys drive, the source is off
    scene = Scene.from_project(p)
    lm = scene.mesh.landmarks
    gaps = [
        scene.vertices_at(t)[lm["upper_lip_bottom"], 1]
        - scene.vertices_at(t)[lm["lower_lip_top"], 1]
        for t in (0.1, 1.5)
    ]
    assert gaps[1] > gaps[0] + 3.0  # the speaker's mouth is open at 1.5 s, closed at 0.1 s
    # the project file round-trips byte for byte
    before = proj.read_bytes()
    p.save(proj)
    assert proj.read_bytes() == before


def test_new_project_on_another_head_gets_its_own_gains(tmp_path, makehuman_obj):
    from nurbsface.app.cli import main
    from tests.conftest import TEST_DATA

    proj = tmp_path / "mh.json"
    assert (
        main(
            [
                "new",
                str(proj),
                "--mesh",
                str(makehuman_obj),
                "--landmarks",
                str(TEST_DATA / "makehuman_head.landmarks.json"),
            ]
        )
        == 0
    )
    p = Project.load(proj)
    assert p.mesh_path() == makehuman_obj.resolve()
    assert "jaw" in p.gains.rows and p.gains.rows != Project().gains.rows
