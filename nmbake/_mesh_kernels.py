"""Compiled loops for mesh reading: smooth normals and the walk over PLY rows of varying size.

Kept apart from :mod:`nmbake.mesh` so that importing the mesh model costs no numba; these are
compiled at their first call (see :mod:`nmbake.jit`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from nmbake.jit import kernel


@kernel
def accumulate_normals(p: Any, tri: Any, acc: Any) -> None:
    """Add to ``acc`` (V, 3) float64 each face's normal (length twice its area) times the
    corner angle at each of its vertices, in face then corner order (the order a
    ``np.bincount`` over ``tri.ravel()`` adds them, so the sums agree bit for bit)."""
    c = np.empty((3, 3))
    for f in range(tri.shape[0]):
        for k in range(3):
            for j in range(3):
                c[k, j] = np.float64(p[tri[f, k], j])
        ax, ay, az = c[1, 0] - c[0, 0], c[1, 1] - c[0, 1], c[1, 2] - c[0, 2]
        bx, by, bz = c[2, 0] - c[0, 0], c[2, 1] - c[0, 1], c[2, 2] - c[0, 2]
        fx = ay * bz - az * by
        fy = az * bx - ax * bz
        fz = ax * by - ay * bx
        for k in range(3):
            n, q = (k + 1) % 3, (k + 2) % 3
            e1x, e1y, e1z = c[n, 0] - c[k, 0], c[n, 1] - c[k, 1], c[n, 2] - c[k, 2]
            e2x, e2y, e2z = c[q, 0] - c[k, 0], c[q, 1] - c[k, 1], c[q, 2] - c[k, 2]
            l1 = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
            l2 = math.sqrt(e2x * e2x + e2y * e2y + e2z * e2z)
            cosang = (e1x * e2x + e1y * e2y + e1z * e2z) / (l1 * l2)
            if math.isnan(cosang):
                cosang = 1.0  # a zero-length edge: no angle, no weight
            cosang = min(max(cosang, -1.0), 1.0)
            a = math.acos(cosang)
            v = tri[f, k]
            acc[v, 0] += a * fx
            acc[v, 1] += a * fy
            acc[v, 2] += a * fz


@kernel
def unit_or_z(acc: Any, out: Any) -> None:
    """Rows of ``acc`` scaled to unit length into ``out`` (float32); +Z where a row is zero."""
    for i in range(acc.shape[0]):
        x, y, z = acc[i, 0], acc[i, 1], acc[i, 2]
        length = math.sqrt(x * x + y * y + z * z)
        if length > 0:
            out[i, 0] = x / length
            out[i, 1] = y / length
            out[i, 2] = z / length
        else:
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            out[i, 2] = 1.0


@kernel
def _read_uint(data: Any, at: int, size: int, little: bool) -> int:
    value = 0
    for b in range(size):
        byte = data[at + b] if not little else data[at + size - 1 - b]
        value = value * 256 + np.int64(byte)
    return value


@kernel
def walk_binary(data: Any, start: int, count: int, kinds: Any, little: bool,
                offsets: Any, lengths: Any) -> int:
    """Walk ``count`` rows of a binary PLY element from byte ``start``.

    ``kinds`` is (P, 3) int64 per property: ``(is_list, count bytes or 0, item bytes)``, with
    the count size negated for a signed count type. Fills ``offsets`` (count, P) with the byte
    where each property's data starts (after a list's count) and ``lengths`` (count, P) with
    each list's item count (1 for a scalar). Returns the byte after the last row, or
    ``-(row + 1)`` for the first row that runs past the data or has a negative list count.
    """
    at = start
    n = data.shape[0]
    for r in range(count):
        for j in range(kinds.shape[0]):
            size = kinds[j, 2]
            if kinds[j, 0] == 0:
                if at + size > n:
                    return -(r + 1)
                offsets[r, j] = at
                lengths[r, j] = 1
                at += size
                continue
            csize = abs(kinds[j, 1])
            if at + csize > n:
                return -(r + 1)
            k = _read_uint(data, at, csize, little)
            if kinds[j, 1] < 0 and k >= 1 << (8 * csize - 1):
                return -(r + 1)  # a negative count
            at += csize
            if at + k * size > n:
                return -(r + 1)
            offsets[r, j] = at
            lengths[r, j] = k
            at += k * size
    return at


@kernel
def walk_ascii(values: Any, start: int, count: int, is_list: Any,
               offsets: Any, lengths: Any) -> int:
    """:func:`walk_binary` for an ASCII PLY whose values were parsed into one float64 array:
    offsets count values, not bytes. Returns ``-(row + 1)`` for a row that runs past the
    values or has a list count that is not a non-negative integer."""
    at = start
    n = values.shape[0]
    for r in range(count):
        for j in range(is_list.shape[0]):
            if is_list[j] == 0:
                if at >= n:
                    return -(r + 1)
                offsets[r, j] = at
                lengths[r, j] = 1
                at += 1
                continue
            if at >= n:
                return -(r + 1)
            c = values[at]
            if not (c >= 0 and c == math.floor(c) and c < 1e9):
                return -(r + 1)
            k = np.int64(c)
            at += 1
            if at + k > n:
                return -(r + 1)
            offsets[r, j] = at
            lengths[r, j] = k
            at += k
    return at


@kernel
def read_int_lists(data: Any, offsets: Any, lengths: Any, size: int, signed: bool,
                   little: bool, out: Any) -> None:
    """The integer list items that :func:`walk_binary` found (row ``r``'s start at
    ``offsets[r]``, ``lengths[r]`` items of ``size`` bytes), decoded into ``out`` row after
    row: no per-item index array."""
    k = 0
    top = np.int64(1) << (8 * size - 1)
    for r in range(offsets.shape[0]):
        at = offsets[r]
        for _ in range(lengths[r]):
            v = _read_uint(data, at, size, little)
            if signed and v >= top:
                v -= top << 1
            out[k] = v
            k += 1
            at += size


@kernel
def fan_triangles(sizes: Any, corners: Any, out: Any) -> None:
    """The loop of :func:`nmbake.mesh.fan_triangulate` (which checks the sizes), into ``out``
    (sum(sizes - 2), 3): corners ``c0..c(k-1)`` give ``(c0, ci, ci+1)``."""
    start = 0
    t = 0
    for p in range(sizes.shape[0]):
        k = sizes[p]
        for i in range(1, k - 1):
            out[t, 0] = corners[start]
            out[t, 1] = corners[start + i]
            out[t, 2] = corners[start + i + 1]
            t += 1
        start += k
