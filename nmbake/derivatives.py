"""Derivative kernels, all with unit gain, and the table that describes them.

A kernel estimates ``dh/dcol`` at a texel by correlation: ``g[r, c] = sum K[i, j] *
h[r + i - R, c + j - R]``; ``dh/drow`` uses the transpose. *Unit gain* means a ramp ``h = col``
gives exactly 1, so changing the filter changes detail, never strength.

Separable kernels are stored as a derivative row (antisymmetric) and a smoothing column
(symmetric, sum 1); the compatibility kernels of other tools keep their own gains and are stored
as full matrices.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

FILTERS = ("auto", "central", "central4", "sobel", "scharr", "prewitt", "fft")


@dataclasses.dataclass(frozen=True)
class Kernel:
    """A derivative kernel for ``dh/dcol``.

    Attributes
    ----------
    name : str
    derivative : tuple of float
        Taps along the derivative axis, odd length, antisymmetric (empty for ``fft``).
    smoothing : tuple of float
        Taps across it, odd length, symmetric, sum 1.
    matrix2d : (k, k) float64 or None
        A non-separable kernel (compatibility modes); overrides the two above.
    """

    name: str
    derivative: tuple[float, ...]
    smoothing: tuple[float, ...] = (1.0,)
    matrix2d: npt.NDArray[np.float64] | None = dataclasses.field(default=None, compare=False)

    @property
    def radius(self) -> int:
        """How many texels beyond a texel the kernel reads."""
        if self.matrix2d is not None:
            return self.matrix2d.shape[1] // 2
        return max(len(self.derivative), len(self.smoothing)) // 2

    @property
    def separable(self) -> bool:
        return self.matrix2d is None

    def matrix(self) -> npt.NDArray[np.float64]:
        """The full ``dh/dcol`` kernel as a (k, k) matrix (rows = image rows)."""
        if self.matrix2d is not None:
            return self.matrix2d
        size = 2 * self.radius + 1
        m = np.zeros((size, size))
        d = np.asarray(self.derivative)
        s = np.asarray(self.smoothing)
        r0 = self.radius - len(s) // 2
        c0 = self.radius - len(d) // 2
        m[r0 : r0 + len(s), c0 : c0 + len(d)] = np.outer(s, d)
        return m

    def gain(self) -> float:
        """Response to the ramp ``h = col`` (1 for every nmbake filter)."""
        m = self.matrix()
        offsets = np.arange(m.shape[1]) - m.shape[1] // 2
        return float((m * offsets[None, :]).sum())


_CENTRAL = (-0.5, 0.0, 0.5)

KERNELS: dict[str, Kernel] = {
    # 2-tap central difference: cheapest, the error floor of a 3-wide stencil.
    "central": Kernel("central", _CENTRAL),
    # 4th-order central difference [1 -8 0 8 -1]/12: ~10x less error than central for smooth
    # input, at the cost of amplifying noise (8-bit banding) a little more.
    "central4": Kernel("central4", (1 / 12, -8 / 12, 0.0, 8 / 12, -1 / 12)),
    # Sobel smoothing [1 2 1]/4 across: suppresses quantisation noise of 8-bit heights.
    "sobel": Kernel("sobel", _CENTRAL, (0.25, 0.5, 0.25)),
    # Scharr [3 10 3]/16 across: Jaehne's minimum direction-error 3x3 (isotropy).
    "scharr": Kernel("scharr", _CENTRAL, (3 / 16, 10 / 16, 3 / 16)),
    "prewitt": Kernel("prewitt", _CENTRAL, (1 / 3, 1 / 3, 1 / 3)),
    # Spectral derivative: exact for band-limited periodic input; needs --edges wrap.
    "fft": Kernel("fft", ()),
}


def gaussian_derivative(sigma: float) -> Kernel:
    """A derivative-of-Gaussian kernel of standard deviation ``sigma`` texels, unit gain.

    Taps ``d_k ~ k exp(-k^2 / 2 sigma^2)`` scaled so that ``sum k d_k = 1``; smoothing across by
    the same Gaussian, scaled to sum 1. The radius is ``ceil(3 sigma)`` (at least 1).

    >>> round(gaussian_derivative(2.0).gain(), 12)
    1.0
    """
    if not (sigma > 0 and math.isfinite(sigma)):
        raise ValueError(f"sigma must be positive, not {sigma}")
    radius = max(1, math.ceil(3 * sigma))
    k = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-(k**2) / (2 * sigma**2))
    d = k * g / (k * k * g).sum()
    s = g / g.sum()
    return Kernel(f"dog{sigma:g}", tuple(d.tolist()), tuple(s.tolist()))
