"""Rasterise triangles into a texel grid: which triangle covers each texel centre, and where.

The grid follows docs/conventions.md: texel (row, col) of a W x H map has its centre at
``u = (col + 0.5) / W``, ``v = 1 - (row + 0.5) / H`` (row 0 at the top, ``v`` up).

Coverage is decided exactly. Vertices are snapped to a fixed-point grid of 1/256 texel (as GPUs
do) and the edge functions are evaluated in 64-bit integers, so a texel centre on an edge that
two triangles share is claimed by exactly one of them: centres on an edge or a vertex count as
inside when the triangle would contain the centre moved by an infinitesimal step right and down
(the *top-left* rule of GPU rasterisers). A non-overlapping atlas therefore covers each texel
centre at most once, and a texel's coverage count above 1 means the UVs really overlap.
Where they do, the lowest triangle index wins (or, with ``depth``, the nearest).

The scan conversion itself is a compiled loop (``nmbake/_raster_kernels.py``, numba): per
triangle and row, the exact column span from the three edge functions in integers; a texel's
weights are the edge functions at its centre divided by the triangle's area.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import numpy.typing as npt

# Vertices further than this (in texels) outside the map are clamped, so the integer edge
# functions cannot overflow; a triangle reaching that far is outside any map anyway.
_FAR = float(1 << 20)


@dataclasses.dataclass(frozen=True, eq=False)
class Raster:
    """Which triangle covers each texel centre, with barycentric coordinates.

    Covered texels are stored compactly, in row-major order.

    Attributes
    ----------
    width, height : int
    index : (N,) int64
        Flat texel index ``row * width + col`` of each covered texel, ascending.
    triangle : (N,) int64
        The triangle that covers it (the winner where several do).
    bary : (N, 3) float32
        Barycentric weights of the triangle's three corners at the texel centre (sum 1).
    coverage : (H, W) uint16
        How many triangles contain each texel centre (0 = gutter, > 1 = overlap).
    """

    width: int
    height: int
    index: npt.NDArray[np.int64]
    triangle: npt.NDArray[np.int64]
    bary: npt.NDArray[np.float32]
    coverage: npt.NDArray[np.uint16]

    @property
    def n_covered(self) -> int:
        """Number of covered texels N."""
        return int(len(self.index))

    @property
    def rows(self) -> npt.NDArray[np.int64]:
        """Row of each covered texel."""
        return self.index // self.width

    @property
    def cols(self) -> npt.NDArray[np.int64]:
        """Column of each covered texel."""
        return self.index % self.width

    @property
    def mask(self) -> npt.NDArray[np.bool_]:
        """(H, W) True where a triangle covers the texel centre."""
        m = np.zeros(self.width * self.height, dtype=bool)
        m[self.index] = True
        return m.reshape(self.height, self.width)

    def triangle_image(self) -> npt.NDArray[np.int64]:
        """(H, W) covering triangle per texel, -1 in the gutter."""
        out = np.full(self.width * self.height, -1, dtype=np.int64)
        out[self.index] = self.triangle
        return out.reshape(self.height, self.width)

    def interpolate(self, values: npt.ArrayLike, triangles: npt.ArrayLike) -> npt.NDArray[
            np.float32]:
        """Interpolate per-vertex ``values`` (V, ...) at the covered texels.

        ``triangles`` (F, 3) are the vertex indices the raster was made from. Returns
        (N, ...) float32, in the order of :attr:`index`.

        The value ``u`` at the one centre (u, v) = (0.25, 0.25) this triangle covers (the two
        centres on its long edge belong to the other side, by the top-left rule):

        >>> r = rasterize([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]], 2, 2)
        >>> r.interpolate([[0.0], [1.0], [0.0]], [[0, 1, 2]]).ravel().tolist()
        [0.25]
        """
        vals = np.asarray(values, dtype=np.float32)
        corners = np.asarray(triangles, dtype=np.int64)[self.triangle]  # (N, 3)
        shape = (-1,) + (1,) * (vals.ndim - 1)
        out = vals[corners[:, 0]] * self.bary[:, 0].reshape(shape)
        out += vals[corners[:, 1]] * self.bary[:, 1].reshape(shape)
        out += vals[corners[:, 2]] * self.bary[:, 2].reshape(shape)
        return out

    def image(self, values: npt.ArrayLike, fill: Any = 0) -> npt.NDArray[Any]:
        """Scatter per-covered-texel ``values`` (N, ...) into an (H, W, ...) image."""
        vals = np.asarray(values)
        out = np.full((self.width * self.height, *vals.shape[1:]), fill, dtype=vals.dtype)
        out[self.index] = vals
        return out.reshape(self.height, self.width, *vals.shape[1:])


def texel_coordinates(uvs: npt.ArrayLike, width: int, height: int) -> npt.NDArray[np.float64]:
    """UVs (v up) -> (x, y) in texels, where texel (row, col)'s centre is at (col, row).

    >>> texel_coordinates([[0.5, 0.5]], 4, 4).tolist()
    [[1.5, 1.5]]
    """
    uv = np.asarray(uvs, dtype=np.float64).reshape(-1, 2)
    return np.stack([uv[:, 0] * width - 0.5, (1.0 - uv[:, 1]) * height - 0.5], axis=1)


def rasterize(
    uvs: npt.ArrayLike,
    triangles: npt.ArrayLike,
    width: int,
    height: int,
    *,
    depth: npt.ArrayLike | None = None,
) -> Raster:
    """Rasterise UV triangles at texel centres.

    Parameters
    ----------
    uvs : (V, 2) float
        ``u`` right, ``v`` up, 0..1 across the map (values outside are clipped away).
    triangles : (F, 3) int
        Either winding; zero-area (in UV) triangles cover nothing.
    width, height : int
        Map size in texels.
    depth : (V,) float, optional
        Per-vertex depth: where triangles overlap, the smallest interpolated depth wins (a
        z-buffer, for rendering) instead of the lowest triangle index.

    Returns
    -------
    Raster

    Notes
    -----
    Scan conversion is a compiled loop (:mod:`nmbake.jit`): per triangle and row of its
    bounding box, the exact column span from the three integer edge functions; a first pass
    keeps the winning triangle and the coverage count per texel (6 bytes a texel, 14 with
    ``depth``), a second gathers the covered texels in row-major order and their weights.

    Examples
    --------
    Two triangles sharing a diagonal tile a 4 x 4 map; every centre is covered exactly once:

    >>> r = rasterize([[0, 0], [1, 0], [1, 1], [0, 1]], [[0, 1, 2], [0, 2, 3]], 4, 4)
    >>> r.n_covered, int(r.coverage.max())
    (16, 1)
    """
    W, H = int(width), int(height)
    if W <= 0 or H <= 0:
        raise ValueError(f"map size must be positive, got {W} x {H}")
    # imported here: the kernels (which own the fixed-point scale) load numba
    from nmbake import _raster_kernels as k

    tri = np.ascontiguousarray(np.asarray(triangles, dtype=np.int64).reshape(-1, 3))
    xy = np.clip(texel_coordinates(uvs, W, H), -_FAR, _FAR)
    fixed = np.rint(xy * k.ONE).astype(np.int64)
    px = np.ascontiguousarray(fixed[:, 0][tri])  # (F, 3)
    py = np.ascontiguousarray(fixed[:, 1][tri])
    win = np.full(W * H, -1, np.int32 if len(tri) < 2**31 else np.int64)
    coverage = np.zeros(W * H, np.uint16)
    if depth is None:
        k.scan(px, py, np.empty((0, 3)), W, H, win, coverage, np.empty(0))
    else:
        d = np.ascontiguousarray(np.asarray(depth, dtype=np.float64).reshape(-1)[tri])
        k.scan(px, py, d, W, H, win, coverage, np.full(W * H, np.inf))
    index, tri_id, bary = k.gather(px, py, W, win)
    return Raster(width=W, height=H, index=index, triangle=tri_id, bary=bary,
                  coverage=coverage.reshape(H, W))


def interpolate_frames(
    raster: Raster,
    triangles: npt.ArrayLike,
    normals: npt.ArrayLike,
    tangents: npt.ArrayLike,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """The shading frame ``T, B, N`` at each covered texel, as docs/conventions.md defines it.

    ``T`` (xyz of the tangents) and ``N`` are interpolated and *not* renormalised;
    ``B = w * cross(N, T)`` from the interpolated vectors, ``w`` the sign of the interpolated
    handedness (per-pixel bitangent, as MikkTSpace prescribes). A texel's shaded normal is then
    ``normalize(n.x * T + n.y * B + n.z * N)``.

    Returns
    -------
    T, B, N : (N, 3) float32 each
    """
    packed = np.concatenate([np.asarray(tangents, dtype=np.float32).reshape(-1, 4),
                             np.asarray(normals, dtype=np.float32).reshape(-1, 3)], axis=1)
    both = raster.interpolate(packed, triangles)  # one gather per corner for all of them
    t, w, n = both[:, :3], both[:, 3], both[:, 4:]
    sign = np.where(w < 0, np.float32(-1), np.float32(1))
    b = np.cross(n, t) * sign[:, None]
    return t, b.astype(np.float32), n


def shade(n: npt.NDArray[np.float32], t: npt.NDArray[np.float32], b: npt.NDArray[np.float32],
          nn: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """``normalize(n.x T + n.y B + n.z N)`` per row (zero vectors stay zero)."""
    s = n[:, :1] * t + n[:, 1:2] * b + n[:, 2:3] * nn
    length = np.sqrt(np.einsum("ij,ij->i", s, s))
    return (s / np.maximum(length, np.float32(1e-20))[:, None]).astype(np.float32)
