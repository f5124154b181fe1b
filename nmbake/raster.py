"""Rasterise triangles into a texel grid: which triangle covers each texel centre, and where.

The grid follows DESIGN.md: texel (row, col) of a W x H map has its centre at
``u = (col + 0.5) / W``, ``v = 1 - (row + 0.5) / H`` (row 0 at the top, ``v`` up).

Coverage is decided exactly. Vertices are snapped to a fixed-point grid of 1/256 texel (as GPUs
do) and the edge functions are evaluated in 64-bit integers, so a texel centre on an edge that
two triangles share is claimed by exactly one of them: centres on an edge or a vertex count as
inside when the triangle would contain the centre moved by an infinitesimal step right and down
(the *top-left* rule of GPU rasterisers). A non-overlapping atlas therefore covers each texel
centre at most once, and a texel's coverage count above 1 means the UVs really overlap.
Where they do, the lowest triangle index wins (or, with ``depth``, the nearest).

The work is vectorised scan conversion: one segment per (triangle, row of its bounding box),
whose exact column span comes from the three edge functions in integers; the spans are
expanded to texels with ``np.repeat``. There is no Python loop over texels or triangles, only
over batches of at most ``chunk`` texels.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import numpy.typing as npt

SUBPIXEL_BITS = 8
_ONE = 1 << SUBPIXEL_BITS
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
    chunk: int = 1 << 21,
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
    chunk : int
        Candidate texels per batch (memory is about 100 bytes per candidate).

    Returns
    -------
    Raster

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
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    xy = np.clip(texel_coordinates(uvs, W, H), -_FAR, _FAR)
    fixed = np.rint(xy * _ONE).astype(np.int64)
    px = fixed[:, 0][tri]  # (F, 3)
    py = fixed[:, 1][tri]
    area = (px[:, 1] - px[:, 0]) * (py[:, 2] - py[:, 0]) - (py[:, 1] - py[:, 0]) * (
        px[:, 2] - px[:, 0])
    flipped = area < 0
    # Positive orientation for all: swap corners 1 and 2 of the others (swapped back below).
    px[flipped] = px[flipped][:, [0, 2, 1]]
    py[flipped] = py[flipped][:, [0, 2, 1]]
    area = np.abs(area)

    # Integer bounding boxes of texel centres (centres sit at multiples of _ONE).
    c0 = np.maximum(-(-px.min(axis=1) // _ONE), 0)  # ceil
    c1 = np.minimum(px.max(axis=1) // _ONE, W - 1)
    r0 = np.maximum(-(-py.min(axis=1) // _ONE), 0)
    r1 = np.minimum(py.max(axis=1) // _ONE, H - 1)
    live = (area > 0) & (c1 >= c0) & (r1 >= r0)
    ids = np.flatnonzero(live)
    bh = (r1 - r0 + 1)[ids]

    # Edge k runs from corner k+1 to corner k+2; its function is the weight of corner k:
    # E_k(col, row) = a_k col + b_k row + c_k, >= 0 inside a positively oriented triangle.
    ax_, ay_ = px[ids], py[ids]
    coef = []
    for s0, s1 in ((1, 2), (2, 0), (0, 1)):
        x0, y0 = ax_[:, s0], ay_[:, s0]
        dx, dy = ax_[:, s1] - x0, ay_[:, s1] - y0
        # Top-left rule: a centre on the edge is inside iff the edge's direction is "up", or
        # exactly horizontal and "right" (as if the centre were nudged right and down).
        top_left = (dy < 0) | ((dy == 0) & (dx > 0))
        coef.append((-dy * _ONE, dx * _ONE, dy * x0 - dx * y0, np.where(top_left, 0, 1)))

    # One segment per (triangle, row) of its box; its exact column span from the three edges,
    # in integers: a col + rest >= bias  <=>  col >= ceil((bias - rest) / a) for a > 0, and
    # col <= floor((rest - bias) / -a) for a < 0; a = 0 keeps the row whole or drops it.
    nseg = int(bh.sum())
    seg = np.repeat(np.arange(len(ids)), bh)
    row = r0[ids][seg] + (np.arange(nseg) - np.repeat(np.cumsum(bh) - bh, bh))
    lo = c0[ids][seg].copy()
    hi = c1[ids][seg].copy()
    rest_lo = []
    for a, b, c, bias in coef:
        a_s = a[seg]
        rest = b[seg] * row + c[seg]
        need = bias[seg] - rest
        pos, neg, flat = a_s > 0, a_s < 0, a_s == 0
        lo[pos] = np.maximum(lo[pos], -(-need[pos] // a_s[pos]))
        hi[neg] = np.minimum(hi[neg], (-need[neg]) // (-a_s[neg]))
        hi[flat & (need > 0)] = -1
        rest_lo.append(rest)
    length = np.maximum(hi - lo + 1, 0)
    keep_seg = np.flatnonzero(length)
    # Row-major segment order: without overlaps the texels then come out sorted and unique.
    keep_seg = keep_seg[np.argsort(row[keep_seg] * W + lo[keep_seg], kind="stable")]
    seg, row, lo, length = seg[keep_seg], row[keep_seg], lo[keep_seg], length[keep_seg]
    tri_seg = ids[seg]
    # Weights of the triangle's own corners 1 and 2 (swapped back where it was flipped), as a
    # value at the segment's first texel plus a step per texel, already divided by the area.
    inv = 1.0 / area[tri_seg].astype(np.float64)
    fl = flipped[tri_seg]
    w_lo, w_step = [], []
    for k in range(3):
        a_s = coef[k][0][seg]
        w_lo.append((a_s * lo + rest_lo[k][keep_seg]) * inv)
        w_step.append(a_s * inv)
    b0_lo, b0_step = w_lo[0], w_step[0]
    b1_lo = np.where(fl, w_lo[2], w_lo[1])
    b1_step = np.where(fl, w_step[2], w_step[1])
    start_idx = row * W + lo
    ends = np.cumsum(length)

    n_hits = int(ends[-1]) if len(ends) else 0
    texel = np.empty(n_hits, np.int64)
    tri_id = np.empty(n_hits, np.int64)
    b0 = np.empty(n_hits, np.float32)
    b1 = np.empty(n_hits, np.float32)
    first = 0
    while first < len(seg):
        base = int(ends[first - 1]) if first else 0
        last = max(int(np.searchsorted(ends, base + chunk, side="right")), first + 1)
        part = slice(first, last)
        out = slice(base, int(ends[last - 1]))
        first = last
        cnt = length[part]
        step = np.arange(len(texel[out]), dtype=np.int64)
        step -= np.repeat(np.cumsum(cnt) - cnt, cnt)
        texel[out] = np.repeat(start_idx[part], cnt) + step
        tri_id[out] = np.repeat(tri_seg[part], cnt)
        fstep = step.astype(np.float64)
        b0[out] = np.repeat(b0_lo[part], cnt) + np.repeat(b0_step[part], cnt) * fstep
        b1[out] = np.repeat(b1_lo[part], cnt) + np.repeat(b1_step[part], cnt) * fstep

    if n_hits < 2 or bool((texel[1:] > texel[:-1]).all()):
        # No overlaps (the usual atlas): texels are unique and already in row-major order.
        coverage = np.zeros(W * H, np.uint16)
        coverage[texel] = 1
        return Raster(width=W, height=H, index=texel, triangle=tri_id,
                      bary=_bary(b0, b1), coverage=coverage.reshape(H, W))

    counts = np.bincount(texel, minlength=W * H)
    coverage = np.minimum(counts, np.iinfo(np.uint16).max).astype(np.uint16).reshape(H, W)
    # Winner per texel: the only hit, or among several the lowest index / the nearest depth.
    multi = counts[texel] > 1
    keep = ~multi
    m = np.flatnonzero(multi)
    if depth is not None:
        d = np.asarray(depth, dtype=np.float64)[tri[tri_id[m]]]
        bm0, bm1 = b0[m].astype(np.float64), b1[m].astype(np.float64)
        z = d[:, 0] * bm0 + d[:, 1] * bm1 + d[:, 2] * (1.0 - bm0 - bm1)
        order = np.lexsort((tri_id[m], z, texel[m]))
    else:
        order = np.lexsort((tri_id[m], texel[m]))
    ms = m[order]
    head = np.ones(len(ms), dtype=bool)
    head[1:] = texel[ms][1:] != texel[ms][:-1]
    keep[ms[head]] = True
    sel = np.flatnonzero(keep)
    texel, tri_id, b0, b1 = texel[sel], tri_id[sel], b0[sel], b1[sel]
    # Row-major order: scatter into the grid (texels are unique now), gather back.
    slot = np.full(W * H, -1, dtype=np.int64)
    slot[texel] = np.arange(len(texel))
    index = np.flatnonzero(slot >= 0)
    pick = slot[index]
    return Raster(width=W, height=H, index=index, triangle=tri_id[pick],
                  bary=_bary(b0[pick], b1[pick]), coverage=coverage)


def _bary(b0: npt.NDArray[np.float32], b1: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    bary = np.empty((len(b0), 3), dtype=np.float32)
    bary[:, 0] = b0
    bary[:, 1] = b1
    bary[:, 2] = 1.0 - bary[:, 0] - bary[:, 1]
    return bary


def interpolate_frames(
    raster: Raster,
    triangles: npt.ArrayLike,
    normals: npt.ArrayLike,
    tangents: npt.ArrayLike,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """The shading frame ``T, B, N`` at each covered texel, as DESIGN.md defines it.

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
