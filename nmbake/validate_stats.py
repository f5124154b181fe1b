"""Medians and percentiles of the validate checks, exactly numpy's, without partitioning the
whole array.

A 2048² map gives 4M lengths; ``np.median`` copies and partitions all of them (about 40 ms
here, and a fresh 16 MB). The order statistics a median or a percentile needs lie between two
values a strided sample brackets them by, so counting below the bracket and partitioning only
the values inside it gives the same elements; the interpolation then follows numpy's own rule
(``median``: the float mean of the two middle values; ``percentile``, linear: numpy's lerp), so
the figures are numpy's to the bit (tested against it). When a sample misjudges the bracket
(ties, NaN), the plain numpy call answers.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

SMALL = 1 << 16
"""Arrays up to this size go straight to numpy (the bracketing pays only on large ones)."""
SAMPLE = 1 << 13
"""About this many values of a large array are sampled to place the bracket."""


def _ranked(x: npt.NDArray[np.floating], lo_rank: int, hi_rank: int
            ) -> npt.NDArray[np.floating] | None:
    """The values of ranks ``lo_rank..hi_rank`` of ``x`` sorted, or None when the sample's
    bracket missed them (the caller falls back to numpy)."""
    n = len(x)
    sample = np.sort(x[:: max(1, n // SAMPLE)])
    m = len(sample)
    # The rank of a sampled value among all values is known to about sqrt(m) sample steps.
    margin = 4 * int(math.sqrt(m)) + 2
    lo = sample[max(0, lo_rank * m // n - margin)]
    hi = sample[min(m - 1, hi_rank * m // n + margin)]
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None
    ge, le = x >= lo, x <= hi
    n_ge, n_le = int(np.count_nonzero(ge)), int(np.count_nonzero(le))
    ge &= le
    inside = x[ge]
    below = n - n_ge
    # Every value but NaN is >= lo or <= hi (lo <= hi): the two counts less the values in both
    # miss n exactly by the NaNs.
    if n_ge + n_le - len(inside) != n or not below <= lo_rank <= hi_rank < below + len(inside):
        return None
    ranks = list(range(lo_rank - below, hi_rank - below + 1))
    inside.partition(ranks)
    return inside[ranks]


def median(x: npt.NDArray[np.floating]) -> float:
    """``float(np.median(x))`` of a 1-D float array (the same bits)."""
    n = len(x)
    if n <= SMALL:
        return float(np.median(x))
    middle = _ranked(x, (n - 1) // 2, n // 2)
    if middle is None:
        return float(np.median(x))
    # np.median's last step: the mean of the one or two middle values.
    return float(np.mean(middle if n % 2 == 0 else middle[:1]))


def percentile(x: npt.NDArray[np.floating], q: int | float) -> float:
    """``float(np.percentile(x, q))`` (linear) of a 1-D float array, ``q`` a Python number in
    0..100 (the same bits)."""
    n = len(x)
    if n <= SMALL:
        return float(np.percentile(x, q))
    virtual = (n - 1) * np.true_divide(q, 100)
    prev = int(np.floor(virtual))
    if virtual >= n - 1 or virtual < 0:
        return float(np.percentile(x, q))
    pair = _ranked(x, prev, prev + 1)
    if pair is None:
        return float(np.percentile(x, q))
    # numpy's _lerp with a weak (Python float) weight: arithmetic in the array's type.
    a, b, t = pair[0], pair[1], float(virtual - prev)
    d = b - a
    return float(b - d * (1 - t)) if t >= 0.5 else float(a + d * t)


def std(x: npt.NDArray[np.float32], mean: float, scratch: npt.NDArray[np.float32]) -> float:
    """``float(x.std())`` of a 1-D float32 array (a column may be strided) whose
    ``float(x.mean())`` is ``mean``: numpy's steps (deviations squared, summed, divided in
    float64 and cast back) in ``scratch`` (float32, ``len(x)``) instead of a fresh array."""
    np.subtract(x, np.float32(mean), out=scratch)
    np.square(scratch, out=scratch)
    return float(np.sqrt(np.float32(np.float64(np.add.reduce(scratch)) / len(x))))
