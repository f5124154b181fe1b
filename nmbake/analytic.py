"""Analytic height fields with closed-form normals, for tests, checks and `nmbake bench`."""

from __future__ import annotations

import numpy as np


def wave_field(
    size: int = 256,
    *,
    min_wavelength: float = 8.0,
    waves: int = 24,
    slope: float = 0.5,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A periodic sum of plane waves with integer wave vectors (so ``wrap`` is exact).

    Returns ``h`` (size, size) float64 in 0..1, its exact derivatives ``dh/dcol`` and
    ``dh/drow`` per texel, and the strength ``S`` at which the RMS slope of ``S h`` is
    ``slope``. Every wavelength is at least ``min_wavelength`` texels.
    """
    rng = np.random.default_rng(seed)
    kmax = size / min_wavelength
    rows, cols = np.mgrid[0:size, 0:size].astype(np.float64)
    h = np.zeros((size, size))
    dcol = np.zeros_like(h)
    drow = np.zeros_like(h)
    done = 0
    while done < waves:
        kx, ky = rng.integers(-int(kmax), int(kmax) + 1, size=2)
        k = np.hypot(kx, ky)
        if k == 0 or k > kmax:
            continue
        phase = rng.uniform(0, 2 * np.pi)
        amp = 1.0 / k
        w = 2 * np.pi / size
        arg = w * (kx * cols + ky * rows) + phase
        h += amp * np.sin(arg)
        dcol += amp * w * kx * np.cos(arg)
        drow += amp * w * ky * np.cos(arg)
        done += 1
    lo, hi = h.min(), h.max()
    span = hi - lo
    h = (h - lo) / span
    dcol /= span
    drow /= span
    strength = slope / np.sqrt((dcol**2 + drow**2).mean())
    return h, dcol, drow, float(strength)


def normals_from_gradients(dcol: np.ndarray, drow: np.ndarray) -> np.ndarray:
    """Unit normals in the opengl convention: (-dh/dcol, +dh/drow, 1), normalised."""
    n = np.stack([-dcol, drow, np.ones_like(dcol)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vector fields in degrees, accurate for tiny angles (chord formula)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    chord = np.linalg.norm(a - b, axis=-1)
    return np.degrees(2 * np.arcsin(np.clip(chord / 2, 0, 1)))


def quantise(h: np.ndarray, bits: int) -> np.ndarray:
    """Store 0..1 heights at ``bits`` with rounding."""
    m = 2**bits - 1
    dtype = np.uint8 if bits == 8 else np.uint16
    return np.floor(np.clip(h, 0, 1) * m + 0.5).astype(dtype)
