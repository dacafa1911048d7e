"""Load, then use: any project file that loads can be exported and animated (issue 13 item 5).

Hypothesis edits a valid project (a 642-vertex head with placed muscles, AU keys and events, a
muscle track, an embedded lip track, a neutral frame): AU names, times, values, the timeline's
rate and length, the lip frames and the gains' neutral frame, plus the generic junk / delete /
retype edits. Every file either fails to load with one FileFormatError line naming it, or loads
and then exports CSV, evaluates and deforms a few frames, and exports glTF, raising nothing but
a one-line NurbsfaceError. (The VTK render of the frames is the CLI matrix's job: the crashes
were in the evaluation, which this exercises on every example.)
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nurbsface.core.errors import FileFormatError, NurbsfaceError


def _tiny_head(folder: Path) -> tuple[Path, Path]:
    from tests.app.test_cli_matrix import tiny_head

    return tiny_head(folder)


def _frame(i, found=True, w=30.0):
    d = {
        "frame": i,
        "time": i / 10,
        "found": found,
        "w": w,
        "h1": 8.0,
        "h2": 9.0,
        "x_off": 0.5,
        "delta": 0.2,
        "skew": 0.0,
        "angle_deg": 1.0,
        "center": [50.0, 60.0],
        "gap": 2.0,
        "confidence": 0.9,
    }
    if not found:
        for k in ("w", "h1", "h2", "x_off", "delta", "skew", "angle_deg", "center", "gap"):
            d[k] = None
    return d


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    from nurbsface.core import lipsync as L
    from nurbsface.core.mesh import load_mesh
    from nurbsface.core.placement import place_muscles
    from nurbsface.core.project import Project
    from nurbsface.core.timeline import LipSource, Timeline

    folder = tmp_path_factory.mktemp("usefuzz")
    obj, lm = _tiny_head(folder)
    mesh = load_mesh(obj, lm)
    ms = place_muscles(mesh)
    gains = L.derive_default_gains(mesh, ms.deform, ms.names)
    track = {
        "format": "nurbsface-liptrack",
        "version": 1,
        "video": "v.mp4",
        "fps": 10.0,
        "frame_size": [100, 100],
        "frames": [_frame(0), _frame(1, w=34.0), _frame(2, found=False), _frame(3, w=28.0)],
    }
    p = Project(
        mesh=obj,
        landmarks=lm,
        muscles=ms.to_dict(),
        gains=gains,
        timeline=Timeline(fps=10.0, duration=0.4, lip_source=LipSource(data=track)),
    )
    path = folder / "base.json"
    p.save(path)
    data = json.loads(path.read_text())
    data["timeline"]["tracks"] = [
        {
            "kind": "au",
            "target": "12",
            "keys": [
                {"time": 0.0, "value": 0.0, "interp": "linear"},
                {"time": 0.3, "value": 1.0, "interp": "smooth"},
            ],
        },
        {
            "kind": "muscle",
            "target": ms.names[0],
            "keys": [{"time": 0.1, "value": 0.5, "interp": "constant"}],
        },
    ]
    data["timeline"]["events"] = [
        {"au": "26", "start": 0.0, "apex_start": 0.1, "apex_end": 0.2, "end": 0.3, "intensity": 0.7}
    ]
    data["gains"]["neutral_frame"] = 0
    path.write_text(json.dumps(data))
    Project.load(path)  # the base itself is valid
    return folder, data, list(ms.names)


AU_NAMES = st.sampled_from(["12", "26", "1", "4", "999", "", "AU12", "12 ", "zz", "0", "-1"])
TIMES = st.sampled_from([0.0, 0.05, 0.1, 0.39, 0.4, 1.0, -0.1, 1e6, 1e-12, 3600.0])
VALUES = st.sampled_from([0.0, 0.5, 1.0, -1.0, 2.0, 1e6, 1e-300])
FRAMES_NF = st.sampled_from([None, 0, 1, 2, 3, 4, 10**6, -1])
W = st.sampled_from([30.0, 0.0, -5.0, 1e-9, 1e9, None])
JUNK = (
    st.none()
    | st.booleans()
    | st.integers(-(10**12), 10**12)
    | st.floats(allow_nan=False)
    | st.text(max_size=6)
    | st.just([])
    | st.just({})
)


@st.composite
def edited(draw, data, muscles):
    d = copy.deepcopy(data)
    tl = d["timeline"]
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(
            st.sampled_from(
                [
                    "au_key",
                    "au_event",
                    "muscle",
                    "key",
                    "nf",
                    "rate",
                    "lip",
                    "lip_w",
                    "offset",
                    "junk",
                    "delete",
                ]
            )
        )
        try:  # an earlier junk edit may have removed what this one edits: skip it
            if kind == "au_key":
                tl["tracks"][0]["target"] = draw(AU_NAMES)
            elif kind == "au_event":
                tl["events"].append(
                    {
                        "au": draw(AU_NAMES),
                        "start": 0.0,
                        "apex_start": draw(TIMES),
                        "apex_end": draw(TIMES),
                        "end": draw(TIMES),
                        "intensity": draw(VALUES),
                    }
                )
            elif kind == "muscle":
                tl["tracks"][1]["target"] = draw(st.sampled_from(muscles + ["nope", ""]))
            elif kind == "key":
                tr = tl["tracks"][draw(st.integers(0, 1))]
                tr["keys"].append(
                    {
                        "time": draw(TIMES),
                        "value": draw(VALUES),
                        "interp": draw(st.sampled_from(["linear", "smooth", "constant", "x"])),
                    }
                )
            elif kind == "nf":
                d["gains"]["neutral_frame"] = draw(FRAMES_NF)
            elif kind == "rate":
                tl["fps"] = draw(st.sampled_from([10.0, 1.0, 0.5, 1000.0, 24.0, 1e-3, 0.0]))
                tl["duration"] = draw(st.sampled_from([0.0, 0.4, 1.0, 60.0, 86400.0, 1e-9]))
            elif kind == "lip":
                src = tl["lip_source"]["track"]["embedded"]
                n = draw(st.integers(0, 5))
                src["frames"] = [_frame(i, found=draw(st.booleans()), w=30.0) for i in range(n)]
                src["fps"] = draw(st.sampled_from([10.0, 25.0, 1e-3, 1000.0]))
            elif kind == "lip_w":
                frames = tl["lip_source"]["track"]["embedded"]["frames"]
                if frames:
                    f = frames[draw(st.integers(0, len(frames) - 1))]
                    key = draw(st.sampled_from(["w", "h1", "h2", "gap", "x_off", "center"]))
                    f[key] = (
                        draw(W)
                        if key != "center"
                        else draw(st.sampled_from([None, [0.0, 0.0], [1e9, -1e9], [50.0]]))
                    )
            elif kind == "offset":
                tl["lip_source"]["offset"] = draw(
                    st.sampled_from([0.0, 0.1, -0.5, 1e6, -1e6, 1e300])
                )
            elif kind == "junk":
                where = draw(st.sampled_from(["gains", "timeline", "render"]))
                key = draw(st.sampled_from(sorted(d[where])))
                d[where][key] = draw(JUNK)
            elif kind == "delete":
                where = draw(st.sampled_from(["gains", "timeline"]))
                key = draw(st.sampled_from(sorted(d[where])))
                del d[where][key]

        except (KeyError, IndexError, TypeError, AttributeError, ValueError):
            pass
    return json.dumps(d)


def _use(project, folder: Path) -> None:
    """What the CLI's export and animate do with a loaded project, kept tiny."""
    from nurbsface.core import export as E
    from nurbsface.core.scene import Scene

    scene = Scene.from_project(project)
    tl = project.timeline
    fps = float(tl.fps)
    if tl.duration * fps > 12:  # a few frames are enough to use every part
        fps = max(12.0 / max(tl.duration, 1e-9), 1e-6)
    E.export_csv(scene, folder / "use.csv", fps=fps, force=True)
    times = np.asarray(scene.frame_times(fps))[:3]
    for acts in scene.activations_many(times):
        v = scene.muscles.deform(acts)
        assert np.isfinite(v).all()
    E.export_glb(scene, folder / "use.glb", fps=fps, force=True)


@pytest.mark.slow
def test_projects_that_load_can_be_used(base):
    folder, data, muscles = base
    path = folder / "fuzz.json"
    outcome = {"loaded": 0, "refused": 0, "refused_later": 0}

    @settings(
        max_examples=300,
        deadline=None,
        database=None,
        suppress_health_check=[
            HealthCheck.too_slow,
            HealthCheck.data_too_large,
            HealthCheck.function_scoped_fixture,
        ],
    )
    @given(edited(data, muscles))
    def one(text):
        from nurbsface.core.project import Project

        path.write_text(text)
        try:
            p = Project.load(path)
        except FileFormatError as exc:
            msg = str(exc)
            assert "\n" not in msg and msg.startswith(str(path)), msg
            outcome["refused"] += 1
            return
        outcome["loaded"] += 1
        try:
            _use(p, folder)
        except NurbsfaceError as exc:  # allowed: one clear line
            assert "\n" not in str(exc) and str(exc), str(exc)
            outcome["refused_later"] += 1

    one()
    print(f"\nload-then-use fuzzer: {outcome}")
    # the edits must exercise both sides: files refused at load and files used to the end
    assert outcome["loaded"] >= 30 and outcome["refused"] >= 30, outcome
