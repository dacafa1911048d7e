"""Regenerate the golden outputs pinned by tests/core/test_golden.py (run by hand, never by
pytest): ``python -m tests.core.golden_make``. Only after a deliberate change of behaviour.

Inputs are fixed files in tests/data/golden/ (the lip track of single_face.mp4 as analysed once,
so the tracker's own evolution does not move these goldens); outputs are the .npz/.json beside.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"
TRACK = GOLDEN / "single_face.liptrack.json"


def _mesh_and_muscles():
    from nurbsface.core.head import load_default_head
    from nurbsface.core.placement import default_muscle_set

    mesh = load_default_head()
    return mesh, default_muscle_set(mesh)


def expression_vertices() -> np.ndarray:
    """happiness on the built-in head with the shipped muscle set (what ``nurbsface render
    --expression happiness`` deforms)."""
    from nurbsface.core.facs import load_facs

    mesh, ms = _mesh_and_muscles()
    return ms.deform(load_facs().expression("happiness", ms.names)).astype(np.float32)


def golden_project(folder: Path):
    """A project on the built-in head with the shipped muscles embedded, the golden lip track
    embedded, AU keys and an AU event: saved to ``folder`` and loaded back."""
    from nurbsface.core.lips.track import LipTrack
    from nurbsface.core.project import Project
    from nurbsface.core.timeline import AUEvent, Keyframe, LipSource, Timeline, Track

    _, ms = _mesh_and_muscles()
    track = LipTrack.load(TRACK)
    dur = len(track.frames) / float(track.fps)
    tracks = [
        Track("au", "12", [Keyframe(0.0, 0.0, "linear"), Keyframe(dur / 2, 0.8, "smooth")]),
        Track("muscle", "corrugator_supercilii_l", [Keyframe(0.5, 0.6, "linear")]),
    ]
    tl = Timeline(
        fps=float(track.fps),
        duration=dur,
        tracks=tracks,
        events=[AUEvent("1", 0.2, 0.6, 1.0, 1.6, 0.7)],
        lip_source=LipSource(data=track.to_dict()),
    )
    p = Project(muscles=ms.to_dict(), timeline=tl)
    path = Path(folder) / "golden.json"
    p.save(path)
    return Project.load(path)


def project_activations(folder: Path) -> dict[str, np.ndarray]:
    from nurbsface.core.scene import Scene

    scene = Scene.from_project(golden_project(folder))
    times = scene.frame_times()
    acts = scene.activations_many(times)
    names = sorted({m for a in acts for m in a})
    out = {"times": times, "names": np.array(names)}
    out["acts"] = np.array([[a.get(m, 0.0) for m in names] for a in acts])
    out["vertices_at_1s"] = scene.vertices_at(1.0).astype(np.float32)
    return out


def lipsync_report(folder: Path) -> dict:
    """render_lipsync's report figures (median errors, per-frame video/head parameters) on the
    golden track with the shipped muscle set and default gains."""
    from nurbsface.core.lips.track import LipTrack
    from nurbsface.core.lipsync_video import render_lipsync
    from tests.conftest import shared_file

    mesh, ms = _mesh_and_muscles()
    run = render_lipsync(
        shared_file("video/single_face.mp4"),
        Path(folder) / "ls.mp4",
        track=LipTrack.load(TRACK),
        mesh=mesh,
        muscle_set=ms,
        head_size=96,
    )
    rep = run.report()
    return {
        k: rep[k]
        for k in (
            "frames",
            "frames_with_lips",
            "neutral_video",
            "median_error",
            "per_frame",
            "gains",
        )
    }


def glb_data(folder: Path) -> dict[str, np.ndarray]:
    """Morph targets, weights animation of an exported glTF (AU rig) of the golden project."""
    import pygltflib

    from nurbsface.core.export import export_glb
    from nurbsface.core.scene import Scene

    scene = Scene.from_project(golden_project(folder))
    path = Path(folder) / "g.glb"
    export_glb(scene, path, measure_error=False, force=True)
    g = pygltflib.GLTF2().load(str(path))
    blob = g.binary_blob()
    out: dict[str, np.ndarray] = {}

    from tests.core.test_export import _accessor

    def acc(i):
        return _accessor(g, blob, i).astype(np.float32)

    for mi, mesh in enumerate(g.meshes):
        for pi, prim in enumerate(mesh.primitives):
            for ti, tgt in enumerate(prim.targets or []):
                out[f"m{mi}p{pi}t{ti}"] = acc(
                    tgt["POSITION"] if isinstance(tgt, dict) else tgt.POSITION
                )
        out[f"m{mi}names"] = np.array((mesh.extras or {}).get("targetNames", []))
    for ai, anim in enumerate(g.animations):
        for si, s in enumerate(anim.samplers):
            out[f"a{ai}s{si}in"] = acc(s.input)
            out[f"a{ai}s{si}out"] = acc(s.output)
    return out


def main() -> None:
    import tempfile

    from nurbsface.core.lips.track import analyze_video
    from tests.conftest import shared_file

    if not TRACK.exists():
        analyze_video(shared_file("video/single_face.mp4")).save(TRACK)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        np.savez_compressed(GOLDEN / "expression_happiness.npz", vertices=expression_vertices())
        np.savez_compressed(GOLDEN / "project_activations.npz", **project_activations(d))
        (GOLDEN / "lipsync_report.json").write_text(json.dumps(lipsync_report(d), indent=1) + "\n")
        np.savez_compressed(GOLDEN / "export_glb.npz", **glb_data(d))
    print(f"wrote goldens in {GOLDEN}")


if __name__ == "__main__":
    main()
