"""The compiled loops of :mod:`nmbake.tangents` (numba, :mod:`nmbake.jit`).

One pass over the vertex, triangle or corner table each, instead of many full-size numpy
temporaries. Float32 expressions keep the MikkTSpace reference's order of operations;
constants are float32 so that nothing is promoted to float64 by accident.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from nmbake.jit import kernel

_FLT_MIN = np.float32(np.finfo(np.float32).tiny)
# MikkTSpace's NotZero(x) is |x| > FLT_MIN; the same test keeps our classification of
# zero-UV-area and zero-length cases the same as the reference's.

_EPS_DIR = 1e-12
# A projected unit vector shorter than this (float64) is treated as zero: it carries no
# direction, and normalising it would amplify rounding noise into an arbitrary direction.

# instead of many full-size numpy temporaries. Float32 expressions keep the reference's order
# of operations; constants are float32 so that nothing is promoted to float64 by accident.

_F0 = np.float32(0)
_F1 = np.float32(1)
_BUCKET_SCAN = 32
# Edge buckets (edges by their lower welded end point) longer than this are sorted by the other
# end point before pairing, so a vertex of very high valence (a fan) costs n log n, not n^2.


@kernel
def _weld_bits(bits: Any) -> tuple[Any, int]:
    """Ids of equal rows of ``bits`` (V, k) uint32, numbered in order of first appearance.

    An open-addressing hash table over the rows; rows in one slot chain are compared word for
    word, so the result is exact whatever the hash. Returns (ids (V,) int64, count).
    """
    n, k = bits.shape
    size = 2
    while size < 2 * n:
        size *= 2
    mask = size - 1
    table = np.full(size, -1, np.int64)
    ids = np.empty(n, np.int64)
    count = 0
    for i in range(n):
        h = np.int64(0)
        for j in range(k):
            h = (h ^ np.int64(bits[i, j])) * np.int64(-7046029254386353131)  # 2**64 / phi
            h ^= h >> 29
        slot = h & mask
        while True:
            r = table[slot]
            if r < 0:
                table[slot] = i
                ids[i] = count
                count += 1
                break
            same = True
            for j in range(k):
                if bits[r, j] != bits[i, j]:
                    same = False
                    break
            if same:
                ids[i] = ids[r]
                break
            slot = (slot + 1) & mask
    return ids, count


@kernel
def _triangle_kernel(pos: Any, uv: Any, tri: Any) -> tuple[Any, ...]:
    """MikkTSpace's per-triangle terms in float32 (see :func:`_triangle_terms`)."""
    nf = tri.shape[0]
    area = np.empty(nf, np.float32)
    vos = np.empty((nf, 3), np.float32)
    vot = np.empty((nf, 3), np.float32)
    orient = np.empty(nf, np.bool_)
    good = np.empty(nf, np.bool_)
    zero_3d = np.empty(nf, np.bool_)
    degenerate = np.empty(nf, np.bool_)
    d1 = np.empty(3, np.float32)
    d2 = np.empty(3, np.float32)
    s = np.empty(3, np.float32)
    t = np.empty(3, np.float32)
    for f in range(nf):
        i0, i1, i2 = tri[f, 0], tri[f, 1], tri[f, 2]
        for k in range(3):
            d1[k] = pos[i1, k] - pos[i0, k]
            d2[k] = pos[i2, k] - pos[i0, k]
        t21x = uv[i1, 0] - uv[i0, 0]
        t21y = uv[i1, 1] - uv[i0, 1]
        t31x = uv[i2, 0] - uv[i0, 0]
        t31y = uv[i2, 1] - uv[i0, 1]
        a = t21x * t31y - t21y * t31x
        for k in range(3):
            s[k] = t31y * d1[k] - t21y * d2[k]
            t[k] = (-t31x) * d1[k] + t21x * d2[k]
        o = a > _F0
        nz_area = abs(a) > _FLT_MIN
        sign = _F1 if o else np.float32(-1)
        len_s = np.sqrt((s[0] * s[0] + s[1] * s[1]) + s[2] * s[2])
        len_t = np.sqrt((t[0] * t[0] + t[1] * t[1]) + t[2] * t[2])
        fs = sign / len_s if nz_area and len_s > _FLT_MIN else _F1
        ft = sign / len_t if nz_area and len_t > _FLT_MIN else _F1
        for k in range(3):
            vos[f, k] = fs * s[k]
            vot[f, k] = ft * t[k]
        mag_s = len_s / abs(a) if nz_area else _F0
        mag_t = len_t / abs(a) if nz_area else _F0
        area[f] = a
        orient[f] = o
        good[f] = (nz_area and abs(mag_s) > _FLT_MIN and abs(mag_t) > _FLT_MIN
                   and np.isfinite(mag_s) and np.isfinite(mag_t))
        zero_3d[f] = (d1[1] * d2[2] == d1[2] * d2[1] and d1[2] * d2[0] == d1[0] * d2[2]
                      and d1[0] * d2[1] == d1[1] * d2[0])
        # two equal positions (a difference of floats is zero exactly when they are equal)
        degenerate[f] = ((d1[0] == 0 and d1[1] == 0 and d1[2] == 0)
                         or (d2[0] == 0 and d2[1] == 0 and d2[2] == 0)
                         or (pos[i2, 0] == pos[i1, 0] and pos[i2, 1] == pos[i1, 1]
                             and pos[i2, 2] == pos[i1, 2]))
    return area, vos, vot, orient, good, zero_3d, degenerate


