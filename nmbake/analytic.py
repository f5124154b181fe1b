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


def uv_sphere(
    rings: int = 16, segments: int = 32, radius: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A latitude-longitude sphere with a UV seam: positions, triangles, normals, uvs.

    ``u`` runs with longitude (a seam of duplicated vertices at u = 0 / 1), ``v`` from the
    south pole (0) to the north pole (1); vertices at the poles are split per segment so each
    triangle gets its own ``u``. Counter-clockwise seen from outside.
    """
    lat = np.linspace(-np.pi / 2, np.pi / 2, rings + 1)
    lon = np.linspace(0, 2 * np.pi, segments + 1)
    la, lo = np.meshgrid(lat, lon, indexing="ij")  # (rings+1, segments+1)
    n = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], axis=-1)
    uv = np.stack([lo / (2 * np.pi), (la + np.pi / 2) / np.pi], axis=-1)
    # pole vertices: u at the middle of each segment, so pole triangles are not degenerate
    uv[0, :-1, 0] = uv[-1, :-1, 0] = (np.arange(segments) + 0.5) / segments
    idx = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
    a, b = idx[:-1, :-1], idx[:-1, 1:]
    c, d = idx[1:, :-1], idx[1:, 1:]
    quads_lo = np.stack([a, b, d], axis=-1)  # (rings, segments, 3)
    quads_hi = np.stack([a, d, c], axis=-1)
    # The south ring keeps only (a, d, c) and the north ring only (a, b, d): the other halves
    # have both pole corners at one position.
    tris = np.concatenate([quads_hi[:1].reshape(-1, 3), quads_lo[1:-1].reshape(-1, 3),
                           quads_hi[1:-1].reshape(-1, 3), quads_lo[-1:].reshape(-1, 3)])
    pos = (radius * n).reshape(-1, 3)
    return (pos.astype(np.float32), tris.astype(np.int64), n.reshape(-1, 3).astype(np.float32),
            uv.reshape(-1, 2).astype(np.float32))


def bump_field(p: np.ndarray, *, amplitude: float, frequency: float) -> tuple[np.ndarray,
                                                                                np.ndarray]:
    """``f(p) = amplitude * sin(k x) sin(k y) sin(k z)`` on unit directions, and its gradient."""
    k = frequency
    sx, sy, sz = np.sin(k * p[..., 0]), np.sin(k * p[..., 1]), np.sin(k * p[..., 2])
    cx, cy, cz = np.cos(k * p[..., 0]), np.cos(k * p[..., 1]), np.cos(k * p[..., 2])
    f = amplitude * sx * sy * sz
    g = amplitude * k * np.stack([cx * sy * sz, sx * cy * sz, sx * sy * cz], axis=-1)
    return f, g


def bumpy_sphere_normal(x: np.ndarray, *, radius: float, amplitude: float,
                        frequency: float) -> np.ndarray:
    """Unit outward normal of ``|X| = radius * (1 + f(X / |X|))`` at points ``x`` on it.

    From the gradient of ``G(X) = |X| - radius (1 + f(X/|X|))``:
    ``n ~ p - radius / |X| (I - p p^T) grad f(p)``, ``p = X / |X|``.
    """
    r = np.linalg.norm(x, axis=-1, keepdims=True)
    p = x / r
    _, g = bump_field(p, amplitude=amplitude, frequency=frequency)
    g_t = g - (g * p).sum(-1, keepdims=True) * p
    n = p - radius / r * g_t
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def bumpy_sphere(subdivisions: int = 5, *, radius: float = 1.0, amplitude: float = 0.05,
                 frequency: float = 3.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An icosphere displaced radially by :func:`bump_field`, with its analytic normals."""
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    p = np.asarray(ico.vertices, np.float64)
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    f, _ = bump_field(p, amplitude=amplitude, frequency=frequency)
    x = p * (radius * (1 + f))[:, None]
    n = bumpy_sphere_normal(x, radius=radius, amplitude=amplitude, frequency=frequency)
    return x.astype(np.float32), np.asarray(ico.faces, np.int64), n.astype(np.float32)


def intersect_bumpy_sphere(origins: np.ndarray, dirs: np.ndarray, *, radius: float,
                           amplitude: float, frequency: float, t_max: np.ndarray,
                           iterations: int = 60) -> np.ndarray:
    """Distance along each ray to the bumpy sphere (bisection on the sign change of G), NaN
    where the segment [0, t_max] does not cross the surface."""
    def g(t: np.ndarray) -> np.ndarray:
        x = origins + t[:, None] * dirs
        r = np.linalg.norm(x, axis=1)
        f, _ = bump_field(x / r[:, None], amplitude=amplitude, frequency=frequency)
        return r - radius * (1 + f)

    lo = np.zeros(len(origins))
    hi = np.asarray(t_max, np.float64).copy()
    glo, ghi = g(lo), g(hi)
    ok = (glo > 0) & (ghi <= 0)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        gm = g(mid)
        outside = gm > 0
        lo = np.where(outside, mid, lo)
        hi = np.where(outside, hi, mid)
    return np.where(ok, 0.5 * (lo + hi), np.nan)


def torus(n: int, m: int, big: float = 2.0, small: float = 0.7) -> tuple[np.ndarray, ...]:
    """A parametric torus, ``n x m`` quads, with its exact ``dP/du``.

    Returns positions, normals, uvs, triangles, ``dP/du`` (unit) per vertex, and a mask of
    vertices off the u seam. The spacing is uneven (alternating offsets) so that the fans
    around a vertex are not symmetric and averaging errors do not cancel.
    """
    u = (np.arange(n + 1) + 0.3 * (np.arange(n + 1) % 2)) / n
    u[-1] = 1.0
    v = (np.arange(m + 1) + 0.3 * (np.arange(m + 1) % 2)) / m
    v[-1] = 1.0
    uu, vv = np.meshgrid(u, v, indexing="ij")
    th, ph = 2 * np.pi * uu, 2 * np.pi * vv
    ring = big + small * np.cos(ph)
    p = np.stack([ring * np.cos(th), ring * np.sin(th), small * np.sin(ph)], -1)
    nrm = np.stack([np.cos(ph) * np.cos(th), np.cos(ph) * np.sin(th), np.sin(ph)], -1)
    dpdu = np.stack([-np.sin(th), np.cos(th), 0 * th], -1)
    idx = np.arange((n + 1) * (m + 1)).reshape(n + 1, m + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                          np.stack([a, c, d], -1).reshape(-1, 3)])
    interior = ((uu > 0) & (uu < 1)).reshape(-1)
    return (p.reshape(-1, 3), nrm.reshape(-1, 3), np.stack([uu, vv], -1).reshape(-1, 2), tri,
            dpdu.reshape(-1, 3), interior)
