"""Compiled scan conversion for :func:`nmbake.raster.rasterize` (see its module docstring).

Vertices come in fixed point (texel centres at multiples of ``ONE``), one row of ``px``/``py``
(F, 3) int64 per triangle. Edge ``k`` runs from corner ``k+1`` to ``k+2`` of the positively
oriented triangle (corners 1 and 2 swapped where the UV winding is clockwise), and its function
``E_k(col, row) = a col + b row + c`` is the weight of corner ``k`` times twice the area.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nmbake.jit import kernel

SUBPIXEL_BITS = 8
# Fixed-point vertex positions: 8 bits below the texel, as GPU rasterisers use, so the
# top-left rule is exact and the integer edge functions stay far from int64 overflow.
ONE = 1 << SUBPIXEL_BITS


@kernel
def _corners(px: Any, py: Any, f: Any) -> Any:
    """Positively oriented corners of triangle ``f``, twice its area, and whether it flipped."""
    x0, x1, x2 = px[f, 0], px[f, 1], px[f, 2]
    y0, y1, y2 = py[f, 0], py[f, 1], py[f, 2]
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    flipped = area < 0
    if flipped:
        x1, x2 = x2, x1
        y1, y2 = y2, y1
        area = -area
    return x0, x1, x2, y0, y1, y2, area, flipped


@kernel
def _edge(xa: Any, ya: Any, xb: Any, yb: Any) -> Any:
    """Coefficients (a, b, c) of the edge from (xa, ya) to (xb, yb), and its top-left bias.

    Top-left rule: a centre exactly on the edge is inside iff the edge runs "up", or exactly
    horizontal and "right" (as if the centre were nudged right and down): bias 0, else 1.
    """
    dx, dy = xb - xa, yb - ya
    bias = 0 if (dy < 0 or (dy == 0 and dx > 0)) else 1
    return -dy * ONE, dx * ONE, dy * xa - dx * ya, bias


@kernel
def _weight_coefs(px: Any, py: Any, f: Any, out: Any) -> Any:
    """Into ``out`` (2, 3) float64: (a, b, c) / area of the edge functions that give triangle
    ``f``'s own corner 0 and corner 1 weights (corner 1 is edge 1 or, flipped, edge 2)."""
    x0, x1, x2, y0, y1, y2, area, flipped = _corners(px, py, f)
    a0, b0, c0, _ = _edge(x1, y1, x2, y2)
    if flipped:
        a1, b1, c1, _ = _edge(x0, y0, x1, y1)
    else:
        a1, b1, c1, _ = _edge(x2, y2, x0, y0)
    inv = 1.0 / area
    # The integer sums are exact; scale by 1/area once per texel, as (a col + b row + c) / area.
    out[0, 0], out[0, 1], out[0, 2] = a0, b0, c0
    out[1, 0], out[1, 1], out[1, 2] = a1, b1, c1
    return inv


@kernel
def _weights(px: Any, py: Any, f: Any, col: Any, row: Any) -> Any:
    """Float32 weights of triangle ``f``'s own corners 0 and 1 at texel centre (col, row)."""
    e = np.empty((2, 3), np.int64)
    inv = _weight_coefs(px, py, f, e)
    return (np.float32((e[0, 0] * col + e[0, 1] * row + e[0, 2]) * inv),
            np.float32((e[1, 0] * col + e[1, 1] * row + e[1, 2]) * inv))