@kernel
def _find(parent: Any, i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]  # path halving
        i = parent[i]
    return i


@kernel
def _union(parent: Any, i: int, j: int) -> None:
    ri, rj = _find(parent, i), _find(parent, j)
    if ri < rj:
        parent[rj] = ri
    elif rj < ri:
        parent[ri] = rj


@kernel
def _pair_edges(wid: Any, tri: Any, live: Any) -> tuple[Any, int]:
    """Pairs of directed edges that traverse one welded edge in opposite directions.

    Parameters
    ----------
    wid : (V,) int64
        Welded vertex id of each vertex.
    tri : (F, 3) intp
        Triangles.
    live : (F,) bool
        Triangles that take part (the non-degenerate ones).

    Returns
    -------
    pairs : (P, 2) int64
        Edge ids (``3*f + e``, the edge from corner ``e`` to ``e+1``), the earlier one first.
        An edge shared by more than two triangles is paired with the first later unpaired
        edge (in triangle order) that runs the other way, as the reference does.
    components : int
        Connected components of the F triangles joined by the pairs (UV charts, each
        triangle that is not live counting as one).
    """
    nf = tri.shape[0]
    nw = 0
    for v in range(wid.shape[0]):
        nw = max(nw, wid[v] + 1)
    # bucket the edges by their lower end point (a counting sort: edge order within a bucket)
    start = np.zeros(nw + 1, np.int64)
    for f in range(nf):
        if live[f]:
            for e in range(3):
                start[min(wid[tri[f, e]], wid[tri[f, (e + 1) % 3]]) + 1] += 1
    for v in range(nw):
        start[v + 1] += start[v]
    ne = start[nw]
    fill = start[:nw].copy()
    edges = np.empty(ne, np.int64)
    # per bucketed edge: 2 * (its other end point) + 1 if it runs down (from > to)
    code = np.empty(ne, np.int64)
    for f in range(nf):
        if live[f]:
            for e in range(3):
                a, b = wid[tri[f, e]], wid[tri[f, (e + 1) % 3]]
                slot = fill[min(a, b)]
                edges[slot] = 3 * f + e
                code[slot] = 2 * max(a, b) + (1 if a > b else 0)
                fill[min(a, b)] += 1
    used = np.zeros(ne, np.bool_)
    pairs = np.empty((ne // 2, 2), np.int64)
    n_pairs = 0
    parent = np.arange(nf)
    for v in range(nw):
        s, t = start[v], start[v + 1]
        by_far = t - s > _BUCKET_SCAN
        if by_far:  # stable: same-edge runs stay in triangle order
            order = s + np.argsort(code[s:t] >> 1, kind="mergesort")
            edges[s:t] = edges[order]
            code[s:t] = code[order]
        for i in range(s, t):
            if used[i]:
                continue
            # the edge back: same end points, other direction; an edge from v to v (possible
            # only where NaN positions weld) pairs with another such edge
            back = code[i] if code[i] >> 1 == v else code[i] ^ 1
            for j in range(i + 1, t):
                if by_far and code[j] >> 1 != code[i] >> 1:
                    break  # the end of this edge's run
                if not used[j] and code[j] == back:
                    used[i] = True
                    used[j] = True
                    pairs[n_pairs, 0] = edges[i]
                    pairs[n_pairs, 1] = edges[j]
                    n_pairs += 1
                    _union(parent, edges[i] // 3, edges[j] // 3)
                    break
    components = 0
    for f in range(nf):
        if _find(parent, f) == f:
            components += 1
    return pairs[:n_pairs], components


@kernel
def _pair_links(e: int, g: int) -> tuple[int, int, int, int]:
    """The two corner links of the edge pair (e, g): edge e runs from corner e to the next
    corner of its triangle (a -> b) and g runs b -> a, so (a of e, a of g) and (b of e, b of g)
    are corners at the same welded vertex."""
    return e, g - g % 3 + (g + 1) % 3, e - e % 3 + (e + 1) % 3, g


@kernel
def _corner_links(pairs: Any) -> Any:
    """Corner pairs (2P, 2) int64 at the same welded vertex across the paired edges ``pairs``
    (P, 2): row p links the ``a`` corners of pair p, row P + p its ``b`` corners."""
    n = pairs.shape[0]
    links = np.empty((2 * n, 2), np.int64)
    for p in range(n):
        links[p, 0], links[p, 1], links[n + p, 0], links[n + p, 1] = _pair_links(
            pairs[p, 0], pairs[p, 1])
    return links


@kernel
def _dense_labels(parent: Any) -> tuple[Any, int]:
    """Component labels from a union-find forest whose roots are their components' smallest
    element (:func:`_union`), numbered in order of that element (so they do not depend on the
    order of the unions). Written over ``parent`` (N,) int64, which is returned with the count.
    """
    count = 0
    for i in range(len(parent)):
        # a non-root's parent is smaller than itself, so it already holds the label
        if parent[i] == i:
            parent[i] = count
            count += 1
        else:
            parent[i] = parent[parent[i]]
    return parent, count


@kernel
def _components(n: int, links: Any) -> tuple[Any, int]:
    """Connected components of ``n`` nodes joined by ``links`` (L, 2) int64: (labels (n,)
    int64 numbered by first node, count)."""
    parent = np.arange(n)
    for p in range(links.shape[0]):
        _union(parent, links[p, 0], links[p, 1])
    return _dense_labels(parent)


@kernel
def _corner_labels(pairs: Any, tri_orient: Any, nc: int) -> tuple[Any, bool]:
    """Orientation groups before the group-with-any flood (:mod:`nmbake.mikktspace`).

    Corners are linked across pairs of edges whose triangles are both good (``tri_orient``
    (F,) int8 >= 0) with the same orientation. Returns labels (3F,) int64, numbered by first
    corner, and whether any pair touches a group-with-any triangle (``tri_orient < 0``: pairs
    join non-degenerate triangles only, and those are group-with-any exactly when not good).
    """
    parent = np.arange(nc)
    touch = False
    for p in range(pairs.shape[0]):
        e, g = pairs[p, 0], pairs[p, 1]
        o_e, o_g = tri_orient[e // 3], tri_orient[g // 3]
        if o_e < 0 or o_g < 0:
            touch = True
        elif o_e == o_g:
            a_e, a_g, b_e, b_g = _pair_links(e, g)
            _union(parent, a_e, a_g)
            _union(parent, b_e, b_g)
    labels, _ = _dense_labels(parent)
    return labels, touch


@kernel
def _unit32(x: Any, y: Any, z: Any) -> tuple[Any, Any, Any]:
    """Float32 ``v * (1/|v|)`` where a component is non-zero (|x| > FLT_MIN), else ``v``."""
    inv = _F1
    if abs(x) > _FLT_MIN or abs(y) > _FLT_MIN or abs(z) > _FLT_MIN:
        inv = _F1 / np.sqrt((x * x + y * y) + z * z)
    return x * inv, y * inv, z * inv


@kernel
def _proj_unit32(v0: Any, v1: Any, v2: Any, n0: Any, n1: Any, n2: Any
                 ) -> tuple[Any, Any, Any]:
    """Float32 ``v - (n . v) n``, normalised by :func:`_unit32` (``n`` as given, not unit)."""
    d = (n0 * v0 + n1 * v1) + n2 * v2
    return _unit32(v0 - d * n0, v1 - d * n1, v2 - d * n2)


@kernel
def _corner_term(pos: Any, nrm: Any, tri: Any, vec: Any, f: int, i: int
                 ) -> tuple[Any, Any, Any, Any]:
    """At corner ``i`` of triangle ``f``: ``vec[f]`` projected onto the plane of the corner
    normal and normalised, and the corner angle in that plane (float32, the reference's
    ``(float)acos((double)clamp(dot(v1, v2)))``)."""
    c = tri[f, i]
    cp, cn = tri[f, (i + 2) % 3], tri[f, (i + 1) % 3]
    n0, n1, n2 = nrm[c, 0], nrm[c, 1], nrm[c, 2]
    ps0, ps1, ps2 = _proj_unit32(vec[f, 0], vec[f, 1], vec[f, 2], n0, n1, n2)
    # edges to the previous and the next corner, written as the reference's e = p_i - p_prev
    # negated (the sign of a zero difference follows that form)
    a0, a1, a2 = _proj_unit32(-(pos[c, 0] - pos[cp, 0]), -(pos[c, 1] - pos[cp, 1]),
                              -(pos[c, 2] - pos[cp, 2]), n0, n1, n2)
    b0, b1, b2 = _proj_unit32(pos[cn, 0] - pos[c, 0], pos[cn, 1] - pos[c, 1],
                              pos[cn, 2] - pos[c, 2], n0, n1, n2)
    cosang = (a0 * b0 + a1 * b1) + a2 * b2
    if cosang < np.float32(-1):
        cosang = np.float32(-1)
    elif cosang > _F1:
        cosang = _F1  # NaN passes, as through np.clip
    return ps0, ps1, ps2, np.float32(math.acos(np.float64(cosang)))


@kernel
def _corner_sums(pos: Any, nrm: Any, tri: Any, vos: Any, good: Any, labels: Any, nl: int
                 ) -> tuple[Any, Any, Any, Any]:
    """Per group: the sum of ``angle * proj(vos)`` over its corners, and what
    :func:`_subgroup_candidates` needs.

    Each term is formed in float32 and added in float64 in corner order (exactly the sum
    ``np.bincount`` forms); corners of triangles that are not ``good`` add ``0 * proj``.

    Returns
    -------
    acc : (nl, 3) float64
    members : (nl,) float64
        Corners of good triangles per group.
    s : (nl, 3) float64
        Sum of ``proj(vos)`` over those corners.
    rep : (nl,) int64
        The vertex of the group's last corner.
    """
    acc = np.zeros((nl, 3))
    members = np.zeros(nl)
    s = np.zeros((nl, 3))
    rep = np.zeros(nl, np.int64)
    for f in range(tri.shape[0]):
        g = 1.0 if good[f] else 0.0
        for i in range(3):
            ps0, ps1, ps2, angle = _corner_term(pos, nrm, tri, vos, f, i)
            w = angle if good[f] else _F0
            lab = labels[3 * f + i]
            acc[lab, 0] += np.float64(w * ps0)
            acc[lab, 1] += np.float64(w * ps1)
            acc[lab, 2] += np.float64(w * ps2)
            members[lab] += g
            s[lab, 0] += np.float64(ps0) * g
            s[lab, 1] += np.float64(ps1) * g
            s[lab, 2] += np.float64(ps2) * g
            rep[lab] = tri[f, i]
    return acc, members, s, rep


@kernel
def _corner_terms(pos: Any, nrm: Any, tri: Any, vos: Any, vot: Any, good: Any
                  ) -> tuple[Any, Any, Any]:
    """Per corner (3F): proj(vos) (3F, 3) float32, its weight (the angle, 0 where the
    triangle is not good) (3F,) float32, and proj(vot) (3F, 3) float32, for sub-groups."""
    nc = 3 * tri.shape[0]
    ps = np.empty((nc, 3), np.float32)
    pt = np.empty((nc, 3), np.float32)
    weight = np.empty(nc, np.float32)
    for f in range(tri.shape[0]):
        for i in range(3):
            c = 3 * f + i
            ps[c, 0], ps[c, 1], ps[c, 2], angle = _corner_term(pos, nrm, tri, vos, f, i)
            pt[c, 0], pt[c, 1], pt[c, 2], _ = _corner_term(pos, nrm, tri, vot, f, i)
            weight[c] = angle if good[f] else _F0
    return ps, weight, pt


@kernel
def _dot64(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> float:
    """Float64 dot product, summed as ``np.einsum("ij,ij->i")`` sums rows of three on
    x86-64 (``((0 + x0) + x2) + x1``), so frames stay bit-identical with the numpy
    implementation this replaced (tiny components would otherwise differ by an ulp)."""
    return ((0.0 + a0 * b0) + a2 * b2) + a1 * b1


@kernel
def _unit_normals_kernel(nrm: Any) -> tuple[Any, int]:
    """See :func:`_unit_normals`: each row divided by its float64 length where that exceeds
    1e-30, else +Z (also for NaN); returns (n (N, 3) float64, how many were replaced)."""
    n = np.empty((nrm.shape[0], 3))
    zero = 0
    for v in range(nrm.shape[0]):
        x, y, z = np.float64(nrm[v, 0]), np.float64(nrm[v, 1]), np.float64(nrm[v, 2])
        length = np.sqrt(_dot64(x, y, z, x, y, z))
        if length > 1e-30:
            n[v, 0], n[v, 1], n[v, 2] = x / length, y / length, z / length
        else:
            n[v, 0], n[v, 1], n[v, 2] = 0.0, 0.0, 1.0
            zero += 1
    return n, zero


@kernel
def _group_frames(acc: Any, rep: Any, n_unit_v: Any, labels: Any, in_group: Any, live: Any,
                  tri_orient: Any) -> tuple[Any, Any, Any]:
    """Corner frames from the group sums.

    Each group's sum (``acc`` (G, 3) float64, rounded to float32) is normalised in float32,
    projected onto the unit normal (``n_unit_v`` (V, 3) float64) of the group's vertex
    ``rep`` (G,) and normalised in float64. A corner's frame is valid when it is
    ``in_group`` (3F,), its triangle is ``live`` (F,) and the group's sum and projection are
    non-zero and finite. ``w`` is +1 where ``tri_orient`` (F,) is 1, else -1.

    Returns frames (3F, 4) float32 ``(Tx, Ty, Tz, w)`` and valid (3F,) bool.
    """
    ng = acc.shape[0]
    gt = np.empty((ng, 3), np.float32)
    gok = np.empty(ng, np.bool_)
    for lab in range(ng):
        x, y, z = np.float32(acc[lab, 0]), np.float32(acc[lab, 1]), np.float32(acc[lab, 2])
        ok = abs(x) > _FLT_MIN or abs(y) > _FLT_MIN or abs(z) > _FLT_MIN
        x, y, z = _unit32(x, y, z)
        n = n_unit_v[rep[lab]]
        v0, v1, v2 = np.float64(x), np.float64(y), np.float64(z)
        d = _dot64(v0, v1, v2, n[0], n[1], n[2])
        p0, p1, p2 = v0 - d * n[0], v1 - d * n[1], v2 - d * n[2]
        length = np.sqrt(_dot64(p0, p1, p2, p0, p1, p2))
        if length > _EPS_DIR:
            p0, p1, p2 = p0 / length, p1 / length, p2 / length
        else:
            ok = False
        gok[lab] = ok and np.isfinite(p0) and np.isfinite(p1) and np.isfinite(p2)
        gt[lab, 0], gt[lab, 1], gt[lab, 2] = np.float32(p0), np.float32(p1), np.float32(p2)
    nc = labels.shape[0]
    frames = np.empty((nc, 4), np.float32)
    valid = np.empty(nc, np.bool_)
    for c in range(nc):
        lab = labels[c]
        frames[c, 0], frames[c, 1], frames[c, 2] = gt[lab, 0], gt[lab, 1], gt[lab, 2]
        frames[c, 3] = _F1 if tri_orient[c // 3] == 1 else np.float32(-1)
        valid[c] = in_group[c] and gok[lab] and live[c // 3]
    return frames, valid


@kernel
def _first_corners(corner_v: Any, keys: Any, frames: Any, nv: int) -> tuple[Any, Any]:
    """For :func:`compute_tangents`: each vertex's first corner (``nc`` where none), and the
    corners whose frame differs from it (other key and other bits).

    ``corner_v`` (C,) int64, ``keys`` (C,) int64, ``frames`` (C, 4) uint32 (the frames' bits).
    Returns first (V,) int64 and split (C,) bool.
    """
    nc = corner_v.shape[0]
    first = np.full(nv, nc, np.int64)
    for c in range(nc):
        if first[corner_v[c]] == nc:
            first[corner_v[c]] = c
    split = np.zeros(nc, np.bool_)
    for c in range(nc):
        r = first[corner_v[c]]
        if keys[c] != keys[r]:
            for k in range(4):
                if frames[c, k] != frames[r, k]:
                    split[c] = True
                    break
    return first, split
