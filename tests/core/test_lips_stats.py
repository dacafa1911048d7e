"""The tracker's exact order statistics (issue 10 speed): the same values as NumPy's own."""

import numpy as np
import pytest

from nurbsface.core.lips.fcm import median_rows
from nurbsface.core.lips.track import _percentile


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_median_rows_equals_numpy(dtype):
    rng = np.random.default_rng(3)
    for n in list(range(1, 40)) + [255, 256, 1801, 1802]:
        a = (rng.normal(size=(5, n)) * 40).astype(dtype)
        if n % 3 == 0:
            a = np.round(a)  # ties
        got = median_rows(a)
        want = np.median(a, axis=1)
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_percentile_equals_numpy(dtype):
    rng = np.random.default_rng(4)
    for n in list(range(1, 40)) + [100, 1836]:
        a = (rng.normal(size=(n,)) * 40).astype(dtype).reshape(1, n)
        if n % 4 == 0:
            a = np.round(a)
        for q in (0.0, 5.0, 37.3, 50.0, 95.0, 100.0):
            assert _percentile(a, q) == float(np.percentile(a, q)), (n, q)
