"""Tangent frames per face corner: MikkTSpace-compatible, and two cheaper methods.

Arrays in, arrays out: nothing here opens files, prints or knows about the command line.

The default method follows the published description of MikkTSpace (Morten Mikkelsen's
``mikktspace.c``), written again as numba kernels and numpy:

1. *Weld* the vertex table by exact equality of (position, normal, uv) (``-0 == +0``); corners
   refer to welded vertices through the index buffer, so only V rows are compared, not 3F.
2. Per triangle, in float32 as the reference does: the signed UV area ``A``, the UV derivative
   directions ``vOs`` (along +u) and ``vOt`` (along +v), normalised and multiplied by
   ``sign(A)``, and their magnitudes. A triangle whose magnitudes are zero is *group with any*:
   it contributes nothing and takes the orientation of a group that reaches it. Triangles with
   two equal positions are *degenerate*: they are left out and copy a frame at the end.
3. *Neighbours*: two triangles are paired across an edge when they traverse its welded
   end points in opposite directions.
4. *Groups*: the corners around one welded vertex that are connected through paired edges of
   triangles with the same UV orientation (union-find over corner links). A mirror seam
   separates groups, so mirrored halves keep their own frames.
5. *Sub-groups*: with the reference's default 180 degree threshold, members of a group whose
   projected u directions are exactly opposite (float32 cosine <= -1) get separate frames.
6. Each group's tangent is the sum over its member corners of ``angle * proj_n(vOs)``, where
   ``angle`` is the corner angle in the plane of the normal and ``proj_n`` projects onto the
   plane orthogonal to the corner normal and normalises; the terms are formed in float32 in
   the reference's order of operations (near-cancelling sums at tiny triangles depend on it)
   and summed exactly. The sum is normalised and projected onto the unit normal. The sign
   ``w`` is +1 for orientation-preserving groups (``A > 0``), else -1.

Where this gives no valid frame (a zero sum at slivers, a normal parallel to ``vOs``,
corners of degenerate triangles with nothing to copy, isolated zero-UV triangles) a documented
fallback is used instead (see :func:`compute_corner_frames`) and counted, so the result is
always a unit tangent orthogonal to the normal with ``w = +-1``.

The hot loops (welding, edge pairing, groups, the per-corner terms and their sums) are
compiled with numba (:mod:`nmbake.jit`); the rare paths (the group-with-any flood, sub-groups,
fallbacks) stay in numpy and Python.

Not reproduced from the reference: its sequential float32 summation order, its edge-sorting
bug, and sub-group splits caused by opposite v directions alone. ``docs/tangents.md`` has the
measured agreement.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from nmbake.jit import kernel

if TYPE_CHECKING:  # pragma: no cover - typing only
    from nmbake.mesh import Mesh

METHODS = ("mikktspace", "lengyel", "face")
"""The tangent methods, the first being the default."""

DEFAULT_METHOD = "mikktspace"
# MikkTSpace is the default because it is what glTF viewers, Blender and Unity compute when a
# file has no tangents: a map baked in other frames shows seams in those renderers.

_FLT_MIN = np.float32(np.finfo(np.float32).tiny)
# MikkTSpace's NotZero(x) is |x| > FLT_MIN; the same test keeps our classification of
# zero-UV-area and zero-length cases the same as the reference's.

_EPS_DIR = 1e-12
# A projected unit vector shorter than this (float64) is treated as zero: it carries no
# direction, and normalising it would amplify rounding noise into an arbitrary direction.


# --------------------------------------------------------------------------------------------
# small helpers


def _normalize64(v: npt.NDArray[np.float64], eps: float = _EPS_DIR) -> tuple[
        npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Normalise rows of ``v`` (N, 3) where their length exceeds ``eps``; return (v, ok)."""
    length = np.sqrt(np.einsum("ij,ij->i", v, v))
    ok = length > eps
    out = np.where(ok[:, None], v / np.where(ok, length, 1.0)[:, None], v)
    return out, ok


