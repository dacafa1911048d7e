"""One "head at time t" (issue 12): the editor poses the head exactly as the CLI and the
exporters do, for the same project, at several times; and the slider pose and live values go
through the same core evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from nurbsface.core.lips.track import LipFrame, LipTrack
from nurbsface.core.project import Project
from nurbsface.core.scene import Scene
from nurbsface.core.timeline import AUEvent, Keyframe, LipSource, Timeline, Track

FPS = 25.0


def _lip_track() -> LipTrack:
    """2 s at 25 fps: the mouth closed, then opening and widening over 0.8..1.4 s."""
    frames = []
    for i in range(50):
        o = float(np.clip(np.sin((i - 20) / 15 * np.pi), 0, 1)) if 20 <= i < 35 else 0.0
        frames.append(
            LipFrame(
                i,
                i / FPS,
                True,
                w=60.0 + 8 * o,
                h1=12.0,
                h2=14 + 6 * o,
                x_off=0.0,
                delta=0.0,
                skew=0.0,
                angle_deg=0.0,
                center=(320.0, 300.0),
                gap=18 * o,
                confidence=0.9,
            )
        )
    return LipTrack("synthetic.mp4", FPS, (640, 480), frames)


@pytest.fixture
def project_path(tmp_path):
    tl = Timeline(
        fps=FPS,
        duration=2.0,
        tracks=[
            Track("au", "12", [Keyframe(0.0, 0.0, "linear"), Keyframe(1.0, 0.9, "smooth")]),
            Track("muscle", "corrugator_supercilii_l", [Keyframe(0.4, 0.7, "linear")]),
        ],
        events=[AUEvent("1", 0.2, 0.6, 1.0, 1.6, 0.8), AUEvent("26", 1.2, 1.4, 1.5, 1.9, 0.6)],
        lip_source=LipSource(data=_lip_track(), offset=0.08),
    )
    path = tmp_path / "same.json"
    Project(timeline=tl).save(path)
    return path


@pytest.fixture
def ctl(qapp):
    from nurbsface.app.editor import EditorController

    c = EditorController()
    yield c
    c.shutdown()


def test_editor_head_equals_cli_head(ctl, project_path):
    cli = Scene.from_project(Project.load(project_path))
    assert ctl.open_project(project_path)
    assert ctl.lip.result is not None
    moved = 0
    for t in (0.0, 0.36, 0.8, 1.0, 1.12, 1.44, 1.8):
        ctl.set_time(t)
        ctl.flush()
        want = cli.vertices_at(t)
        np.testing.assert_allclose(ctl.vertices, want, atol=1e-9, err_msg=f"t = {t}")
        assert ctl.activations == pytest.approx(cli.activations_at(t)[1], abs=1e-12)
        moved += np.abs(want - cli.mesh.vertices).max() > 1.0
    assert moved >= 5  # the times tested pose the face (AUs, the muscle key, the lip track)


def test_pose_and_live_values_go_through_the_same_engine(ctl, project_path):
    cli = Scene.from_project(Project.load(project_path))
    assert ctl.open_project(project_path)
    ctl.set_time(1.0)
    ctl.set_slider("au", "12", 0.3)  # a key sits at 1 s: this edits the key...
    ctl.set_time(0.6)
    ctl.set_slider("au", "4", 0.8)  # ... here no key: the slider pose
    ctl.set_slider("muscle", "corrugator_supercilii_l", 0.2)
    ctl.flush()
    pose = dict(ctl.overrides)
    assert pose == {("au", "4"): 0.8, ("muscle", "corrugator_supercilii_l"): 0.2}
    cli = Scene.from_project(
        Project.load(project_path)
    )  # the file on disk: the key edit is not in it
    cli.project = ctl.project  # the edited document
    np.testing.assert_allclose(ctl.vertices, cli.vertices_at(0.6, overrides=pose), atol=1e-9)
    live = {"jaw": 0.5, "zygomaticus_major_l": 0.4}
    ctl.set_live_activations(live)
    ctl.flush()
    np.testing.assert_allclose(
        ctl.vertices, cli.vertices_at(0.6, overrides=pose, live=live), atol=1e-9
    )
    assert ctl.activations["jaw"] >= 0.5  # live values take the lip source's place
