"""Lip-sync mapping pieces that need no muscles: measurement conventions, normalisation, gains."""

import json

import numpy as np
import pytest

from nurbsface.core.errors import FileFormatError
from nurbsface.core.lipsync import (
    FEATURES,
    Gains,
    activations_from_features,
    features,
    measure_2d,
    neutral_reference,
    normalise,
    track_arrays,
)
from tests.conftest import shared_file


def test_measure_2d_matches_reference_conventions():
    """On the MediaPipe reference's own contours, measure_2d gives its half_width, h_upper,
    h_lower, inner_gap (the conventions the 3D fidelity measurement must share)."""
    ref = json.loads(shared_file("video/single_face.mediapipe.json").read_text())
    n = 0
    for fr in ref["frames"]:
        if not fr["face"]:
            continue
        o, i = np.array(fr["outer"]), np.array(fr["inner"])
        cr, cl = o[0], o[10]  # image-left corner is the subject's right
        # the reference measures at the midline points of its contours
        m = measure_2d(cl, cr, o[5], i[5], i[15], o[15])
        assert m["w"] == pytest.approx(fr["half_width"], abs=0.5)
        assert m["h1"] == pytest.approx(fr["h_upper"], abs=1.0)
        assert m["h2"] == pytest.approx(fr["h_lower"], abs=1.0)
        assert m["gap"] == pytest.approx(fr["inner_gap"], abs=1.5)
        assert m["angle_deg"] == pytest.approx(fr["angle_deg"], abs=1.0)
        np.testing.assert_allclose(m["center"], fr["center"], atol=0.5)
        n += 1
    assert n > 50


def _track(values):
    return {"frames": [dict(found=True, **v) if v else {"found": False} for v in values]}


def test_neutral_is_most_relaxed_and_normalisation_is_scale_free():
    rng = np.random.default_rng(0)
    vals = []
    for t in range(50):
        open_ = max(0.0, np.sin(t / 4))
        vals.append(
            dict(
                w=30 + 3 * open_,
                h1=8 + open_,
                h2=10 + 4 * open_,
                x_off=5,
                delta=1.5,
                gap=12 * open_ + rng.uniform(0, 0.1),
            )
        )
    vals[7] = None  # a frame without lips
    a, found = track_arrays(_track(vals))
    assert not found[7] and found.sum() == 49
    p0 = neutral_reference(a, found)
    assert p0["gap"] < 0.2 and p0["w"] == pytest.approx(30, abs=0.5)
    q = normalise(a, p0)
    # the same track filmed twice as close gives the same normalised parameters
    a2 = {k: v * (2 if k != "delta" else 1) for k, v in a.items()}
    q2 = normalise(a2, neutral_reference(a2, found))
    for k in ("w", "h1", "h2", "gap"):
        np.testing.assert_allclose(q[k][found], q2[k][found], atol=1e-12)
    assert np.isnan(q["w"][7])


def test_gains_round_trip_and_activation_clipping():
    g = Gains({"zygomaticus_major_l": {"w+": 4.0}, "orbicularis_oris": {"w-": 5.0, "x_off-": 2.0}})
    g2 = Gains.from_dict(json.loads(json.dumps(g.to_dict())))
    assert g2 == g
    q = {
        "w": np.array([0.0, 0.1, 0.5, -0.1]),
        "h1": np.zeros(4),
        "h2": np.zeros(4),
        "x_off": np.zeros(4),
        "delta": np.zeros(4),
        "gap": np.zeros(4),
    }
    acts = activations_from_features(g, features(q))
    np.testing.assert_allclose(acts["zygomaticus_major_l"], [0, 0.4, 1.0, 0])
    np.testing.assert_allclose(acts["orbicularis_oris"], [0, 0, 0, 0.5])
    assert set(features(q)) == set(FEATURES)


@pytest.mark.parametrize(
    "bad, field",
    [
        ({"rows": {"m": {"nope": 1}}}, "gains.rows.m"),
        ({"rows": {"m": {"w+": "x"}}}, "gains.rows.m.w+"),
        (
            {
                "rows": [],
            },
            "gains.rows",
        ),
        ({"rows": {}, "neutral_frame": -1}, "gains.neutral_frame"),
    ],
)
def test_bad_gains_name_the_field(bad, field):
    with pytest.raises(FileFormatError) as ei:
        Gains.from_dict(bad, "p.json")
    assert field in str(ei.value)
