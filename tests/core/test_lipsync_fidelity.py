"""End-to-end lip-sync fidelity on every shared clip (issue 11): the head posed from the
lip-synced timeline against the clip's MediaPipe reference, measured by
benchmarks/lipsync_fidelity.py (width, corner lift and opening of the head's landmarks).

Goals, on every clip: width correlation >= 0.85, corner-lift correlation >= 0.85 with a median
error (each series' median removed) <= 0.015 mouth widths, opening correlation >= 0.9. Each goal
is its own test per clip; a clip that does not reach a goal yet is ``xfail(strict=True)`` with
the figure it measured and the stage that loses it (the benchmark's ``track`` and ``head/trk``
lines), so the goal stays asserted, a regression on a clip that meets it fails, and a fix shows
up as an XPASS. The figures are printed (``pytest -s``).
"""

from __future__ import annotations

import importlib.util
from functools import cache
from pathlib import Path

import pytest

from tests.conftest import FACE_CLIPS, shared_file

ROOT = Path(__file__).resolve().parents[2]

GOALS = {"width_corr": 0.85, "lift_corr": 0.85, "lift_err": 0.015, "open_corr": 0.9}

CLIPS = FACE_CLIPS

_TRACKER_LIFT = "the tracker's own corner lift (track vs reference r {t}) limits it"
_BOTH_LIFT = (
    "the tracked lift (r {t} against the reference) and the head's following of it (r {h}) "
    "both lose it"
)
#: (clip stem, goal) -> why it is not met yet, with the figure measured when marked
NOT_YET = {
    ("face_noface", "lift_corr"): "0.69; " + _TRACKER_LIFT.format(t="0.64"),
    ("single_face_tilt18", "width_corr"): "0.832; the tracked width (r 0.836) loses it",
    ("single_face_tilt18", "lift_corr"): "0.69; " + _TRACKER_LIFT.format(t="0.75"),
    ("single_face_closeup", "lift_corr"): "0.844; " + _BOTH_LIFT.format(t="0.89", h="0.94"),
    ("single_face_dimwarm", "lift_corr"): "0.80; " + _TRACKER_LIFT.format(t="0.83"),
    ("GRID_swiz3n", "width_corr"): (
        "-0.04; moustache: the mouth's ends lie under dark hair, so its width is the face "
        "detector's mouth corners, which hold the median width (4.6 % off) but not its changes "
        "(the tracked width against the reference r -0.11)"
    ),
    ("GRID_swiz3n", "lift_corr"): "0.40; " + _TRACKER_LIFT.format(t="0.38"),
    ("GRID_swiz3n", "lift_err"): "0.016; " + _TRACKER_LIFT.format(t="0.38"),
    ("GRID_swiz3n", "open_corr"): "0.84; the tracked opening (r 0.84) loses it",
    ("VideoReTalking_face5", "open_corr"): "0.80; the tracked opening (r 0.84) loses it",
}


def _bench():
    spec = importlib.util.spec_from_file_location(
        "lipsync_fidelity", ROOT / "benchmarks" / "lipsync_fidelity.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@cache
def _rig():
    from nurbsface.core.lipsync_video import default_rig

    return default_rig()


@cache
def _figures(rel: str) -> dict:
    from nurbsface.core import lipsync as L
    from nurbsface.core.lips.evaluate import load_reference
    from nurbsface.core.lips.track import analyze_video

    vid = shared_file(rel)
    ref = load_reference(vid.with_name(vid.stem + ".mediapipe.json"))
    mesh, ms = _rig()
    f = _bench().fidelity(analyze_video(vid), ref, mesh, ms, L.default_gains(), split=True)
    t, h = f["track"], f["head_vs_track"]
    print(
        f"\n{vid.stem}: width r {f['width_corr']:.3f}, lift r {f['lift_corr']:.3f}, lift err "
        f"{f['lift_err']:.4f}, opening r {f['open_corr']:.3f} (track vs reference: "
        f"{t['width_corr']:.3f}, {t['lift_corr']:.3f}, {t['lift_err']:.4f}, {t['open_corr']:.3f}; "
        f"head vs track: {h['width_corr']:.3f}, {h['lift_corr']:.3f}, {h['lift_err']:.4f}, "
        f"{h['open_corr']:.3f})"
    )
    return f


def _cases():
    for rel in CLIPS:
        stem = Path(rel).stem
        for goal in GOALS:
            why = NOT_YET.get((stem, goal))
            marks = [pytest.mark.xfail(strict=True, reason=f"measured {why}")] if why else []
            yield pytest.param(rel, goal, marks=marks, id=f"{stem}-{goal}")


@pytest.mark.parametrize("rel,goal", list(_cases()))
def test_end_to_end_fidelity_goal(rel, goal):
    f = _figures(rel)
    assert f["frames"] > 50
    if goal == "lift_err":
        assert f[goal] <= GOALS[goal], f"{goal} {f[goal]:.4f}"
    else:
        assert f[goal] >= GOALS[goal], f"{goal} {f[goal]:.3f}"
