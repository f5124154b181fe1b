"""validate_stats: the bracketed medians and percentiles are numpy's, to the bit."""

from __future__ import annotations

import numpy as np
import pytest

from nmbake.validate_stats import SMALL, median, percentile, std


def arrays():
    rng = np.random.default_rng(7)
    n = SMALL * 3 + 1
    yield "uniform", rng.random(n, dtype=np.float32)
    yield "even", rng.random(n + 1, dtype=np.float32)
    yield "ties", (rng.integers(0, 300, n) / 7).astype(np.float32)
    yield "heavy tail", np.abs(rng.standard_normal(n)).astype(np.float32) ** 3
    inf = rng.random(n, dtype=np.float32)
    inf[rng.integers(0, n, 50)] = np.inf
    yield "inf", inf
    flat = np.full(n, 0.25, np.float32)
    flat[:10] = 0
    yield "one value", flat
    yield "float64", rng.random(n)
    yield "small", rng.random(1000, dtype=np.float32)


@pytest.mark.parametrize("name,x", list(arrays()), ids=lambda v: v if isinstance(v, str) else "")
def test_median_and_percentiles_are_numpys(name, x):
    assert median(x) == float(np.median(x))
    # (q = 100 of an array holding inf is numpy's inf - inf: NaN, with a warning.)
    for q in (99, 50, 1, 99.9, 0.01, 0) + (() if name == "inf" else (100,)):
        assert percentile(x, q) == float(np.percentile(x, q)), q


def test_nan_gives_nan_as_numpy_does():
    x = np.random.default_rng(1).random(SMALL * 2, dtype=np.float32)
    x[12345] = np.nan
    assert np.isnan(median(x)) and np.isnan(percentile(x, 99))


def test_std_is_numpys_on_strided_float32_columns():
    v = np.random.default_rng(3).standard_normal((SMALL + 5, 3)).astype(np.float32) * 0.3 + 0.5
    scratch = np.empty(len(v), np.float32)
    for k in range(3):
        assert std(v[:, k], float(v[:, k].mean()), scratch) == float(v[:, k].std())


@pytest.mark.parametrize("dtype,half", [(np.uint8, 127), (np.uint16, 32767)])
def test_flat_counts_read_in_place_count_what_the_plain_compares_count(dtype, half):
    from nmbake.validate import _flat_counts

    rgba = np.random.default_rng(5).integers(half - 1, half + 3, (5000, 4)).astype(dtype)
    rgba[:50, :2] = half  # some of each for sure
    rgba[50:90, :2] = half + 1
    for codes in (rgba[:, :3], np.ascontiguousarray(rgba[:, :3]), rgba[:, 1:]):
        r, g = codes[:, 0].astype(int), codes[:, 1].astype(int)
        lo = int(np.count_nonzero((r == half) & (g == half)))
        hi = int(np.count_nonzero((r == half + 1) & (g == half + 1)))
        assert _flat_counts(codes, half) == (lo, hi)
