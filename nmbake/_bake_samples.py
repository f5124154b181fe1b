"""Where the bake casts rays: sub-sample centres inside the low mesh's UV triangles, plus
conservative coverage of every texel a triangle touches (see :func:`sample_points`)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from nmbake.raster import Raster, rasterize, texel_coordinates


def _touched_texels(
    uvs: npt.NDArray[np.float32],
    triangles: npt.NDArray[np.int64],
    width: int,
    height: int,
    skip: npt.NDArray[np.bool_],
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float32]]:
    """Texels a triangle's area overlaps although their sample points lie outside it.

    Per triangle and texel row, the columns whose squares overlap the triangle (its x-extent
    within the row's strip) minus those whose centres lie strictly inside it (its extent on
    the row's centre line): only a few texels at each end of each row, so the cost follows
    the charts' outlines, not their areas. Texels in ``skip`` (already sampled) are dropped;
    each remaining texel takes the point of the triangle nearest its centre, from the nearest
    triangle (ties: the lowest index), so thin charts get no holes.

    Returns flat texel index, triangle and barycentrics (N, 3), one row per texel.
    """
    from nmbake import _bake_kernels as k

    xy = texel_coordinates(uvs, width, height)  # texel centres at integers
    tex, fc = k.touched_candidates(xy, np.ascontiguousarray(triangles, np.int64), width,
                                   height, skip)
    p = xy[triangles]  # (F, 3, 2)
    if not len(tex):
        e = np.empty(0, np.int64)
        return e, e.copy(), np.empty((0, 3), np.float32)
    c = np.stack([tex % width, tex // width], axis=1).astype(np.float64)
    q, bary = _closest_point(c, p[fc])
    dist = ((q - c) ** 2).sum(axis=1)
    order = np.lexsort((fc, dist, tex))
    head = np.ones(len(order), bool)
    head[1:] = tex[order][1:] != tex[order][:-1]
    pick = order[head]
    return tex[pick], fc[pick], bary[pick].astype(np.float32)


def _closest_point(
    c: npt.NDArray[np.float64], tp: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Nearest point of each 2-D triangle ``tp`` (M, 3, 2) to ``c`` (M, 2), and its weights."""
    a, b, cc = tp[:, 0], tp[:, 1], tp[:, 2]
    v0, v1, v2 = b - a, cc - a, c - a
    d00 = (v0 * v0).sum(1)
    d01 = (v0 * v1).sum(1)
    d11 = (v1 * v1).sum(1)
    d20 = (v2 * v0).sum(1)
    d21 = (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    wb = (d11 * d20 - d01 * d21) / den
    wc = (d00 * d21 - d01 * d20) / den
    bary = np.stack([1 - wb - wc, wb, wc], axis=1)
    best = a + wb[:, None] * v0 + wc[:, None] * v1
    outside = (bary < 0).any(axis=1)
    if outside.any():
        o = np.flatnonzero(outside)
        best_d = np.full(len(o), np.inf)
        best_q = np.zeros((len(o), 2))
        best_b = np.zeros((len(o), 3))
        for i, j in ((0, 1), (1, 2), (2, 0)):
            s, e = tp[o, i], tp[o, j]
            d = e - s
            t = np.clip(((c[o] - s) * d).sum(1) / np.maximum((d * d).sum(1), 1e-300), 0, 1)
            q = s + t[:, None] * d
            dist = ((q - c[o]) ** 2).sum(1)
            better = dist < best_d
            best_d[better] = dist[better]
            best_q[better] = q[better]
            bb = np.zeros((len(o), 3))
            bb[:, i] = 1 - t
            bb[:, j] = t
            best_b[better] = bb[better]
        best[o] = best_q
        bary[o] = best_b
    return best, bary


Segment = tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float32]]
"""Samples as (texel, triangle, barycentrics) arrays."""


def sample_segments(
    uvs: npt.NDArray[np.float32],
    triangles: npt.NDArray[np.int64],
    width: int,
    height: int,
    *,
    samples: int = 1,
) -> tuple[list[Segment], Raster]:
    """:func:`sample_points` as its two parts, not joined: the sub-sample raster's samples
    (the raster's own arrays) and the conservative ones. Joining copies every sample, which
    at 4096 x 4096 costs more (fresh memory) than the raster itself."""
    n = round(math.sqrt(samples))
    fine = rasterize(uvs, triangles, width * n, height * n)
    if n == 1:
        texel = fine.index
    else:
        from nmbake import _bake_kernels as k

        texel = k.subsample_texels(fine.index, n, width)
    covered = np.zeros(width * height, bool)
    covered[texel] = True
    extra = _touched_texels(uvs, triangles, width, height, covered)
    return [(texel, fine.triangle, fine.bary), extra], fine


def sample_points(
    uvs: npt.NDArray[np.float32],
    triangles: npt.NDArray[np.int64],
    width: int,
    height: int,
    *,
    samples: int = 1,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float32], Raster]:
    """Where to cast rays: per texel, the sub-sample centres its UV triangles contain.

    Sub-samples sit on an ``n x n`` grid inside each texel (``samples = n * n``; n = 1 is the
    centre), assigned by the rasteriser's exact top-left rule. A texel that a triangle touches
    but none of whose sub-samples falls inside any triangle gets one sample at the nearest
    point of the nearest triangle (conservative coverage).

    Returns
    -------
    texel : (S,) int64
        Flat index ``row * width + col`` of the texel each sample belongs to (sub-sample
        raster order, then the conservative samples; with ``samples=1`` each texel once).
    triangle : (S,) int64
    bary : (S, 3) float32
    fine : Raster
        The sub-sample raster (its coverage shows UV overlaps).
    """
    # Not sorted by texel: the raster's row-major order keeps neighbouring rays together (the
    # few conservative samples follow), and every consumer scatters by texel index.
    segs, fine = sample_segments(uvs, triangles, width, height, samples=samples)
    return (np.concatenate([s[0] for s in segs]), np.concatenate([s[1] for s in segs]),
            np.concatenate([s[2] for s in segs]), fine)
