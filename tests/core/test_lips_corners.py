"""The mouth-corner finder of the lip tracker (core/lips/track.py ``_mouth_ends``), on made patches."""

from __future__ import annotations

import numpy as np

from nurbsface.core.lips.track import _mouth_ends, _tip_height

SKIN, DARK = 70.0, 30.0


def _open_mouth_patch():
    """A (34, 54) L* patch of an open mouth whose red region is the lower lip alone (rows 14-20,
    columns 12-42) with the dark line of its inner edge on row 14; on the left, the mouth line
    (the commissure) runs out along row 10 to column 6, while the shadow of the lower lip's edge
    runs down and out from (11, 14) to (8, 17)."""
    L = np.full((34, 54), SKIN)
    mask = np.zeros((34, 54), bool)
    mask[14:21, 12:43] = True
    L[14:21, 12:43] = 55.0  # lip, lighter than the dark threshold
    L[14, 12:43] = DARK  # the lower lip's inner edge
    L[9:14, 14:41] = DARK  # the opening
    L[10, 6:14] = DARK  # the commissure, on the mouth line
    for k, x in enumerate((11, 10, 9, 8)):
        L[14 + k, x] = DARK  # the lower lip's edge, down and out
    return L, mask, mask.astype(np.float64)


def test_corner_height_is_followed_from_the_commissure_not_the_lower_lips_edge():
    L, mask, p = _open_mouth_patch()
    old = _mouth_ends(L, mask, SKIN, p)
    new = _mouth_ends(L, mask, SKIN, p, commissure=(12.0, 10.0, 42.0, 17.0))
    assert old is not None and new is not None
    # from the lip region's end column alone the walk starts on the lower lip's inner edge
    # (the darkest pixel of that column) and follows the lower lip's edge down
    assert old[1] == 17.0
    # started on the commissure, the height follows the mouth line out to its end
    assert new[1] == 10.0
    # the extent (so the mouth width) is the lip-end walk's in both
    assert new[0] == old[0] == 7.5
    assert new[2] == old[2]


def test_commissure_inside_the_lip_region_is_not_used():
    """A commissure point inward of the lip region's end cannot start the walk (the lip end
    walk's height stays)."""
    L, mask, p = _open_mouth_patch()
    old = _mouth_ends(L, mask, SKIN, p)
    new = _mouth_ends(L, mask, SKIN, p, commissure=(20.0, 10.0, 30.0, 10.0))
    assert new == old


def test_tip_height_is_the_centre_of_the_dark_run_sub_pixel():
    dk = np.zeros((20, 5))
    dk[8:10, 2] = 1.0  # a two-row commissure: its centre lies between rows 8 and 9
    dk[12, 2] = 1.0  # another dark pixel, not contiguous: not part of the run
    dark = dk > 0.5
    assert _tip_height(dk, dark, 2, 9, 4) == 8.5
    dk[8, 2] = 0.6  # darker lower row pulls the centre down
    assert 8.5 < _tip_height(dk, dark, 2, 8, 4) < 9.0
    # a pixel that is not dark keeps its row; the run is cut at the reach
    assert _tip_height(dk, dark, 1, 7, 4) == 7.0
    dk[:, 3] = 1.0
    assert _tip_height(dk, dk > 0.5, 3, 10, 2) == 10.0
