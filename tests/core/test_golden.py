"""Golden outputs: what the engine computes today, pinned within tolerance, so refactors of the
engine (issue 12) cannot move them. Inputs are fixed files (tests/data/golden/); regenerate the
outputs with ``python -m tests.core.golden_make`` only after a deliberate change of behaviour,
and say so in the commit.

- a rendered expression: the vertices of "happiness" on the built-in head;
- a lip-synced project (the single_face lip track, AU keys, a muscle key, an AU event): the
  muscle activations at every frame and the head at 1 s;
- the lip-sync report of single_face (median errors, per-frame video and head parameters);
- an exported glTF (AU rig): every morph target and the weights animation.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.core import golden_make as G

pytestmark = pytest.mark.slow

TOL_MM = 1e-3  # vertices (model units, mm; the head is ~200 mm tall)
TOL_ACT = 1e-6  # activations
TOL_Q = 1e-5  # normalised lip parameters


def _golden(name):
    return np.load(G.GOLDEN / name)


def test_expression_vertices_unchanged():
    want = _golden("expression_happiness.npz")["vertices"]
    got = G.expression_vertices()
    assert got.shape == want.shape
    assert np.abs(got - want).max() < TOL_MM
    assert np.abs(want - G._mesh_and_muscles()[0].vertices).max() > 1.0  # the pose moves the face


def test_lip_synced_project_activations_unchanged(tmp_path):
    want = _golden("project_activations.npz")
    got = G.project_activations(tmp_path)
    np.testing.assert_allclose(got["times"], want["times"])
    assert list(got["names"]) == list(want["names"])
    np.testing.assert_allclose(got["acts"], want["acts"], atol=TOL_ACT)
    assert np.abs(got["vertices_at_1s"] - want["vertices_at_1s"]).max() < TOL_MM
    assert want["acts"].max() > 0.3  # the lip track and the keys drive the head


def _close(a, b, path=""):
    if isinstance(b, dict):
        assert set(a) == set(b), path
        for k in b:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(b, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(b, float):
        assert a == pytest.approx(b, abs=TOL_Q), path
    else:
        assert a == b, path


def test_lipsync_report_unchanged(tmp_path):
    want = json.loads((G.GOLDEN / "lipsync_report.json").read_text())
    got = json.loads(json.dumps(G.lipsync_report(tmp_path)))
    _close(got, want)
    assert want["frames_with_lips"] > 0.5 * want["frames"]


def test_exported_gltf_targets_and_animation_unchanged(tmp_path):
    want = _golden("export_glb.npz")
    got = G.glb_data(tmp_path)
    assert set(got) == set(want.files)
    for k in want.files:
        if want[k].dtype.kind in "US":
            assert list(got[k]) == list(want[k]), k
        else:
            assert got[k].shape == want[k].shape, k
            assert want[k].size == 0 or np.abs(got[k] - want[k]).max() < TOL_MM, k
    assert any(np.abs(want[k]).max() > 1.0 for k in want.files if k.startswith("m0p0t"))