@kernel
def _span(px: Any, py: Any, f: Any, W: Any, H: Any, out: Any) -> Any:
    """Bounding rows of triangle ``f`` and its edge coefficients into ``out`` (3, 4) int64;
    returns (r0, r1, c0, c1), with r1 < r0 when it covers no centre."""
    x0, x1, x2, y0, y1, y2, area, _ = _corners(px, py, f)
    if area == 0:
        return 0, -1, 0, -1
    c0 = max(-(-min(x0, x1, x2) // ONE), 0)
    c1 = min(max(x0, x1, x2) // ONE, W - 1)
    r0 = max(-(-min(y0, y1, y2) // ONE), 0)
    r1 = min(max(y0, y1, y2) // ONE, H - 1)
    if c1 < c0:
        return 0, -1, 0, -1
    out[0, 0], out[0, 1], out[0, 2], out[0, 3] = _edge(x1, y1, x2, y2)
    out[1, 0], out[1, 1], out[1, 2], out[1, 3] = _edge(x2, y2, x0, y0)
    out[2, 0], out[2, 1], out[2, 2], out[2, 3] = _edge(x0, y0, x1, y1)
    return r0, r1, c0, c1


@kernel
def _row_span(e: Any, row: Any, c0: Any, c1: Any) -> Any:
    """Exact column span [lo, hi] of a row: a col + rest >= bias for the three edges, i.e.
    col >= ceil((bias - rest) / a) for a > 0 and col <= floor((rest - bias) / -a) for a < 0."""
    lo, hi = c0, c1
    for k in range(3):
        a = e[k, 0]
        need = e[k, 3] - (e[k, 1] * row + e[k, 2])
        if a > 0:
            lo = max(lo, -(-need // a))
        elif a < 0:
            hi = min(hi, (-need) // (-a))
        elif need > 0:
            hi = -1
    return lo, hi


@kernel
def scan(px: Any, py: Any, depth: Any, W: Any, H: Any, win: Any, coverage: Any,
         zbuf: Any) -> Any:
    """Coverage counts (saturating uint16) and the winning triangle per texel, in place on
    ``win`` (W*H,) (-1 where none) and ``coverage`` (W*H,).

    Without ``depth`` (an empty array) the lowest covering triangle wins; with ``depth`` (F, 3)
    the smallest interpolated depth does (ties: the lowest triangle), ``zbuf`` (W*H,) float64
    starting at +inf.
    """
    use_depth = depth.shape[0] > 0
    e = np.empty((3, 4), np.int64)
    for f in range(px.shape[0]):
        r0, r1, c0, c1 = _span(px, py, f, W, H, e)
        for row in range(r0, r1 + 1):
            lo, hi = _row_span(e, row, c0, c1)
            base = row * W
            for col in range(lo, hi + 1):
                t = base + col
                if coverage[t] < 65535:
                    coverage[t] += 1
                if not use_depth:
                    if win[t] < 0:  # triangles run in index order: the first is the lowest
                        win[t] = f
                    continue
                b0, b1 = _weights(px, py, f, col, row)
                w0, w1 = np.float64(b0), np.float64(b1)
                z = depth[f, 0] * w0 + depth[f, 1] * w1 + depth[f, 2] * (1.0 - w0 - w1)
                if win[t] < 0 or z < zbuf[t]:
                    win[t] = f
                    zbuf[t] = z


@kernel
def gather(px: Any, py: Any, W: Any, win: Any) -> Any:
    """Covered texels in row-major order: (index (N,) int64, triangle (N,) int64, bary (N, 3)
    float32, the third weight ``1 - b0 - b1`` in float32 so the three sum to one)."""
    n = 0
    for t in range(win.shape[0]):
        if win[t] >= 0:
            n += 1
    index = np.empty(n, np.int64)
    tri = np.empty(n, np.int64)
    bary = np.empty((n, 3), np.float32)
    e = np.empty((2, 3), np.int64)
    last = -1
    inv = 1.0
    i = 0
    for row in range(win.shape[0] // W):
        for col in range(W):
            t = row * W + col
            f = win[t]
            if f < 0:
                continue
            if f != last:  # neighbouring texels mostly share a triangle
                inv = _weight_coefs(px, py, f, e)
                last = f
            b0 = np.float32((e[0, 0] * col + e[0, 1] * row + e[0, 2]) * inv)
            b1 = np.float32((e[1, 0] * col + e[1, 1] * row + e[1, 2]) * inv)
            index[i] = t
            tri[i] = f
            bary[i, 0] = b0
            bary[i, 1] = b1
            bary[i, 2] = np.float32(1) - b0 - b1
            i += 1
    return index, tri, bary