def _project(v: npt.NDArray[np.float64], n: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """``v - (n . v) n`` for rows of ``v`` and unit ``n`` (N, 3)."""
    return v - np.einsum("ij,ij->i", v, n)[:, None] * n


def weld_vertices(*columns: npt.ArrayLike) -> tuple[npt.NDArray[np.intp], int]:
    """Ids of rows that are exactly equal across ``columns`` (float32 compare, ``-0 == +0``).

    Parameters
    ----------
    *columns : (V, k) array_like
        Per-vertex attributes; compared after conversion to float32.

    Returns
    -------
    ids : (V,) intp
        Equal rows get equal ids, in 0..count-1.
    count : int
        Number of distinct rows.

    Examples
    --------
    >>> ids, n = weld_vertices([[0.0, 1.0], [-0.0, 1.0], [0.0, 2.0]])
    >>> bool(ids[0] == ids[1] != ids[2]), n
    (True, 2)
    """
    rows = np.concatenate([np.asarray(c, dtype=np.float32).reshape(len(c), -1)
                           for c in columns], axis=1)
    if len(rows) == 0:
        return np.zeros(0, dtype=np.intp), 0
    rows += np.float32(0.0)  # -0 + 0 == +0: weld signed zeros
    ids, count = _weld_bits(rows.view(np.uint32))
    return ids, int(count)


def _fallback_axis(n: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """A unit vector orthogonal to each unit ``n`` (N, 3): the world axis least aligned with
    ``n``, projected onto its plane (for ``n = +Z`` this is +X, the identity-UV tangent)."""
    out = np.zeros_like(n)
    if len(n) == 0:
        return out
    k = np.argmin(np.abs(n) + np.array([0.0, 1e-9, 2e-9]), axis=1)  # prefer x, then y, on ties
    out[np.arange(len(n)), k] = 1.0
    out, _ = _normalize64(_project(out, n), eps=0.0)
    return out


def _unit_normals(normals: npt.NDArray[np.float32]) -> tuple[npt.NDArray[np.float64], int]:
    """Unit float64 copies (N, 3) of float32 ``normals`` (N, 3); zero-length ones become +Z.
    Returns (n, count_zero)."""
    n, zero = _unit_normals_kernel(np.ascontiguousarray(normals, dtype=np.float32))
    return n, int(zero)


# --------------------------------------------------------------------------------------------
# per-triangle quantities (float32, in the reference's order of operations)


def _triangle_terms(pos: npt.NDArray[np.float32], uv: npt.NDArray[np.float32],
                    tri: npt.NDArray[np.intp]) -> dict[str, Any]:
    """MikkTSpace's per-triangle terms from positions ``pos`` (V, 3) float32, uvs ``uv``
    (V, 2) float32 and triangles ``tri`` (F, 3) intp (all C-contiguous).

    Returns a dict with ``area`` (F,) twice the signed UV area, ``vos``/``vot`` (F, 3) the
    normalised, orientation-signed UV derivative directions, ``orient`` (F,) bool (A > 0),
    ``good`` (F,) bool (both magnitudes non-zero), ``zero_area_3d`` and ``degenerate`` (two
    equal positions).
    """
    area, vos, vot, orient, good, zero_3d, degenerate = _triangle_kernel(pos, uv, tri)
    return {"area": area, "vos": vos, "vot": vot, "orient": orient, "good": good,
            "zero_area_3d": zero_3d, "degenerate": degenerate}


def _dot32(a: npt.NDArray[np.float32], b: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Row dot products in float32, summed as the reference does: (x*x' + y*y') + z*z'."""
    return (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]) + a[:, 2] * b[:, 2]


def _normalize32(v: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """``v * (1 / |v|)`` in float32 where any component is non-zero (|x| > FLT_MIN), else v."""
    nz = np.any(np.abs(v) > _FLT_MIN, axis=1)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = np.float32(1) / np.sqrt(_dot32(v, v))
        return np.where(nz[:, None], v * inv[:, None], v)



# --------------------------------------------------------------------------------------------
# compiled kernels (nmbake.jit): one pass over the vertex, triangle or corner table each,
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
    """Orientation groups before the group-with-any flood (see :func:`_groups`).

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


def _groups(pairs: npt.NDArray[np.int64], tri_orient: npt.NDArray[np.int8],
            good: npt.NDArray[np.bool_], n_corners: int) -> tuple[
                npt.NDArray[np.int64], npt.NDArray[np.bool_], npt.NDArray[np.int8]]:
    """Orientation groups of corners.

    ``pairs`` (P, 2) int64 are the paired edges (:func:`_pair_edges`); ``tri_orient`` (F,)
    int8 is 1 / 0 for orientation preserving / mirrored good triangles and -1 for the others;
    ``good`` (F,) bool marks triangles with a usable UV derivative.

    Good corners linked (:func:`_pair_links`) to good corners of the same orientation form the
    groups (connected components). A *group with any* triangle (non-degenerate, not good)
    joins the first group, in the reference's order of creation (its first good corner), whose
    flood around a vertex reaches it, and takes that group's orientation; through it a group
    can reach and absorb more good corners. That part is order dependent, so it runs
    sequentially, but only over the groups that touch such triangles.

    Returns labels (3F,) int64, ``in_group`` (3F,) bool (the corner belongs to a group) and the
    final ``tri_orient``.
    """
    labels, touch = _corner_labels(pairs, tri_orient, n_corners)
    corner_good = np.repeat(good, 3)
    if not touch:
        return labels, corner_good, tri_orient
    orient = tri_orient.copy()
    in_group = corner_good.copy()
    links = _corner_links(pairs)
    pf0 = pairs[:, 0] // 3
    pf1 = pairs[:, 1] // 3
    tri_any = (orient < 0) & ~good
    ptouch = tri_any[pf0] | tri_any[pf1]
    lk = links[np.concatenate([ptouch, ptouch])]
    lk = np.concatenate([lk, lk[:, ::-1]], axis=0)
    lk = lk[np.argsort(lk[:, 0], kind="stable")]
    adj: dict[int, list[int]] = {}
    for c, d in lk.tolist():
        adj.setdefault(c, []).append(d)
    nl = int(labels.max(initial=-1)) + 1
    big = np.iinfo(np.int64).max
    key = np.full(nl, big, dtype=np.int64)
    gc = np.flatnonzero(corner_good)
    np.minimum.at(key, labels[gc], gc)
    seeds: dict[int, list[int]] = {}
    for c in np.unique(lk[:, 0]).tolist():
        if corner_good[c]:
            seeds.setdefault(int(labels[c]), []).append(c)
    order = sorted(seeds, key=lambda lab: key[lab])
    root: dict[int, int] = {}
    any_group: dict[int, int] = {}
    lab_list = labels
    orient_l = orient.tolist()
    good_l = good.tolist()
    for lab in order:
        if lab in root:
            continue
        root[lab] = lab
        g_or = orient_l[seeds[lab][0] // 3]
        stack = list(seeds[lab])
        while stack:
            c = stack.pop()
            for d in adj.get(c, ()):
                t = d // 3
                if good_l[t]:
                    l2 = int(lab_list[d])
                    if l2 in root or orient_l[t] != g_or:
                        continue
                    root[l2] = lab
                    stack.extend(seeds.get(l2, ()))
                else:
                    if d in any_group:
                        continue
                    if orient_l[t] < 0:
                        orient_l[t] = g_or
                    if orient_l[t] != g_or:
                        continue
                    any_group[d] = lab
                    stack.append(d)
    remap = np.arange(nl, dtype=np.intp)
    if root:
        remap[np.fromiter(root.keys(), dtype=np.intp)] = np.fromiter(root.values(), dtype=np.intp)
    labels = remap[labels]
    if any_group:
        ac = np.fromiter(any_group.keys(), dtype=np.intp)
        labels[ac] = np.fromiter(any_group.values(), dtype=np.intp)
        in_group[ac] = True
    orient = np.asarray(orient_l, dtype=np.int8)
    return labels, in_group, orient


def _subgroup_candidates(members: npt.NDArray[np.float64], s: npt.NDArray[np.float64]
                         ) -> npt.NDArray[np.bool_] | None:
    """Groups that may hold a pair of exactly opposite projected u directions, or None.

    ``members`` (G,) counts each group's corners of good triangles and ``s`` (G, 3) sums their
    projected unit u directions (:func:`_corner_sums`). A pair with float32 cosine <= -1 needs
    ``|s|`` <= (members - 2) plus a little, which smooth groups are far from. (An opposite v
    direction with a matching u direction would mean a fold inside one orientation group; it
    is not looked for.)
    """
    s2 = np.zeros(len(members))
    for k in range(3):
        s2 += s[:, k] * s[:, k]
    cand = (np.sqrt(s2) <= members - 2 + 1e-3) & (members >= 2)
    return cand if cand.any() else None


def _subgroups(labels: Any, in_group: Any, corner_good: Any, proj_s: Any, weight: Any,
               proj_t: Any, t: Any, valid: Any, keys: Any, n_unit_v: Any, corner_v: Any,
               cand: Any) -> None:
    """MikkTSpace's sub-groups for the candidate groups, in place on ``t``, ``valid``, ``keys``.

    With the reference's default 180 degree threshold, two members of a group share a frame
    unless their projected u or v directions have a float32 cosine <= -1; a member's frame
    sums the members compatible with it.
    """
    cand_lab = np.flatnonzero(cand)
    corners = np.flatnonzero(in_group & cand[labels])
    corners = corners[np.argsort(labels[corners], kind="stable")]
    bounds = np.searchsorted(labels[corners], cand_lab)
    ends = np.searchsorted(labels[corners], cand_lab, side="right")
    next_key = int(keys.max(initial=0)) + 1
    for b, e in zip(bounds.tolist(), ends.tolist(), strict=True):
        mem = corners[b:e]
        gd = corner_good[mem]
        ps, pt = proj_s[mem], proj_t[mem]
        cos_s = (ps[:, None, 0] * ps[None, :, 0] + ps[:, None, 1] * ps[None, :, 1]) \
            + ps[:, None, 2] * ps[None, :, 2]
        cos_t = (pt[:, None, 0] * pt[None, :, 0] + pt[:, None, 1] * pt[None, :, 1]) \
            + pt[:, None, 2] * pt[None, :, 2]
        anyw = ~gd[:, None] | ~gd[None, :]
        compat = anyw | ((cos_s > -1) & (cos_t > -1))
        if compat.all():
            continue
        rows, inv = np.unique(compat, axis=0, return_inverse=True)
        contrib = (weight[mem, None] * ps).astype(np.float64) * gd[:, None]
        acc = (rows.astype(np.float64) @ contrib).astype(np.float32)
        ok = np.any(np.abs(acc) > _FLT_MIN, axis=1)
        inv = inv.reshape(-1)
        tt, ok2 = _normalize64(_project(_normalize32(acc)[inv].astype(np.float64),
                                        n_unit_v[corner_v[mem]]))
        t[mem] = tt.astype(np.float32)
        valid[mem] = ok[inv] & ok2
        keys[mem] = next_key + inv
        next_key += len(rows)


# --------------------------------------------------------------------------------------------
# the methods


def compute_corner_frames(
    positions: npt.ArrayLike,
    normals: npt.ArrayLike,
    uvs: npt.ArrayLike,
    triangles: npt.ArrayLike,
    *,
    method: str = DEFAULT_METHOD,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.intp], dict[str, Any]]:
    """Tangent frames at every face corner.

    Parameters
    ----------
    positions : (V, 3) float
    normals : (V, 3) float
        Need not be unit length (a unit copy is used); zero-length ones are treated as +Z.
    uvs : (V, 2) float
        v up (OBJ / Blender convention).
    triangles : (F, 3) int
        Vertex indices, counter-clockwise seen from the front.
    method : {"mikktspace", "lengyel", "face"}
        ``mikktspace``: per-corner MikkTSpace frames. ``lengyel``: per-vertex sum of the
        unnormalised UV derivatives of the faces around each vertex (no orientation split).
        ``face``: each triangle's own UV derivative direction at its corners (flat).

    Returns
    -------
    frames : (F, 3, 4) float32
        Per corner ``(Tx, Ty, Tz, w)``: unit ``T`` orthogonal to the unit corner normal, and
        ``w = +-1`` (bitangent ``B = w * cross(N, T)``).
    keys : (F, 3) intp
        Corners with equal keys at one vertex share a frame (exactly equal values); used to
        split vertices only where needed.
    report : dict
        Counts: ``triangles``, ``mirrored_triangles``, ``degenerate_triangles`` (zero area in
        3D or in UV), ``fallback_frames`` (corners whose frame came from the fallback),
        ``fallback_from_neighbours``, ``fallback_from_axes``, ``zero_normals``; for
        ``mikktspace`` also ``charts`` (non-degenerate triangles connected through edges whose
        end points have equal position, normal and uv).

    Notes
    -----
    Fallback, for corners where the method gives no valid frame: first the frame of the
    earliest corner with a valid frame at the same welded vertex (same position, normal and
    uv); else the mean of the valid frames at the other corners of the same triangle, projected
    onto this corner's plane, with their sign; else the triangle's own +u direction projected
    onto the plane, sign from its UV orientation; else the world axis least aligned with the
    normal, projected onto the plane, with ``w = +1``.

    Examples
    --------
    A quad in the xy plane with identity UVs has tangent +x and w = +1 everywhere:

    >>> p = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    >>> n = [[0, 0, 1]] * 4
    >>> uv = [[0, 0], [1, 0], [1, 1], [0, 1]]
    >>> frames, _, rep = compute_corner_frames(p, n, uv, [[0, 1, 2], [0, 2, 3]])
    >>> frames.reshape(-1, 4).round(6).tolist()[0], rep["fallback_frames"]
    ([1.0, 0.0, 0.0, 1.0], 0)
    """
    if method not in METHODS:
        raise ValueError(f"unknown tangent method {method!r}; choose one of {', '.join(METHODS)}")
    # C-contiguous float32 / intp: the layout and types the kernels are compiled for
    pos = np.ascontiguousarray(np.asarray(positions, dtype=np.float32).reshape(-1, 3))
    nrm = np.ascontiguousarray(np.asarray(normals, dtype=np.float32).reshape(-1, 3))
    uv = np.ascontiguousarray(np.asarray(uvs, dtype=np.float32).reshape(-1, 2))
    tri = np.ascontiguousarray(np.asarray(triangles).reshape(-1, 3).astype(np.intp, copy=False))
    nf = len(tri)
    nc = 3 * nf
    corner_v = tri.ravel()

    n_unit_v, zero_normals = _unit_normals(nrm)

    terms = _triangle_terms(pos, uv, tri)
    area, vos, orient_tri = terms["area"], terms["vos"], terms["orient"]
    degenerate_pos = terms["degenerate"]
    good = terms["good"] & ~degenerate_pos
    zero_area_3d = terms["zero_area_3d"]
    zero_area_uv = ~(np.abs(area) > _FLT_MIN)
    wid, n_weld = weld_vertices(pos, nrm, uv)

    charts = None
    if method == "mikktspace":
        frames, valid, keys, charts = _mikktspace(pos, nrm, n_unit_v, corner_v, wid, n_weld,
                                                  tri, terms, good, degenerate_pos)
    else:
        n_c = n_unit_v[corner_v]
        vos_c = np.repeat(vos.astype(np.float64), 3, axis=0)
        if method == "face":
            t, ok = _normalize64(_project(vos_c, n_c))
            w = np.where(np.repeat(orient_tri, 3), 1.0, -1.0)
            valid = ok & np.repeat(good, 3)
            keys = np.arange(nc, dtype=np.intp)
        else:
            t, w, valid = _lengyel(pos[tri], uv, tri, area, zero_area_uv, n_unit_v)
            keys = corner_v.copy()
        t, _ = _normalize64(_project(t, n_c), eps=0.0)
        t = t.astype(np.float32)
        valid &= np.isfinite(t).all(axis=1)
        frames = _frames(t, w)
    n_fallback = int(nc - valid.sum())
    from_neigh = 0
    from_axes = 0
    if n_fallback:
        t, w, keys, from_neigh, from_axes = _fallback(
            frames[:, :3], frames[:, 3], keys, valid, n_unit_v, corner_v, wid[corner_v],
            n_weld, vos, area, nf)
        frames = _frames(t, w)
    report = {
        "method": method,
        "triangles": nf,
        "mirrored_triangles": int(np.sum((area < 0) & ~degenerate_pos & ~zero_area_uv)),
        "degenerate_triangles": int(np.sum(zero_area_3d | zero_area_uv | degenerate_pos)),
        "fallback_frames": n_fallback,
        "fallback_from_neighbours": from_neigh,
        "fallback_from_axes": from_axes,
        "zero_normals": zero_normals,
    }
    if charts is not None:
        report["charts"] = charts
    return frames.reshape(nf, 3, 4), keys.reshape(nf, 3), report


def _lengyel(p_c32: Any, uv: Any, tri: Any, area: Any, zero_area_uv: Any,
             n_unit_v: Any) -> tuple[Any, Any, Any]:
    """Per-vertex Lengyel frames at every corner: (t (3F, 3), w (3F,), valid (3F,))."""
    p64 = p_c32.astype(np.float64)
    corner_v = tri.ravel()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        r = 1.0 / area.astype(np.float64)
        d1 = p64[:, 1] - p64[:, 0]
        d2 = p64[:, 2] - p64[:, 0]
        t_uv = uv[tri].astype(np.float64)
        s1 = t_uv[:, 1, 0] - t_uv[:, 0, 0]
        t1 = t_uv[:, 1, 1] - t_uv[:, 0, 1]
        s2 = t_uv[:, 2, 0] - t_uv[:, 0, 0]
        t2 = t_uv[:, 2, 1] - t_uv[:, 0, 1]
        sdir = (t2[:, None] * d1 - t1[:, None] * d2) * r[:, None]
        tdir = (s1[:, None] * d2 - s2[:, None] * d1) * r[:, None]
    fin = np.isfinite(sdir).all(1) & np.isfinite(tdir).all(1) & ~zero_area_uv
    sdir[~fin] = 0.0
    tdir[~fin] = 0.0
    nv = len(n_unit_v)
    tan1 = np.stack([np.bincount(corner_v, weights=np.repeat(sdir[:, k], 3), minlength=nv)
                     for k in range(3)], axis=1)
    tan2 = np.stack([np.bincount(corner_v, weights=np.repeat(tdir[:, k], 3), minlength=nv)
                     for k in range(3)], axis=1)
    tv, okv = _normalize64(_project(tan1, n_unit_v))
    wv = np.where(np.einsum("ij,ij->i", np.cross(n_unit_v, tan1), tan2) < 0, -1.0, 1.0)
    return tv[corner_v], wv[corner_v], okv[corner_v]


def _mikktspace(pos: Any, nrm: Any, n_unit_v: Any, corner_v: Any, wid: Any, n_weld: int,
                tri: Any, terms: dict[str, Any], good: Any, degenerate_pos: Any
                ) -> tuple[Any, Any, Any, int]:
    """MikkTSpace frames per corner: (frames (3F, 4) float32, valid (3F,), keys (3F,), charts).

    ``wid`` (V,) int64 is the welded vertex of each vertex; the per-corner terms are formed in
    float32 in the reference's order of operations (:func:`_corner_term`).
    """
    nf = len(tri)
    nc = 3 * nf
    live = ~degenerate_pos
    pairs, n_comp = _pair_edges(wid, tri, live)
    tri_orient = np.where(good, terms["orient"].astype(np.int8), np.int8(-1))
    labels, in_group, tri_orient = _groups(pairs, tri_orient, good, nc)
    del pairs  # freed before the next big arrays: peak memory is time on a fresh process
    nl = int(labels.max(initial=-1)) + 1
    vos = terms["vos"]
    acc, members, s, rep = _corner_sums(pos, nrm, tri, vos, good, labels, nl)
    cand = _subgroup_candidates(members, s)
    del members, s
    frames, valid = _group_frames(acc, rep, n_unit_v, labels, in_group, live, tri_orient)
    del acc
    t, w = frames[:, :3], frames[:, 3]  # views: the steps below change frames in place
    keys = labels
    if cand is not None:
        ps, weight, pt = _corner_terms(pos, nrm, tri, vos, terms["vot"], good)
        keys = labels.copy()
        _subgroups(labels, in_group, np.repeat(good, 3), ps, weight, pt, t, valid, keys,
                   n_unit_v, corner_v, cand)
    # Degenerate triangles copy the frame of the earliest corner of a non-degenerate
    # triangle at the same welded vertex (the reference's rule).
    deg_c = np.repeat(degenerate_pos, 3)
    if deg_c.any():
        wcorner = wid[corner_v]
        first = np.full(n_weld, nc, dtype=np.intp)
        live_c = np.flatnonzero(~deg_c)
        np.minimum.at(first, wcorner[live_c], live_c)
        dc = np.flatnonzero(deg_c)
        src = first[wcorner[dc]]
        has = src < nc
        dc, src = dc[has], src[has]
        t[dc], w[dc], valid[dc], keys[dc] = t[src], w[src], valid[src], keys[src]
    # UV charts: non-degenerate triangles connected through paired edges (end points with the
    # same position, normal and uv; a hard edge inside a chart therefore also separates).
    # Degenerate triangles pair with nothing: each is a component of its own.
    charts = int(n_comp) - int(np.count_nonzero(degenerate_pos))
    return frames, valid, keys, charts


def _frames(t: Any, w: Any) -> npt.NDArray[np.float32]:
    """Frames (C, 4) float32 from tangents ``t`` (C, 3) and signs ``w`` (C,)."""
    frames = np.empty((len(t), 4), dtype=np.float32)
    frames[:, :3] = t
    frames[:, 3] = w
    return frames


def _fallback(t: Any, w: Any, keys: Any, valid: Any, n_unit_v: Any, corner_v: Any,
              wcorner: Any, n_weld: int, vos: Any, area: Any, nf: int,
              ) -> tuple[Any, Any, Any, int, int]:
    """Replace the frames of corners where ``valid`` is False (see compute_corner_frames)."""
    nc = len(t)
    t = t.copy()
    w = w.copy()
    keys = keys.copy()
    bad = np.flatnonzero(~valid)
    unique_key = int(keys.max(initial=0)) + 1 + np.arange(nc)  # keys no valid corner uses
    # 1. the earliest valid corner at the same welded vertex
    first = np.full(n_weld, nc, dtype=np.intp)
    vc = np.flatnonzero(valid)
    np.minimum.at(first, wcorner[vc], vc)
    src = first[wcorner[bad]]
    has = src < nc
    b1, s1 = bad[has], src[has]
    t[b1], w[b1], keys[b1] = t[s1], w[s1], keys[s1]
    # 2. the other corners of the same triangle
    rest = bad[~has]
    n_neigh = len(b1)
    if len(rest):
        n_r = n_unit_v[corner_v[rest]]
        tri_i = rest // 3
        vt = valid.reshape(nf, 3)[tri_i]  # (R, 3)
        tt = t.reshape(nf, 3, 3)[tri_i].astype(np.float64) * vt[..., None]
        acc, ok = _normalize64(_project(tt.sum(axis=1), n_r))
        ww = (w.reshape(nf, 3)[tri_i] * vt).sum(axis=1)
        ok &= vt.any(axis=1)
        b2 = rest[ok]
        t[b2] = acc[ok]
        w[b2] = np.where(ww[ok] < 0, -1.0, 1.0)
        keys[b2] = unique_key[b2]
        n_neigh += len(b2)
        rest = rest[~ok]
    # 3. the triangle's own +u direction; 4. the world axis least aligned with the normal
    n_axes = len(rest)
    if len(rest):
        n_r = n_unit_v[corner_v[rest]]
        tu, ok = _normalize64(_project(vos[rest // 3].astype(np.float64), n_r), eps=1e-6)
        ok &= np.abs(area[rest // 3]) > _FLT_MIN
        ax = _fallback_axis(n_r)
        t[rest] = np.where(ok[:, None], tu, ax)
        w[rest] = np.where(ok & (area[rest // 3] < 0), -1.0, 1.0)
        keys[rest] = unique_key[rest]
    return t, w, keys, n_neigh, n_axes


def compute_tangents(
    positions: npt.ArrayLike,
    normals: npt.ArrayLike,
    uvs: npt.ArrayLike,
    triangles: npt.ArrayLike,
    *,
    method: str = DEFAULT_METHOD,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.intp], npt.NDArray[np.intp], dict[str, Any]]:
    """Per-vertex tangents, splitting vertices only where their corners need different frames.

    Parameters
    ----------
    positions, normals, uvs, triangles
        As in :func:`compute_corner_frames`.
    method : {"mikktspace", "lengyel", "face"}

    Returns
    -------
    tangents : (V2, 4) float32
        Per output vertex ``(Tx, Ty, Tz, w)``.
    source : (V2,) intp
        The input vertex each output vertex copies (``source[:V] == arange(V)``; split copies
        follow).
    triangles : (F, 3) intp
        The triangles, indexing output vertices.
    report : dict
        :func:`compute_corner_frames`'s report plus ``vertices_in``, ``vertices_out`` and
        ``seams_split`` (vertices added).

    Examples
    --------
    >>> p = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    >>> tang, src, tri, rep = compute_tangents(p, [[0, 0, 1]] * 4,
    ...                                        [[0, 0], [1, 0], [1, 1], [0, 1]],
    ...                                        [[0, 1, 2], [0, 2, 3]])
    >>> tang.tolist()[2], rep["seams_split"]
    ([1.0, 0.0, 0.0, 1.0], 0)
    """
    frames, keys, report = compute_corner_frames(positions, normals, uvs, triangles,
                                                 method=method)
    nv = len(np.asarray(positions).reshape(-1, 3))
    cv = np.ascontiguousarray(np.asarray(triangles).reshape(-1).astype(np.intp, copy=False))
    fr = frames.reshape(-1, 4)
    bits = fr.view(np.uint32)
    # A vertex keeps the frame of its first corner; corners whose frame differs (bit for bit)
    # get one new vertex per distinct frame.
    first, split = _first_corners(cv, np.ascontiguousarray(keys.reshape(-1), dtype=np.int64),
                                  bits, nv)
    new_tri = cv.copy()
    src_extra = np.zeros(0, dtype=np.intp)
    tangents = np.zeros((nv, 4), dtype=np.float32)
    tangents[:, 0] = 1.0  # unreferenced vertices: replaced below
    tangents[:, 3] = 1.0
    unused = first == len(cv)
    used = ~unused
    tangents[used] = fr[first[used]]
    if split.any():
        sc = np.flatnonzero(split)
        rows = np.ascontiguousarray(np.column_stack([cv[sc].astype(np.uint32), bits[sc]]))
        void = rows.view(np.dtype((np.void, rows.itemsize * rows.shape[1]))).ravel()
        _, first_idx, inv = np.unique(void, return_index=True, return_inverse=True)
        new_tri[sc] = nv + inv.reshape(-1)
        src_extra = cv[sc[first_idx]]
        tangents = np.concatenate([tangents, fr[sc[first_idx]]], axis=0)
    if unused.any():
        n_u, _ = _unit_normals(np.asarray(normals, dtype=np.float32).reshape(-1, 3)[unused])
        tangents[np.flatnonzero(unused), :3] = _fallback_axis(n_u)
    source = np.concatenate([np.arange(nv, dtype=np.intp), src_extra])
    report = {**report, "vertices_in": nv, "vertices_out": len(source),
              "seams_split": len(src_extra)}
    return tangents, source, new_tri.reshape(-1, 3), report


def mesh_with_tangents(mesh: Mesh, *, method: str = DEFAULT_METHOD) -> tuple[Mesh, dict[str, Any]]:
    """The mesh with per-vertex tangents, split where corners of one vertex need other frames.

    Each part of the mesh (a glTF primitive) is computed on its own, as a renderer would.

    Parameters
    ----------
    mesh : Mesh
        Must have ``uvs``; normals are computed (smooth) by :class:`~nmbake.mesh.Mesh` when the
        file has none.
    method : {"mikktspace", "lengyel", "face"}

    Returns
    -------
    mesh : Mesh
        With ``tangents`` (V2, 4) float32 and vertices split; ``source_vertex`` maps each
        vertex to the input file's vertex.
    report : dict
        Counts (see :func:`compute_tangents`), ``uv_charts`` and ``seconds``.
    """
    from nmbake.mesh import split_parts

    if mesh.uvs is None:
        raise ValueError("mesh has no UVs")
    if mesh.normals is None:
        raise ValueError("mesh has no normals")
    start = time.perf_counter()
    results = []
    for part in split_parts(mesh):
        tang, src, tri, rep = compute_tangents(part.positions, part.normals, part.uvs,
                                               part.triangles, method=method)
        rep["uv_charts"] = rep.pop("charts", None)
        if rep["uv_charts"] is None:
            rep["uv_charts"] = count_uv_charts(part.positions, part.uvs, part.triangles)
        results.append((part, tang, src, tri, rep))
    from nmbake.mesh import join_parts

    parts = [p.take_vertices(src, tri, tangents=tang) for p, tang, src, tri, _ in results]
    out = join_parts(parts, like=mesh)
    summed: dict[str, Any] = {}
    for *_, rep in results:
        for key, value in rep.items():
            if isinstance(value, int | np.integer):
                summed[key] = summed.get(key, 0) + int(value)
    summed = {"method": method, **summed, "parts": len(results),
              "seconds": round(time.perf_counter() - start, 4)}
    return out, summed


def count_uv_charts(positions: npt.ArrayLike, uvs: npt.ArrayLike,
                    triangles: npt.ArrayLike) -> int:
    """Number of UV charts: triangles connected through edges whose end points have the same
    position and uv on both sides.

    Examples
    --------
    >>> count_uv_charts([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]],
    ...                 [[0, 0], [1, 0], [0, 1], [1, 1]], [[0, 1, 2], [1, 3, 2]])
    1
    """
    tri = np.asarray(triangles).reshape(-1, 3).astype(np.intp)
    if len(tri) == 0:
        return 0
    wid, _ = weld_vertices(positions, uvs)
    wt = wid[tri]
    a = wt.ravel().astype(np.int64)
    b = np.roll(wt, -1, axis=1).ravel().astype(np.int64)
    nw = int(wid.max()) + 1
    key = np.minimum(a, b) * nw + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    same = np.flatnonzero(ks[1:] == ks[:-1])
    fa = order[same] // 3
    fb = order[same + 1] // 3
    _, n = _components(len(tri), np.stack([fa, fb], axis=1).astype(np.int64))
    return int(n)
