"""Compiled vertex numbering of the OBJ reader (:mod:`nmbake.io.obj`).

:func:`weld` gives each part one vertex per distinct ``(v, vt, vn, smoothing group)`` of its
corners, numbered in order of first use, and fans each polygon into triangles
``(c0, ci, c(i+1))``. Two ways to find a corner's vertex, with the same results:

- by position (``table_size == 0``): a list per position of the part's vertices at it, newest
  first. It follows the file's locality (neighbouring faces use neighbouring positions), so
  its memory accesses stay in cache: 0.1 s for 8M corners where the hash table takes 0.7 s.
  It gives up (``nvert = -1``) when one position carries more than ``CHAIN`` vertices;
- by a hash table of ``table_size`` rows (a power of two) that holds each key beside its
  vertex (one cache line per look-up) and doubles at half load: bounded work on any input.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nmbake.jit import kernel

CHAIN = 64  # the longest list walked at one position before the hash table takes over


@kernel
def _hash(v: Any, t: Any, m: Any, g: Any, mask: Any) -> Any:
    h = (v * 0x9E3779B1 + t * 0x85EBCA77 + m * 0xC2B2AE3D + g * 0x27D4EB2F) & 0x7FFFFFFFFFFFFFFF
    h ^= h >> 29
    h = (h * 0x165667B1) & 0x7FFFFFFFFFFFFFFF
    return (h ^ (h >> 32)) & mask


@kernel
def _rehash(table: Any) -> Any:
    """The table at twice the size, every entry placed again."""
    size = table.shape[0] * 2
    new = np.zeros((size, 5), np.int32)
    mask = size - 1
    for r in range(table.shape[0]):
        if table[r, 4] != 0:
            h = _hash(table[r, 0], table[r, 1], table[r, 2], table[r, 3], mask)
            while new[h, 4] != 0:
                h = (h + 1) & mask
            for c in range(5):
                new[h, c] = table[r, c]
    return new


@kernel
def _probe(table: Any, v: Any, t: Any, m: Any, g: Any, base: Any) -> Any:
    """(the part's vertex with this key or -1, the row where the key is or would go)."""
    mask = table.shape[0] - 1
    h = _hash(v, t, m, g, mask)
    while table[h, 4] != 0:
        cand = table[h, 4] - 1
        if (cand >= base and table[h, 0] == v and table[h, 1] == t and table[h, 2] == m
                and table[h, 3] == g):
            return cand, h
        h = (h + 1) & mask
    return -1, h


@kernel
def _walk(head: Any, nxt: Any, tt: Any, tn: Any, tg: Any, v: Any, t: Any, m: Any, g: Any,
          base: Any) -> Any:
    """The part's vertex at position ``v`` with this key, -1 if none, -2 if the list is long."""
    cand = head[v]
    steps = 0
    while cand >= base:  # older entries belong to earlier parts
        if tt[cand] == t and tn[cand] == m and tg[cand] == g:
            return cand
        cand = nxt[cand]
        steps += 1
        if steps > CHAIN:
            return -2
    return -1


@kernel
def weld(corners: Any, fsize: Any, segments: Any, group: Any, ntri: Any, nparts: Any,
         npos: Any, table_size: Any) -> Any:
    """Vertices and triangles of faces grouped into parts.

    ``corners`` (C, 3) int32: v, vt, vn per corner (-1 absent), face after face; ``fsize``
    (F,): corners per face; ``segments`` (S, 3): (first face, face count, part), in output
    order (by part, then file order); ``group`` (F,) int32: where corners that differ only in
    their face's smoothing group must not share a vertex, that group as a number >= 0, or -1
    (flat: every corner its own vertex); empty otherwise. ``npos``: the number of positions.
    Returns the vertex table as columns of ``corners`` (v, vt, vn), its size (-1 when the
    position lists gave up), the (ntri, 3) fan triangles and (vertices, triangles) per part.
    """
    nc = corners.shape[0]
    nf = fsize.shape[0]
    grouped = group.shape[0] > 0
    hashing = table_size > 0
    start = np.empty(nf, np.int64)
    acc = 0
    for f in range(nf):
        start[f] = acc
        acc += fsize[f]
    tv = np.empty(nc, np.int32)
    tt = np.empty(nc, np.int32)
    tn = np.empty(nc, np.int32)
    tg = np.empty(0 if hashing else nc, np.int32)
    nxt = np.empty(0 if hashing else nc, np.int32)
    head = np.full(0 if hashing else npos, -1, np.int32)
    table = np.zeros((table_size, 5), np.int32)  # v, vt, vn, group, vertex + 1 (0: empty)
    tri = np.empty((ntri, 3), np.int64)
    counts = np.zeros((nparts, 2), np.int64)
    ids = np.empty(max(3, fsize.max()) if nf else 3, np.int64)
    nvert = nkeys = nt = base = 0
    part = -1
    for si in range(segments.shape[0]):
        if segments[si, 2] != part:
            if part >= 0:
                counts[part, 0] = nvert - base
            part = segments[si, 2]
            base = nvert
        for f in range(segments[si, 0], segments[si, 0] + segments[si, 1]):
            g = group[f] if grouped else 0
            k = fsize[f]
            for c in range(k):
                a = start[f] + c
                v, t, m = corners[a, 0], corners[a, 1], corners[a, 2]
                vid = -1
                if g >= 0 and hashing:
                    if 2 * nkeys >= table.shape[0]:
                        table = _rehash(table)
                    vid, h = _probe(table, v, t, m, g, base)
                    if vid < 0:
                        table[h, 0], table[h, 1], table[h, 2], table[h, 3] = v, t, m, g
                        table[h, 4] = nvert + 1
                        nkeys += 1
                elif g >= 0:
                    vid = _walk(head, nxt, tt, tn, tg, v, t, m, g, base)
                    if vid == -2:
                        return tv, tt, tn, -1, tri, counts
                if vid < 0:
                    vid = nvert
                    tv[vid], tt[vid], tn[vid] = v, t, m
                    if not hashing:
                        tg[vid] = g
                        if g >= 0:
                            nxt[vid] = head[v]
                            head[v] = vid
                    nvert += 1
                ids[c] = vid
            for c in range(1, k - 1):
                tri[nt, 0] = ids[0]
                tri[nt, 1] = ids[c]
                tri[nt, 2] = ids[c + 1]
                nt += 1
            counts[part, 1] += k - 2
    if part >= 0:
        counts[part, 0] = nvert - base
    return tv, tt, tn, nvert, tri, counts
