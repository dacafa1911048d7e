"""``nurbsface render`` with muscles: expressions on any head, the muscle overlay, bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from nurbsface.app.cli import main
from tests.conftest import TEST_DATA, shared_file


@pytest.fixture(scope="module")
def mh_args():
    return [
        "--mesh",
        str(shared_file("meshes/makehuman_head.obj")),
        "--landmarks",
        str(TEST_DATA / "makehuman_head.landmarks.json"),
        "--size",
        "240x240",
    ]


def _read(p):
    return cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB).astype(int)


def test_expression_on_any_head_and_muscle_overlay(tmp_path, mh_args, capsys):
    a, b, c = tmp_path / "neutral.png", tmp_path / "happy.png", tmp_path / "muscles.png"
    assert main(["render", *mh_args, "--out", str(a)]) == 0
    assert main(["render", *mh_args, "--expression", "happiness", "--out", str(b)]) == 0
    assert main(["render", *mh_args, "--au", "12=1", "--show-muscles", "--out", str(c)]) == 0
    n, h, m = _read(a), _read(b), _read(c)
    diff = np.abs(n - h).sum(axis=2) > 30
    ys, xs = np.nonzero(diff)
    assert diff.sum() > 200  # the face changed ...
    assert ys.mean() > 0.5 * n.shape[0]  # ... mostly in its lower half (the mouth)
    blue = (m[:, :, 2] > 150) & (m[:, :, 0] < 90)
    assert blue.sum() > 100  # muscle curves drawn
    assert ((n[:, :, 2] > 150) & (n[:, :, 0] < 90)).sum() < 10


def test_bad_requests_are_one_line_errors(tmp_path, mh_args, capsys):
    out = str(tmp_path / "x.png")
    assert main(["render", *mh_args, "--expression", "joy", "--out", out]) == 1
    assert main(["render", *mh_args, "--muscle", "zygomaticus_major_l=1.5", "--out", out]) == 1
    assert main(["render", *mh_args, "--muscle", "nosuch=0.5", "--out", out]) == 1
    assert (
        main(
            [
                "render",
                "--mesh",
                str(shared_file("meshes/makehuman_head.obj")),
                "--expression",
                "anger",
                "--out",
                out,
            ]
        )
        == 1
    )
    assert main(["render", "--all-expressions"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 5 and all(e.startswith("nurbsface: error:") for e in err)
    assert "unknown expression 'joy'" in err[0]
    assert "landmarks" in err[3]
